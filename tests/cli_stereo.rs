//! `sphere stereo`, and `sphere complete` with the demo's scans, end to end on the embedded demo
//! sequence (synthetic pairs with rendered ground-truth depth).
mod common;

use std::path::Path;

use sphere::assets::write_demo_dataset;
use sphere::data::image::read_depth_png;
use sphere::data::points::read_points;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn stereo_writes_depth_disparity_and_points_of_the_demo_pair() {
    let tmp = tempfile::tempdir().unwrap();
    let (ok, text) = common::sphere_cmd(&[
        "stereo",
        "--out",
        s(tmp.path()),
        "--frames",
        "0",
        "--eval",
        "--write",
        "depth,disparity,points",
    ]);
    assert!(ok, "{text}");
    common::assert_on_adapter(&text);
    assert!(text.contains("D1 "), "{text}");
    let seq = tmp.path().join("sequences/00");
    let depth = read_depth_png(&seq.join("depth/000000.png")).unwrap();
    assert_eq!((depth.width, depth.height), (1241, 376));
    let truth = read_depth_png(&tmp.path().join("input/sequences/00/depth/000000.png")).unwrap();
    // Where both have depth, most stereo depths are within 5 % of the rendered ones
    // (measured 85.8 %).
    let (mut both, mut close) = (0, 0);
    for (&z, &t) in depth.metres.iter().zip(&truth.metres) {
        if z > 0.0 && t > 0.0 {
            both += 1;
            close += ((z - t).abs() <= 0.05 * t) as usize;
        }
    }
    println!("{close} of {both} depths within 5 %");
    assert!(both > 150_000 && close as f64 > 0.8 * both as f64);
    assert!(seq.join("disparity/000000.png").exists());
    let points = read_points(&seq.join("velodyne/000000.bin")).unwrap();
    // LiDAR frame: x forward, z up; the scene's buildings are at most 18 m high.
    let ahead = points.iter().filter(|p| p[0] > 0.0 && p[2] < 20.0).count();
    println!("{} points, {ahead} ahead and below 20 m", points.len());
    assert!(points.len() > 100_000 && ahead as f64 > 0.99 * points.len() as f64);
}

#[test]
fn stereo_names_a_missing_right_image() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("data");
    write_demo_dataset(&root).unwrap();
    let right = root.join("sequences/00/image_3/000001.png");
    std::fs::remove_file(&right).unwrap();
    let (ok, text) = common::sphere_cmd(&[
        "stereo",
        "--data",
        s(&root),
        "--sequences",
        "00",
        "--out",
        s(&tmp.path().join("o")),
    ]);
    assert!(!ok);
    assert!(text.contains("image_3/000001.png"), "{text}");
    // Options are checked before any work.
    let (ok, text) = common::sphere_cmd(&["stereo", "--out", s(tmp.path()), "--paths", "6"]);
    assert!(!ok);
    assert!(text.contains("4 or 8 paths"), "{text}");
}

/// `complete --depth velodyne` on demo frame 0, the only labelled one, with the
/// simulated scans (the embedded model was trained on stereo points): measured SC IoU
/// 55.04 and mIoU 25.46 (stereo, the default, 51.11 / 24.58 in tests/cli_demo.rs; no
/// depth 45.61 / 19.10); the floors sit just below. Its scores say they are
/// LiDAR-assisted.
#[test]
fn complete_with_the_velodyne_scans_scores_above_the_floor_and_says_so() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("data");
    write_demo_dataset(&root).unwrap();
    let out_dir = tmp.path().join("out");
    let (ok, text) = common::sphere_cmd(&[
        "complete",
        "--data",
        s(&root),
        "--sequences",
        "00",
        "--out",
        s(&out_dir),
        "--depth",
        "velodyne",
        "--eval",
    ]);
    assert!(ok, "{text}");
    assert!(
        text.contains("depth source: velodyne (LiDAR-assisted)"),
        "{text}"
    );
    common::assert_on_adapter(&text);
    let scores: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("scores.json")).unwrap()).unwrap();
    let txt = std::fs::read_to_string(out_dir.join("scores.txt")).unwrap();
    assert!(txt.contains("LiDAR-assisted"), "{txt}");
    assert_eq!(scores["depth_source"], "velodyne");
    assert_eq!(scores["lidar_assisted"], true);
    let get = |k: &str| {
        scores[k]
            .as_f64()
            .unwrap_or_else(|| panic!("no {k} in {scores}"))
    };
    let (miou, sc) = (get("miou"), get("sc_iou"));
    println!("velodyne: SC IoU {sc}, mIoU {miou}");
    assert!(
        sc > SC_IOU_FLOOR && miou > MIOU_FLOOR,
        "SC IoU {sc}, mIoU {miou}"
    );
}

const SC_IOU_FLOOR: f64 = 0.53;
const MIOU_FLOOR: f64 = 0.24;
