//! Property-based fuzzing (proptest) of every input parser: calib.txt, poses.txt, voxel
//! and label files, point files, colour and depth PNGs, config JSON, safetensors
//! weights, npy and ply. Seeds are the real sample files of ../shared/data and the
//! fixtures; mutants are short lists of edits (truncate, flip, insert hostile values,
//! duplicate, delete). Each must give Ok or an Err naming the file — never a panic —
//! and memory stays bounded. The runs are deterministic (fixed proptest RNG).
//!
//! SPHERE_FUZZ_CASES mutants a target (default 2000, about 25 s in all); more for longer
//! runs, e.g. `SPHERE_FUZZ_CASES=100000 cargo test --release --test fuzz_parsers --
//! --nocapture`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use proptest::prelude::*;
use proptest::test_runner::{Config as ProptestConfig, RngAlgorithm, TestRng, TestRunner};

use sphere::data::VoxelGrid;

fn shared(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(rel)
}

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/tiny")
        .join(rel)
}

/// Inserted or written over the input by mutations: values parsers trip on.
const INTERESTING: &[&[u8]] = &[
    b"nan",
    b"inf",
    b"-1",
    b"1e39",
    b"99999999999999999999",
    b"\0",
    b"\n",
    b" ",
    b":",
    b"Tr:",
    b"{",
    b"}",
    b"\"",
    b",",
    &[0xff, 0xff, 0xff, 0xff],
    &[0, 0, 0, 0x80],
    &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f],
];

/// One edit of a seed file; positions are taken modulo the current length.
#[derive(Clone, Debug)]
enum Mutation {
    Truncate(u32),
    FlipBit(u32, u8),
    Insert(u32, u8),
    Overwrite(u32, u8),
    Duplicate(u32, u32, u32),
    Byte(u32, u8),
    Delete(u32, u8),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<u32>().prop_map(Mutation::Truncate),
        (any::<u32>(), any::<u8>()).prop_map(|(p, b)| Mutation::FlipBit(p, b)),
        (any::<u32>(), any::<u8>()).prop_map(|(p, i)| Mutation::Insert(p, i)),
        (any::<u32>(), any::<u8>()).prop_map(|(p, i)| Mutation::Overwrite(p, i)),
        (any::<u32>(), any::<u32>(), any::<u32>())
            .prop_map(|(a, b, c)| Mutation::Duplicate(a, b, c)),
        (any::<u32>(), any::<u8>()).prop_map(|(p, b)| Mutation::Byte(p, b)),
        (any::<u32>(), any::<u8>()).prop_map(|(p, n)| Mutation::Delete(p, n)),
    ]
}

fn apply(seed: &[u8], mutations: &[Mutation]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for m in mutations {
        let at = |p: u32, len: usize| p as usize % (len + 1);
        match *m {
            Mutation::Truncate(p) => v.truncate(at(p, v.len())),
            Mutation::FlipBit(p, b) => {
                if !v.is_empty() {
                    let i = p as usize % v.len();
                    v[i] ^= 1 << (b % 8);
                }
            }
            Mutation::Insert(p, i) => {
                let s = INTERESTING[i as usize % INTERESTING.len()];
                let i = at(p, v.len());
                v.splice(i..i, s.iter().copied());
            }
            Mutation::Overwrite(p, i) => {
                let s = INTERESTING[i as usize % INTERESTING.len()];
                let i = at(p, v.len());
                let end = (i + s.len()).min(v.len());
                v.splice(i..end, s.iter().copied());
            }
            Mutation::Duplicate(a, b, c) => {
                let (a, b) = (at(a, v.len()), at(b, v.len()));
                let chunk = v[a.min(b)..a.max(b)].to_vec();
                let c = at(c, v.len());
                v.splice(c..c, chunk);
            }
            Mutation::Byte(p, b) => {
                let i = at(p, v.len());
                v.insert(i, b);
            }
            Mutation::Delete(p, n) => {
                let i = at(p, v.len());
                let end = (i + (n % 16) as usize).min(v.len());
                v.drain(i..end);
            }
        }
    }
    v
}

