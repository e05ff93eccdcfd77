//! A bounded mutation fuzzer over every input parser: calib.txt, poses.txt, voxel and
//! label files, point files, colour and depth PNGs, config JSON, safetensors weights,
//! npy and ply. Seeds are the real sample files of ../shared/data and the fixtures;
//! each mutant must give Ok or an Err — never a panic.
//!
//! Each target runs for SPHERE_FUZZ_SECONDS (default 3 s, so about 40 s in all in CI);
//! set it higher for longer runs, e.g. `SPHERE_FUZZ_SECONDS=600 cargo test --release
//! --test fuzz_parsers -- --nocapture`.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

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

/// xorshift64*: deterministic, seeded per target.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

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

fn mutate(rng: &mut Rng, seed: &[u8]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let len = v.len().max(1);
        match rng.below(7) {
            0 => v.truncate(rng.below(len)),
            1 => {
                for _ in 0..1 + rng.below(8) {
                    if !v.is_empty() {
                        let i = rng.below(v.len());
                        v[i] ^= 1 << rng.below(8);
                    }
                }
            }
            2 => {
                let i = rng.below(len);
                let s = INTERESTING[rng.below(INTERESTING.len())];
                v.splice(i.min(v.len())..i.min(v.len()), s.iter().copied());
            }
            3 => {
                let i = rng.below(len);
                let s = INTERESTING[rng.below(INTERESTING.len())];
                let end = (i + s.len()).min(v.len());
                v.splice(i.min(v.len())..end, s.iter().copied());
            }
            4 => {
                let (a, b) = (rng.below(len), rng.below(len));
                let (a, b) = (a.min(b).min(v.len()), a.max(b).min(v.len()));
                let chunk = v[a..b].to_vec();
                let at = rng.below(v.len() + 1);
                v.splice(at..at, chunk);
            }
            5 => {
                let i = rng.below(len).min(v.len());
                v.insert(i, rng.next() as u8);
            }
            _ => {
                let i = rng.below(len).min(v.len());
                let n = rng.below(16).min(v.len() - i);
                v.drain(i..i + n);
            }
        }
    }
    v
}

/// Fuzzes `parse(path)` with mutants of `seeds`, written to `file` in a temp dir.
fn fuzz(name: &str, file: &str, seeds: &[Vec<u8>], parse: impl Fn(&Path) -> Result<(), String>) {
    let seconds: f64 = std::env::var("SPHERE_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3.0);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(file);
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ name.len() as u64 ^ (file.len() as u64) << 32);
    let t0 = Instant::now();
    let (mut runs, mut errors) = (0u64, 0u64);
    // The seeds themselves parse.
    for s in seeds {
        std::fs::write(&path, s).unwrap();
        parse(&path).unwrap_or_else(|e| panic!("{name}: seed does not parse: {e}"));
    }
    while t0.elapsed() < Duration::from_secs_f64(seconds) {
        let pick = rng.below(seeds.len());
        let input = mutate(&mut rng, &seeds[pick]);
        std::fs::write(&path, &input).unwrap();
        match catch_unwind(AssertUnwindSafe(|| parse(&path))) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                errors += 1;
                assert!(
                    e.contains(file),
                    "{name}: error does not name the file: {e}"
                );
            }
            Err(_) => {
                let keep = std::env::temp_dir().join(format!("sphere-fuzz-crash-{name}"));
                std::fs::write(&keep, &input).unwrap();
                panic!("{name}: parser panicked; input kept at {}", keep.display());
            }
        }
        runs += 1;
    }
    println!("{name}: {runs} mutants in {seconds} s, {errors} rejected with an error, no panic");
    assert!(runs > 10, "{name}: too few runs");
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
