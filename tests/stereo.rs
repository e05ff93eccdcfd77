//! Semi-global matching: each stage's WGSL kernel against its CPU reference on small
//! odd-sized images (also with volumes split into row bands), and the accuracy of the
//! whole matcher on synthetic pairs with known disparity.
mod common;

use std::path::Path;
use std::sync::Arc;

use sphere::backend::Backend;
use sphere::data::calib::Calib;
use sphere::data::image::{read_depth_png, read_rgb, RgbImage};
use sphere::ops::stereo::{
    cost_words, Aggregate, Census, Cost, LrCheck, Median3, Texture, Wta, INVALID_COST,
};
use sphere::ops::{Op, OpKernel};
use sphere::stereo::{d1_error, Disparity, SgmConfig, StereoGeometry, StereoMatcher};
use sphere::{DType, GpuContext, HostTensor};

/// A deterministic hash noise, 0..=255.
fn noise(x: i64, y: i64, seed: u64) -> u8 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 29;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 32;
    (h & 255) as u8
}

fn packed(width: usize, height: usize, seed: u64) -> HostTensor {
    let px = (0..width * height)
        .map(|i| {
            let (x, y) = ((i % width) as i64, (i / width) as i64);
            noise(x, y, seed) as u32
                | (noise(x, y, seed + 1) as u32) << 8
                | (noise(x, y, seed + 2) as u32) << 16
        })
        .collect();
    HostTensor::u32(&[height, width], px)
}

/// A textured fronto-parallel background at disparity `bg` with a box at disparity
/// `fg` in front of it; returns (left, right, true left disparity).
fn box_scene(width: usize, height: usize, bg: usize, fg: usize) -> (RgbImage, RgbImage, Vec<f32>) {
    let (x0, x1) = (width as i64 * 2 / 5, width as i64 * 3 / 4);
    let (y0, y1) = (height as i64 / 4, height as i64 * 3 / 4);
    let inside = |x: i64, y: i64| x >= x0 && x < x1 && y >= y0 && y < y1;
    // Textures in scene coordinates, smoothed a little so matching is not trivial.
    let tex = |u: i64, y: i64, seed: u64| -> u8 {
        ((noise(u, y, seed) as u32 * 2
            + noise(u + 1, y, seed) as u32
            + noise(u, y + 1, seed) as u32)
            / 4) as u8
    };
    let mut left = Vec::with_capacity(width * height * 3);
    let mut right = Vec::with_capacity(width * height * 3);
    let mut truth = Vec::with_capacity(width * height);
    for y in 0..height as i64 {
        for x in 0..width as i64 {
            let (l, d) = if inside(x, y) {
                (tex(x, y, 7), fg)
            } else {
                (tex(x + 1000, y, 3), bg)
            };
            left.extend([l; 3]);
            truth.push(d as f32);
            // The right view sees scene column u at xr = u - d.
            let r = if inside(x + fg as i64, y) {
                tex(x + fg as i64, y, 7)
            } else {
                tex(x + bg as i64 + 1000, y, 3)
            };
            right.extend([r; 3]);
        }
    }
    let img = |data| RgbImage {
        width: width as u32,
        height: height as u32,
        data,
    };
    (img(left), img(right), truth)
}

/// Runs one stage on the GPU (poisoned buffers) and the CPU reference; returns every
/// output of both (for the aggregation only the sums: its carry rows are scratch).
fn run_stage(
    ctx: &Arc<GpuContext>,
    op: impl Into<Op>,
    inputs: &[HostTensor],
) -> (Vec<HostTensor>, Vec<HostTensor>) {
    let op = op.into();
    let keep = if op.kind() == "sgm_aggregate" {
        1
    } else {
        usize::MAX
    };
    common::run_node_outputs(ctx, op, inputs, keep)
}

fn assert_same(label: &str, got: &[HostTensor], want: &[HostTensor]) {
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert_eq!(g.shape, w.shape, "{label} output {i}: shape");
        match w.dtype() {
            DType::U32 => {
                let bad = g
                    .as_u32()
                    .iter()
                    .zip(w.as_u32())
                    .filter(|(a, b)| a != b)
                    .count();
                println!("{label} output {i}: {:?}, {bad} words differ", w.shape);
                assert_eq!(bad, 0, "{label} output {i}: {bad} words differ");
            }
            _ => {
                common::assert_close(&format!("{label} output {i}"), g, w, 1e-5, 1e-6);
            }
        }
    }
}