/// Peak resident set of this process (VmHWM), bytes.
fn peak_rss() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// Fuzzes `parse(path)` with proptest-generated mutants of `seeds`, written to `file`
/// in a temp dir: a panic fails (and shrinks to a minimal list of edits), an error must
/// name the file, and no mutant may make the process's peak memory balloon.
fn fuzz(name: &str, file: &str, seeds: &[Vec<u8>], parse: impl Fn(&Path) -> Result<(), String>) {
    let cases: u32 = std::env::var("SPHERE_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(file);
    for s in seeds {
        std::fs::write(&path, s).unwrap();
        parse(&path).unwrap_or_else(|e| panic!("{name}: seed does not parse: {e}"));
    }
    let config = ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    };
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::deterministic_rng(RngAlgorithm::ChaCha));
    let errors = std::cell::Cell::new(0u32);
    let t0 = Instant::now();
    let strategy = (0..seeds.len(), prop::collection::vec(mutation(), 1..6));
    let result = runner.run(&strategy, |(i, mutations)| {
        std::fs::write(&path, apply(&seeds[i], &mutations)).unwrap();
        if let Err(e) = parse(&path) {
            errors.set(errors.get() + 1);
            prop_assert!(e.contains(file), "error does not name the file: {}", e);
        }
        Ok(())
    });
    if let Err(e) = result {
        panic!("{name}: {e}");
    }
    let peak = peak_rss();
    println!(
        "{name}: {cases} mutants in {:.1} s, {} rejected with an error, no panic; peak RSS {:.0} MiB",
        t0.elapsed().as_secs_f64(),
        errors.get(),
        peak as f64 / 1048576.0
    );
    assert!(
        peak < 2 << 30,
        "{name}: peak resident set {peak} bytes: an allocation is not bounded by the input"
    );
}

