//! `sphere complete` end to end on a small KITTI-layout sequence built from the tiny
//! fixtures: outputs equal the library's, `sphere eval` reads them, `--resume` after a
//! kill and `--shard` give the bytes of one uninterrupted run, a corrupt frame is
//! reported and skipped, Ctrl-C leaves no partial files.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use sphere::backend::Backend;
use sphere::complete::{Job, Sequences};
use sphere::data::grid::to_submission_grid;
use sphere::data::layout::Sequence;
use sphere::data::voxels::read_voxel_labels;
use sphere::data::{VoxelGrid, SEMANTIC_KITTI};
use sphere::input::DepthChoice;
use sphere::model::frame::{p2, projections};
use sphere::model::{Engine, EngineOptions, FrameInput, View, Weights};

const FRAMES: u32 = 6;
/// Frames of the sequence the kill and Ctrl-C tests interrupt: long enough (about 2 s of
/// work) that the signal, sent at the first prediction, always lands mid-run.
const LONG: u32 = 30;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny")
}

fn weights_path() -> PathBuf {
    fixtures().join("weights.safetensors")
}

/// ROOT/sequences/00 with FRAMES frames: the fixture images alternating, poses 0.7 m
/// apart, the fixture points for every frame, and ground truth for frames 0, 2, 4.
fn make_dataset(root: &Path) {
    make_sequence(root, FRAMES);
}

/// [`make_dataset`] with `frames` frames.
fn make_sequence(root: &Path, frames: u32) {
    let fx = fixtures().join("sequence");
    let seq = Sequence::new(root, "00");
    for d in ["image_2", "velodyne", "voxels"] {
        std::fs::create_dir_all(seq.dir.join(d)).unwrap();
    }
    std::fs::copy(fx.join("calib.txt"), seq.calib()).unwrap();
    let mut poses = String::new();
    for i in 0..frames {
        poses += &format!("1 0 0 0 0 1 0 0 0 0 1 {}\n", 0.7 * i as f64);
        std::fs::copy(fx.join(format!("image_2/{:06}.png", i % 2)), seq.image(i)).unwrap();
        std::fs::copy(fx.join("velodyne/000001.bin"), seq.velodyne(i)).unwrap();
    }
    std::fs::write(seq.poses(), poses).unwrap();
    // Ground truth: a band of road (raw 40) and cars (raw 10) on every other frame.
    let n = 256 * 256 * 32;
    for i in (0..frames.min(FRAMES)).step_by(2) {
        let labels: Vec<u16> = (0..n)
            .map(|v| match (v % 32, v / (256 * 32)) {
                (0..=2, 0..=100) => 40,
                (3..=5, 20..=40) => 10,
                _ => 0,
            })
            .collect();
        std::fs::write(seq.voxels(i, "label"), bytemuck::cast_slice(&labels)).unwrap();
        std::fs::write(seq.voxels(i, "invalid"), vec![0u8; n / 8]).unwrap();
    }
}

fn sphere(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_sphere"));
    c.args(args);
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    c
}

/// `sphere complete` of sequence 00 of `data` into `out` with the fixture weights.
fn complete_command(data: &Path, out: &Path, extra: &[&str]) -> Command {
    let weights = weights_path();
    let mut args = vec![
        "complete",
        "--data",
        data.to_str().unwrap(),
        "--sequences",
        "00",
        "--out",
        out.to_str().unwrap(),
        "--weights",
        weights.to_str().unwrap(),
        "--all-frames",
        "--depth",
        "velodyne",
    ];
    args.extend_from_slice(extra);
    sphere(&args)
}

fn complete(data: &Path, out: &Path, extra: &[&str]) -> Output {
    complete_command(data, out, extra).output().unwrap()
}

/// Starts `sphere complete` into `out`; returns once its first prediction exists (a
/// run that writes none within 120 s fails the test).
fn spawn_until_first_prediction(data: &Path, out: &Path) -> std::process::Child {
    let mut child = complete_command(data, out, &[])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let first = Sequence::new(out, "00").prediction(0);
    let t0 = Instant::now();
    while !first.exists() {
        if t0.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("no prediction within 120 s");
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("sphere complete ended ({status}) before its first prediction");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    child
}

fn text(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr)
}