fn random_costs(height: usize, width: usize, disparities: usize, seed: u64) -> HostTensor {
    let dw = cost_words(disparities);
    let mut v = vec![0u32; height * width * dw];
    for p in 0..height * width {
        for d in 0..disparities {
            // Smooth in d plus noise, and the invalid cost now and then.
            let n = noise(p as i64, d as i64, seed) as u32;
            let c = if n > 250 {
                INVALID_COST
            } else {
                (n % 40 + (d as u32 * 7) % 23) % 63
            };
            v[p * dw + d / 4] |= c << (8 * (d % 4));
        }
    }
    HostTensor::u32(&[height, width, dw], v)
}

#[test]
fn census_and_cost_match_the_references() {
    let (w, h) = (45, 29);
    let left = packed(w, h, 1);
    let right = packed(w, h, 11);
    let (got, want) = run_stage(common::ctx(), Census, std::slice::from_ref(&left));
    assert_same("census 45x29", &got, &want);
    let cl = want[0].clone();
    let cr = run_stage(common::ctx(), Census, &[right]).1.remove(0);
    for d in [21, 32, 5] {
        let (got, want) = run_stage(
            common::ctx(),
            Cost { disparities: d },
            &[cl.clone(), cr.clone()],
        );
        assert_same(&format!("cost D={d}"), &got, &want);
    }
}

#[test]
fn aggregation_matches_the_reference_for_4_and_8_paths() {
    // The last two walk more than 1184 pixels of 192 disparities, past llvmpipe's
    // 65535-iteration loop limiter: their walks are cut into several launches.
    for (h, w, d, paths) in [
        (29, 45, 21, 4),
        (29, 45, 21, 8),
        (16, 32, 32, 8),
        (7, 5, 3, 8),
        (3, 1300, 192, 4),
        (1300, 3, 192, 8),
    ] {
        let cost = random_costs(h, w, d, 5);
        let op = Aggregate {
            disparities: d,
            p1: 7,
            p2: 90,
            paths,
        };
        let (got, want) = run_stage(common::ctx(), op, &[cost]);
        assert_same(
            &format!("aggregate {h}x{w} D={d} {paths} paths"),
            &got,
            &want,
        );
    }
}

#[test]
fn aggregation_in_row_bands_matches_the_whole_image() {
    // 16 KiB bindings: the sums (1980 B a row) split into 4 parts, the costs (1080 B a
    // row) into 2, so the bands follow both splits and paths cross band borders.
    let ctx = common::small_binding_ctx(16 << 10);
    let (h, w, d) = (29, 45, 21);
    for paths in [4, 8] {
        let op = Aggregate {
            disparities: d,
            p1: 7,
            p2: 90,
            paths,
        };
        let (got, want) = run_stage(&ctx, op, &[random_costs(h, w, d, 9)]);
        assert_same(&format!("aggregate in bands, {paths} paths"), &got, &want);
    }
    let (got, want) = run_stage(
        &ctx,
        Wta {
            disparities: d,
            uniqueness: 10,
        },
        &[aggregate_reference(h, w, d)],
    );
    assert_same("wta in bands", &got, &want);
}

fn aggregate_reference(h: usize, w: usize, d: usize) -> HostTensor {
    let op = Aggregate {
        disparities: d,
        p1: 7,
        p2: 90,
        paths: 4,
    };
    op.cpu(&[&random_costs(h, w, d, 3)]).remove(0)
}

#[test]
fn wta_lr_check_and_median_match_the_references() {
    let (h, w, d) = (29, 45, 21);
    let sums = aggregate_reference(h, w, d);
    let mut rejected = Vec::new();
    let mut wta = Vec::new();
    for uniqueness in [0, 3] {
        let op = Wta {
            disparities: d,
            uniqueness,
        };
        let (got, want) = run_stage(common::ctx(), op, std::slice::from_ref(&sums));
        assert_same(&format!("wta, uniqueness {uniqueness} %"), &got, &want);
        rejected.push(want[0].as_f32().iter().filter(|&&v| v < 0.0).count());
        wta = got;
    }
    println!("not unique: {rejected:?} of {} pixels", h * w);
    assert!(rejected[0] == 0 && rejected[1] > 0 && rejected[1] < h * w);
    let got = wta;
    // The later stages take the GPU's own disparities, so each kernel is judged alone.
    let (got, want) = run_stage(
        common::ctx(),
        LrCheck { max_diff: 1.0 },
        &[got[0].clone(), got[1].clone()],
    );
    assert_same("lr check", &got, &want);
    let invalid = want[0].as_f32().iter().filter(|&&v| v < 0.0).count();
    assert!(
        invalid > 0 && invalid < h * w,
        "lr check rejected {invalid} of {}",
        h * w
    );
    // Texture: the left half flat grey, the right half noise.
    let noisy = packed(w, h, 21);
    let img: Vec<u32> = (0..h * w)
        .map(|i| {
            if i % w < w / 2 {
                0x0080_8080
            } else {
                noisy.as_u32()[i]
            }
        })
        .collect();
    let img = HostTensor::u32(&[h, w], img);
    let (got, want) = run_stage(
        common::ctx(),
        Texture { min_contrast: 8 },
        &[img, got[0].clone()],
    );
    assert_same("texture", &got, &want);
    let flat_kept = (0..h * w)
        .filter(|i| i % w < w / 2 - 5 && want[0].as_f32()[*i] >= 0.0)
        .count();
    assert_eq!(flat_kept, 0, "the texture check kept flat pixels");
    let (got, want) = run_stage(common::ctx(), Median3, &[got[0].clone()]);
    assert_same("median3", &got, &want);
}