fn read(p: PathBuf) -> Vec<u8> {
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn prefix(p: PathBuf, n: usize) -> Vec<u8> {
    let mut v = read(p);
    v.truncate(n);
    v
}

#[test]
fn fuzz_calib() {
    let seeds = vec![
        read(shared("semantickitti/sequences/00/calib.txt")),
        read(shared("semantickitti/sequences/08/calib.txt")),
        read(shared("semantickitti/extras/calib_00_no_Tr.txt")),
    ];
    fuzz("calib", "calib.txt", &seeds, |p| {
        let c = sphere::data::calib::Calib::read(p).map_err(|e| e.to_string())?;
        let _ = c.tr();
        Ok(())
    });
}

#[test]
fn fuzz_poses() {
    let text = String::from_utf8(read(shared("semantickitti/sequences/00/poses.txt"))).unwrap();
    let seed: String = text.lines().take(40).map(|l| format!("{l}\n")).collect();
    fuzz("poses", "poses.txt", &[seed.into_bytes()], |p| {
        sphere::data::poses::read_poses(p)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
}

#[test]
fn fuzz_voxel_files() {
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let seeds = vec![read(shared(
        "semantickitti/sequences/00/voxels/000000.invalid",
    ))];
    fuzz("voxel mask", "000000.invalid", &seeds, |p| {
        sphere::data::voxels::read_mask(p, &grid)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
    let mut labels = vec![0u8; 256 * 256 * 32 * 2];
    labels[..8].copy_from_slice(&[40, 0, 10, 0, 72, 0, 0, 0]);
    fuzz("voxel labels", "000000.label", &[labels], |p| {
        sphere::data::voxels::read_completion_target(p, &grid, &sphere::data::SEMANTIC_KITTI)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
}

#[test]
fn fuzz_point_files() {
    fuzz(
        "points",
        "000000.bin",
        &[prefix(
            shared("semantickitti/sequences/00/velodyne/000000.bin"),
            16 * 512,
        )],
        |p| {
            sphere::data::points::read_points(p)
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    );
    fuzz(
        "point labels",
        "000000.label",
        &[prefix(
            shared("semantickitti/sequences/00/labels/000000.label"),
            4 * 512,
        )],
        |p| {
            sphere::data::points::read_point_labels(p)
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    );
}

#[test]
fn fuzz_images() {
    fuzz(
        "colour png",
        "000000.png",
        &[read(fixture("sequence/image_2/000000.png"))],
        |p| {
            sphere::data::image::read_rgb(p)
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    );
    let dir = tempfile::tempdir().unwrap();
    let depth = dir.path().join("d.png");
    let img = sphere::data::image::DepthImage {
        width: 37,
        height: 11,
        metres: (0..37 * 11).map(|i| i as f32 * 0.1).collect(),
    };
    sphere::data::image::write_depth_png(&depth, &img).unwrap();
    fuzz("depth png", "000000.png", &[read(depth)], |p| {
        sphere::data::image::read_depth_png(p)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
}

#[test]
fn fuzz_config_and_weights() {
    let cfg = read(Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/configs/tiny.json"));
    fuzz("config", "tiny.json", &[cfg], |p| {
        sphere::model::Config::read(p)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
    fuzz(
        "weights",
        "w.safetensors",
        &[read(fixture("weights.safetensors"))],
        |p| {
            let w = sphere::model::Weights::read(p).map_err(|e| e.to_string())?;
            match &w.config {
                Some(cfg) => w.check(cfg).map_err(|e| e.to_string()),
                None => Ok(()),
            }
        },
    );
}

#[test]
fn fuzz_exports() {
    let dir = tempfile::tempdir().unwrap();
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let mut labels = vec![0u8; grid.len()];
    labels[5] = 1;
    labels[70_000] = 9;
    let (npy, ply) = (dir.path().join("a.npy"), dir.path().join("a.ply"));
    sphere::data::export::write_npy(&npy, &grid, &labels).unwrap();
    sphere::data::export::write_ply(
        &ply,
        &grid,
        &sphere::data::SEMANTIC_KITTI,
        &labels,
        sphere::data::export::PlyGeometry::Cubes,
    )
    .unwrap();
    fuzz("npy", "x.npy", &[read(npy)], |p| {
        sphere::data::export::read_npy(p)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
    fuzz("ply", "x.ply", &[read(ply)], |p| {
        sphere::data::export::read_ply(p)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
}

#[test]
fn fuzz_kitti360_files() {
    use sphere::data::kitti360;
    // Indexed vehicle poses: the real 00 poses with a frame-index column (every other
    // frame, as KITTI-360 drops standing frames).
    let text = String::from_utf8(read(shared("semantickitti/sequences/00/poses.txt"))).unwrap();
    let seed: String = text
        .lines()
        .take(40)
        .enumerate()
        .filter(|(i, _)| i % 2 == 0)
        .map(|(i, l)| format!("{i} {l}\n"))
        .collect();
    fuzz("kitti360 poses", "poses.txt", &[seed.into_bytes()], |p| {
        kitti360::read_indexed_poses(p, kitti360::PoseFrame::Vehicle, &kitti360::CAM_TO_POSE)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
    // calibration/perspective.txt beside a valid calib_cam_to_velo.txt.
    let row = |m: &[[f64; 4]; 3]| {
        m.iter()
            .flatten()
            .map(|v| format!("{v:.9e}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let perspective = format!(
        "calib_time: 09-Jan-2012 13:57:47\nS_rect_00: 1.408000e+03 3.760000e+02\nP_rect_00: {}\nP_rect_01: {}\n",
        row(&kitti360::P_RECT_00),
        row(&kitti360::P_RECT_01)
    );
    let velo = row(&kitti360::CAM_TO_VELO);
    fuzz(
        "kitti360 calibration",
        "perspective.txt",
        &[perspective.into_bytes()],
        |p| {
            let dir = p.parent().unwrap();
            std::fs::write(dir.join("calib_cam_to_velo.txt"), &velo).unwrap();
            kitti360::read_calibration(dir)
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    );
    // The run record beside sphere complete's predictions.
    let record = sphere::complete::RunRecord {
        depth_source: "stereo".into(),
        lidar_assisted: false,
        dataset: "kitti360".into(),
        config: sphere::model::Config::named("tiny").unwrap().to_value(),
    };
    fuzz(
        "run record",
        sphere::complete::RUN_RECORD,
        &[serde_json::to_vec_pretty(&record).unwrap()],
        |p| {
            sphere::complete::RunRecord::read(p.parent().unwrap())
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    );
}