/// All files under `dir`, relative path -> bytes.
fn tree(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

fn predictions(dir: &Path) -> Vec<(String, Vec<u8>)> {
    tree(dir)
        .into_iter()
        .filter(|(p, _)| p.contains("predictions"))
        .collect()
}

#[test]
fn complete_then_eval_and_outputs_equal_the_library() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, out) = (tmp.path().join("data"), tmp.path().join("out"));
    make_dataset(&data);
    let o = complete(&data, &out, &["--export", "npy,ply", "--eval"]);
    println!("{}", text(&o));
    assert!(o.status.success(), "{}", text(&o));
    common::assert_on_adapter(&text(&o));
    assert!(
        text(&o).contains("6 frames completed, 0 skipped (already done), 0 failed"),
        "{}",
        text(&o)
    );
    assert!(
        text(&o).contains("voxel branch"),
        "stage summary missing: {}",
        text(&o)
    );
    let files = tree(&out);
    for i in 0..FRAMES {
        for f in [
            format!("predictions/{i:06}.label"),
            format!("npy/{i:06}.npy"),
            format!("ply/{i:06}.ply"),
        ] {
            assert!(files.iter().any(|(p, _)| p.ends_with(&f)), "missing {f}");
        }
    }
    assert!(out.join("scores.json").exists());

    // Frame 3 through the library: the same classes, upsampled to 256x256x32.
    let weights = Weights::read(&weights_path()).unwrap();
    let cfg = weights.config.clone().unwrap();
    let mut engine = Engine::new(
        &Backend::Gpu(common::ctx().clone()),
        &cfg,
        &weights,
        EngineOptions::default(),
    )
    .unwrap();
    let seq = Sequence::new(&data, "00");
    let calib = sphere::data::calib::Calib::read(&seq.calib()).unwrap();
    let poses = sphere::data::poses::read_poses(&seq.poses()).unwrap();
    let mats = projections(&cfg, &p2(&calib), &calib.tr().unwrap(), &poses, 3);
    let views = cfg
        .frames
        .iter()
        .zip(mats)
        .map(|(&off, m)| {
            m.map(|projection| View {
                image: sphere::data::image::read_rgb(&seq.image((3 + off) as u32)).unwrap(),
                projection,
                source: None,
            })
        })
        .collect();
    let points = sphere::data::points::read_points(&seq.velodyne(3)).unwrap();
    let pred = engine
        .run(&FrameInput {
            views,
            points: Some(points),
        })
        .unwrap();
    let want = to_submission_grid(&pred.labels, cfg.output_grid, [256, 256, 32]).unwrap();
    let raw = read_voxel_labels(
        &Sequence::new(&out, "00").prediction(3),
        &VoxelGrid::SEMANTIC_KITTI,
    )
    .unwrap();
    let got = SEMANTIC_KITTI
        .to_classes(&raw, Path::new("prediction"))
        .unwrap();
    assert_eq!(
        got, want,
        "CLI output differs from the library's prediction"
    );
    let present: std::collections::BTreeSet<u8> = got.iter().copied().collect();
    assert!(present.len() > 1, "a constant prediction: {present:?}");

    // sphere eval reads the submission layout and agrees with --eval.
    let scores_dir = tmp.path().join("scores");
    let o = sphere(&[
        "eval",
        "--gt",
        data.to_str().unwrap(),
        "--pred",
        out.to_str().unwrap(),
        "--sequences",
        "00",
        "--out",
        scores_dir.to_str().unwrap(),
    ])
    .output()
    .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let a: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("scores.json")).unwrap()).unwrap();
    let b: serde_json::Value =
        serde_json::from_slice(&std::fs::read(scores_dir.join("scores.json")).unwrap()).unwrap();
    assert_eq!(a["iou_completion"], b["iou_completion"]);
    assert_eq!(a["iou_mean"], b["iou_mean"]);
}