#[test]
fn matcher_recovers_a_box_in_front_of_a_wall() {
    let (w, h) = (161, 97);
    let (left, right, truth) = box_scene(w, h, 6, 17);
    let backend = Backend::Gpu(common::ctx().clone());
    let cfg = SgmConfig {
        disparities: 32,
        ..Default::default()
    };
    let disp = StereoMatcher::new(&backend, w as u32, h as u32, &cfg)
        .unwrap()
        .run(&left, &right)
        .unwrap();
    // Compare away from the left border, where the wall's match leaves the right image.
    let (mut valid, mut bad) = (0, 0);
    for y in 0..h {
        for x in 32..w {
            let d = disp.values[y * w + x];
            if d >= 0.0 {
                valid += 1;
                if (d - truth[y * w + x]).abs() > 1.0 {
                    bad += 1;
                }
            }
        }
    }
    let total = h * (w - 32);
    println!("box scene: {valid} of {total} pixels valid, {bad} off by more than 1 px");
    assert!(valid as f64 > 0.9 * total as f64, "density {valid}/{total}");
    assert!((bad as f64) < 0.01 * valid as f64, "{bad} bad of {valid}");

    // The cpu backend runs the same references end to end: identical disparities up
    // to the sub-pixel division.
    let cpu = StereoMatcher::new(&Backend::Cpu, w as u32, h as u32, &cfg)
        .unwrap()
        .run(&left, &right)
        .unwrap();
    let differ = cpu
        .values
        .iter()
        .zip(&disp.values)
        .filter(|(a, b)| (*a - *b).abs() > 1e-4)
        .count();
    assert!(differ <= 2, "{differ} pixels differ between backends");
}

/// The embedded demo pair (synthetic KITTI street, rendered ground-truth depth): D1 of
/// the default matcher. Measured on llvmpipe (2026-12-14): D1 3.01 % of the estimated
/// pixels at density 69.2 % (the points settings: 0.77 % at 19.2 %); the floors sit
/// above / below that.
#[test]
fn demo_pair_d1_error_stays_below_the_measured_floor() {
    let seq = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/demo/sequences/00");
    let left = read_rgb(&seq.join("image_2/000000.png")).unwrap();
    let right = read_rgb(&seq.join("image_3/000000.png")).unwrap();
    let truth = read_depth_png(&seq.join("depth/000000.png")).unwrap();
    let geom = StereoGeometry::from_calib(&Calib::read(&seq.join("calib.txt")).unwrap()).unwrap();
    assert!(
        (geom.baseline - 0.532).abs() < 0.01,
        "baseline {}",
        geom.baseline
    );
    let backend = Backend::Gpu(common::ctx().clone());
    let mut m =
        StereoMatcher::new(&backend, left.width, left.height, &SgmConfig::default()).unwrap();
    let disp: Disparity = m.run(&left, &right).unwrap();
    let e = d1_error(&disp, &truth, &geom).unwrap();
    println!(
        "demo pair: D1 {:.2} % of estimated pixels, {:.2} % of all (density {:.1} %)",
        100.0 * e.d1_valid(),
        100.0 * e.d1_all(),
        100.0 * e.density()
    );
    assert!(e.ground_truth > 100_000);
    assert!(e.d1_valid() < 0.04, "D1 {}", e.d1_valid());
    assert!(e.density() > 0.65, "density {}", e.density());

    // The depth branch's settings keep fewer, better pixels.
    let cfg = SgmConfig::for_points();
    let mut m = StereoMatcher::new(&backend, left.width, left.height, &cfg).unwrap();
    let p = d1_error(&m.run(&left, &right).unwrap(), &truth, &geom).unwrap();
    println!(
        "demo pair, points settings: D1 {:.2} % (density {:.1} %)",
        100.0 * p.d1_valid(),
        100.0 * p.density()
    );
    assert!(p.d1_valid() < 0.5 * e.d1_valid(), "D1 {}", p.d1_valid());
    assert!(p.density() > 0.15, "density {}", p.density());
}