#[test]
fn resume_after_a_kill_gives_identical_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, full, killed) = (
        tmp.path().join("data"),
        tmp.path().join("full"),
        tmp.path().join("killed"),
    );
    make_sequence(&data, LONG);
    assert!(complete(&data, &full, &[]).status.success());

    let mut child = spawn_until_first_prediction(&data, &killed);
    child.kill().unwrap();
    child.wait().unwrap();
    let partial = predictions(&killed).len();
    println!("killed after {partial} of {LONG} predictions");
    assert!(
        (1..LONG as usize).contains(&partial),
        "the kill must leave frames undone: {partial} of {LONG} written"
    );
    let o = complete(&data, &killed, &["--resume"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        predictions(&killed),
        predictions(&full),
        "resumed outputs differ from an uninterrupted run"
    );
    assert!(
        !tree(&killed).iter().any(|(p, _)| p.ends_with(".tmp")),
        "temporary files left behind"
    );
    assert!(
        text(&o).contains(&format!(
            "{} frames completed, {partial} skipped",
            LONG as usize - partial
        )),
        "the resume redoes only the undone frames: {}",
        text(&o)
    );
    // A second resume has nothing to do.
    let o = complete(&data, &killed, &["--resume"]);
    assert!(
        text(&o).contains(&format!("0 frames completed, {LONG} skipped")),
        "{}",
        text(&o)
    );
}

#[test]
fn shards_together_equal_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, one, sharded) = (
        tmp.path().join("data"),
        tmp.path().join("one"),
        tmp.path().join("sharded"),
    );
    make_dataset(&data);
    assert!(complete(&data, &one, &[]).status.success());
    let a = complete(&data, &sharded, &["--shard", "0/2"]);
    assert!(text(&a).contains("3 frames completed"), "{}", text(&a));
    let b = complete(&data, &sharded, &["--shard", "1/2"]);
    assert!(b.status.success(), "{}", text(&b));
    assert_eq!(predictions(&sharded), predictions(&one));
    let bad = complete(&data, &sharded, &["--shard", "2/2"]);
    assert!(
        !bad.status.success() && text(&bad).contains("0 <= i < n"),
        "{}",
        text(&bad)
    );
}

#[test]
fn a_corrupt_frame_is_reported_and_skipped() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, out) = (tmp.path().join("data"), tmp.path().join("out"));
    make_dataset(&data);
    let seq = Sequence::new(&data, "00");
    // The last frame's image (no later frame reads it as a past view) and frame 4's points.
    std::fs::write(seq.image(5), b"not a png").unwrap();
    std::fs::write(seq.velodyne(4), [0u8; 10]).unwrap();
    let o = complete(&data, &out, &[]);
    let t = text(&o);
    println!("{t}");
    assert!(!o.status.success());
    assert!(
        t.contains("4 frames completed, 0 skipped (already done), 2 failed"),
        "{t}"
    );
    assert!(t.contains("00/000005") && t.contains("000005.png"), "{t}");
    assert!(t.contains("00/000004") && t.contains("000004.bin"), "{t}");
    assert!(t.contains("2 of 6 frames failed"), "{t}");
    let preds = predictions(&out);
    assert_eq!(preds.len(), 4);
    assert!(!preds
        .iter()
        .any(|(p, _)| p.ends_with("000005.label") || p.ends_with("000004.label")));
}

#[test]
fn ctrl_c_stops_cleanly_without_partial_files() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, out) = (tmp.path().join("data"), tmp.path().join("out"));
    make_sequence(&data, LONG);
    let child = spawn_until_first_prediction(&data, &out);
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let o = child.wait_with_output().unwrap();
    let preds = predictions(&out);
    println!("{}", text(&o));
    println!(
        "stopped with {:?} after {} predictions",
        o.status,
        preds.len()
    );
    // The signal came mid-run: the current frame finished, the rest were left.
    assert!(
        (1..LONG as usize).contains(&preds.len()),
        "{} of {LONG} predictions",
        preds.len()
    );
    assert!(!o.status.success(), "an interrupted run must not exit 0");
    assert!(
        text(&o).contains(&format!(
            "interrupted after {} frames; rerun with --resume",
            preds.len()
        )),
        "{}",
        text(&o)
    );
    assert!(
        !tree(&out).iter().any(|(p, _)| p.ends_with(".tmp")),
        "temporary files left behind"
    );
    for (p, bytes) in &preds {
        assert_eq!(bytes.len(), 256 * 256 * 32 * 2, "{p} is partial");
    }
}

#[test]
fn sequence_names_cannot_escape_the_output_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, out) = (tmp.path().join("data"), tmp.path().join("out"));
    make_dataset(&data);
    for bad in ["../x", "..", "a/b", "/etc"] {
        let weights = weights_path();
        let o = sphere(&[
            "complete",
            "--data",
            data.to_str().unwrap(),
            "--sequences",
            bad,
            "--out",
            out.to_str().unwrap(),
            "--weights",
            weights.to_str().unwrap(),
        ])
        .output()
        .unwrap();
        assert!(!o.status.success());
        assert!(
            text(&o).contains("is not a plain directory name"),
            "{bad}: {}",
            text(&o)
        );
    }
    assert!(!tmp.path().join("x").exists());
}

#[test]
fn depth_png_back_projects_to_the_lidar_points() {
    use sphere::data::calib::Calib;
    use sphere::data::image::DepthImage;
    use sphere::input::depth_to_points;
    // Project known LiDAR points into a cam2 depth map, back-project, compare.
    let calib = Calib::read(&fixtures().join("sequence/calib.txt")).unwrap();
    let tr = calib.tr().unwrap();
    let p = calib.p[2];
    let (w, h) = (215usize, 65usize);
    let mut metres = vec![0.0f32; w * h];
    let mut truth = Vec::new();
    for (x, y, z) in [(10.0f64, 1.0, -1.0), (20.0, -3.0, 0.5), (6.0, 0.5, -1.5)] {
        let c0: Vec<f64> = (0..3)
            .map(|r| tr[r][0] * x + tr[r][1] * y + tr[r][2] * z + tr[r][3])
            .collect();
        let q: Vec<f64> = (0..3)
            .map(|r| p[r][0] * c0[0] + p[r][1] * c0[1] + p[r][2] * c0[2] + p[r][3])
            .collect();
        let (u, v) = (q[0] / q[2], q[1] / q[2]);
        let (ui, vi) = (u.round() as usize, v.round() as usize);
        assert!(ui < w && vi < h, "({x},{y},{z}) projects outside: {u} {v}");
        // Depth is cam2's z = q.z; put it at the pixel the point falls in.
        metres[vi * w + ui] = q[2] as f32;
        truth.push(((x, y, z), (u - ui as f64, v - vi as f64)));
    }
    let pts = depth_to_points(
        &DepthImage {
            width: w as u32,
            height: h as u32,
            metres,
        },
        &calib,
        &tr,
    );
    assert_eq!(pts.len(), 3);
    for ((x, y, z), _) in truth {
        let best = pts
            .iter()
            .map(|q| {
                ((q[0] as f64 - x).powi(2) + (q[1] as f64 - y).powi(2) + (q[2] as f64 - z).powi(2))
                    .sqrt()
            })
            .fold(f64::INFINITY, f64::min);
        // Rounding to the pixel centre moves a point by up to ~0.7 pixel at its depth.
        let tol = 0.75 * x / p[0][0];
        assert!(
            best < tol,
            "({x}, {y}, {z}) back-projects {best} m away (tolerance {tol})"
        );
    }
}

/// The library's `Job` (what the CLI builds) writes the same files as `sphere
/// complete`, and its `score` equals `--eval`'s scores.json.
#[test]
fn the_library_job_equals_the_cli() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_sequence(&data, 4);
    let cli_out = tmp.path().join("cli");
    let o = complete(&data, &cli_out, &["--eval"]);
    assert!(o.status.success(), "{}", text(&o));

    let lib_out = tmp.path().join("lib");
    let mut job = Job::new(&data, Sequences::Names(vec!["00".into()]), &lib_out);
    job.model.weights = Some(weights_path());
    job.depth = DepthChoice::Velodyne;
    job.all_frames = true;
    let backend = Backend::Gpu(common::ctx().clone());
    let prepared = job.prepare(&backend).unwrap();
    assert_eq!(prepared.frames.len(), 4);
    assert_eq!(prepared.depth().label(), "velodyne");
    let stop = std::sync::atomic::AtomicBool::new(false);
    let mut seen = 0;
    let result = prepared.run(&stop, |_| seen += 1);
    assert_eq!(seen, 4);
    assert_eq!(result.summary.done.len(), 4, "{:?}", result.summary.failed);
    assert_eq!(predictions(&lib_out), predictions(&cli_out));

    let report = result
        .score()
        .unwrap()
        .expect("frames 0 and 2 have ground truth");
    report.write(&lib_out).unwrap();
    let read = |d: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(d.join("scores.json")).unwrap()).unwrap()
    };
    let (a, b) = (read(&cli_out), read(&lib_out));
    assert_eq!(a["iou_completion"], b["iou_completion"]);
    assert_eq!(a["iou_mean"], b["iou_mean"]);
    assert_eq!(b["depth_source"], "velodyne");

    // Checked before any frame runs: a class count the dataset does not have.
    let mut bad = job.clone();
    bad.dataset = Some(sphere::data::Dataset::Kitti360);
    bad.out = tmp.path().join("bad");
    let err = bad
        .prepare(&backend)
        .err()
        .expect("20 classes against KITTI-360's 19");
    assert!(err.to_string().contains("predicts 20 classes"), "{err}");
    assert!(!bad.out.join("sequences").exists());
}

/// A sequence run in order encodes each image once: past views reuse the features of
/// their source file, with the same labels, V_voxel and V_gauss as encoding every view, on the
/// tests' adapter and on the cpu backend.
#[test]
fn each_image_is_encoded_once_per_sequence() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    make_sequence(&data, FRAMES);
    let weights = Weights::read(&weights_path()).unwrap();
    let cfg = weights.config.clone().unwrap();
    assert_eq!(cfg.frames, vec![0, -1]);
    let root = sphere::input::DatasetRoot::open(&data, None).unwrap();
    for backend in [Backend::Gpu(common::ctx().clone()), Backend::Cpu] {
        let mut runs = Vec::new();
        for reuse in [true, false] {
            let options = EngineOptions {
                reuse_images: reuse,
                keep_stages: true,
                ..Default::default()
            };
            let mut engine = Engine::new(&backend, &cfg, &weights, options).unwrap();
            let mut loader =
                sphere::input::FrameLoader::new(&root, &cfg, sphere::input::DepthSource::Velodyne);
            let mut out = Vec::new();
            for frame in 0..FRAMES {
                let input = loader
                    .load(&sphere::input::JobFrame {
                        sequence: "00".into(),
                        frame,
                    })
                    .unwrap();
                let p = engine.run(&input).unwrap();
                // V_SSC = V_voxel + V_gauss.
                let stage = |n: &str| p.stages[n].to_bytes();
                out.push((p.labels.clone(), stage("V_voxel"), stage("V_gauss")));
            }
            // Frame 0 has no past view; every later frame reads the one before.
            let want = if reuse { FRAMES } else { 2 * FRAMES - 1 };
            assert_eq!(engine.images_encoded(), want as u64, "reuse {reuse}");
            if reuse {
                // The last frame again: both views reused, and the profile still holds
                // the scene graph's nodes.
                let last = sphere::input::JobFrame {
                    sequence: "00".into(),
                    frame: FRAMES - 1,
                };
                let again = engine.run(&loader.load(&last).unwrap()).unwrap();
                assert_eq!(engine.images_encoded(), FRAMES as u64);
                assert_eq!(again.labels, out.last().unwrap().0);
                let profile = engine.profile().expect("a profile of the scene graph");
                assert!(profile.nodes.iter().any(|n| n.name == "head"));
            }
            runs.push(out);
        }
        assert!(runs[0] == runs[1], "reused features changed the result");
    }
}
