//! The offscreen renderer on llvmpipe: pictures of known scenes, checked pixel by pixel
//! (flat colours, top-down orthographic camera), and `sphere render` end to end.
mod common;

use std::collections::HashMap;

use glam::{Quat, Vec3};
use sphere::data::image::{read_rgb, RgbImage};
use sphere::data::{VoxelGrid, SEMANTIC_KITTI};
use sphere::viewer::camera::OrbitCamera;
use sphere::viewer::primitives::{Ellipsoid, Layers};
use sphere::viewer::render::{Renderer, Shading, BACKGROUND};
use sphere::viewer::scene::{
    ellipsoid_instances, voxel_instances, Mode, VoxelStyle, CORRECT, FALSE_NEGATIVE,
    FALSE_POSITIVE, WRONG_CLASS,
};

const ROAD: u8 = 9;
const CAR: u8 = 1;

fn rgb(class: u8) -> [u8; 3] {
    SEMANTIC_KITTI.class_rgb(class).unwrap()
}

/// Road on the bottom layer of the near half (x < 128), a 20 x 20 x 8 car at x 150..170.
fn known_scene() -> Vec<u8> {
    let [nx, ny, nz] = VoxelGrid::SEMANTIC_KITTI.dims;
    let mut v = vec![0u8; nx * ny * nz];
    for x in 0..nx {
        for y in 0..ny {
            for z in 0..nz {
                let i = (x * ny + y) * nz + z;
                if x < 128 && z == 0 {
                    v[i] = ROAD;
                }
                if (150..170).contains(&x) && (120..140).contains(&y) && z < 8 {
                    v[i] = CAR;
                }
            }
        }
    }
    v
}

fn renderer() -> Renderer {
    let ctx = common::ctx();
    let mut r = Renderer::new(&ctx.device, &ctx.queue, wgpu::TextureFormat::Rgba8Unorm);
    r.shading = Shading::Flat;
    r
}

fn top_camera() -> OrbitCamera {
    let g = VoxelGrid::SEMANTIC_KITTI;
    OrbitCamera::top_down(
        Vec3::new(25.6, 0.0, 0.0) + Vec3::new(0.0, 0.0, g.origin[2]),
        51.2,
    )
}

fn shares(img: &RgbImage) -> HashMap<[u8; 3], f64> {
    let mut m = HashMap::new();
    let n = (img.width * img.height) as f64;
    for p in img.data.chunks_exact(3) {
        *m.entry([p[0], p[1], p[2]]).or_insert(0.0) += 1.0 / n;
    }
    m
}

fn share(s: &HashMap<[u8; 3], f64>, c: [u8; 3]) -> f64 {
    s.get(&c).copied().unwrap_or(0.0)
}

fn render(pred: Option<&[u8]>, gt: Option<&[u8]>, style: &VoxelStyle) -> RgbImage {
    let cubes = voxel_instances(
        &VoxelGrid::SEMANTIC_KITTI,
        pred,
        gt,
        None,
        &SEMANTIC_KITTI,
        style,
    );
    renderer().render_image(
        &top_camera(),
        &Layers {
            cubes,
            spheres: Vec::new(),
        },
        512,
        512,
    )
}

#[test]
fn top_down_picture_has_each_class_in_its_area() {
    let scene = known_scene();
    let style = VoxelStyle {
        fill: 1.0,
        ..Default::default()
    };
    let img = render(Some(&scene), None, &style);
    let s = shares(&img);
    let (road, car, bg) = (
        share(&s, rgb(ROAD)),
        share(&s, rgb(CAR)),
        share(&s, BACKGROUND),
    );
    println!("road {road:.4} car {car:.4} background {bg:.4}");
    // Road covers half the grid, the car 400 of 65536 columns; the grid fills the picture.
    assert!((road - 0.5).abs() < 0.01, "road share {road}");
    assert!((car - 400.0 / 65536.0).abs() < 0.0015, "car share {car}");
    assert!((road + car + bg - 1.0).abs() < 1e-9, "other colours: {s:?}");
    // x forward is up in the picture: the road is the bottom half.
    let at = |x: u32, y: u32| {
        let i = 3 * (y * img.width + x) as usize;
        [img.data[i], img.data[i + 1], img.data[i + 2]]
    };
    assert_eq!(at(256, 400), rgb(ROAD));
    assert_eq!(at(256, 100), BACKGROUND);
    // Hidden classes are not drawn.
    let mut hidden = style.clone();
    hidden.hidden[ROAD as usize] = true;
    let s = shares(&render(Some(&scene), None, &hidden));
    assert_eq!(share(&s, rgb(ROAD)), 0.0);
    assert!(share(&s, rgb(CAR)) > 0.004);
    // Repeated renders give the same bytes.
    assert_eq!(render(Some(&scene), None, &style).data, img.data);
}

#[test]
fn error_view_of_a_perfect_prediction_has_no_error_colour() {
    let gt = known_scene();
    let style = VoxelStyle {
        mode: Mode::Error,
        fill: 1.0,
        ..Default::default()
    };
    let s = shares(&render(Some(&gt), Some(&gt), &style));
    for c in [FALSE_POSITIVE, FALSE_NEGATIVE, WRONG_CLASS] {
        assert_eq!(
            share(&s, c),
            0.0,
            "error colour {c:?} in a perfect prediction"
        );
    }
    assert!((share(&s, CORRECT) - 0.5 - 400.0 / 65536.0).abs() < 0.01);

    // Drop the car and call the road's far quarter car: false negatives where the car
    // was, wrong classes on a quarter of the road.
    let mut pred = gt.clone();
    for (i, v) in pred.iter_mut().enumerate() {
        let x = i / (256 * 32);
        if *v == CAR {
            *v = 0;
        } else if *v == ROAD && x >= 96 {
            *v = CAR;
        }
    }
    let s = shares(&render(Some(&pred), Some(&gt), &style));
    let (fn_, wrong) = (share(&s, FALSE_NEGATIVE), share(&s, WRONG_CLASS));
    println!("false negative {fn_:.4}, wrong class {wrong:.4}");
    assert!((fn_ - 400.0 / 65536.0).abs() < 0.0015);
    assert!((wrong - 0.125).abs() < 0.01);
    assert_eq!(share(&s, FALSE_POSITIVE), 0.0);
}

#[test]
fn side_by_side_shows_both_grids_and_gaussians_take_their_class_colour() {
    let gt = known_scene();
    let empty = vec![0u8; gt.len()];
    let style = VoxelStyle {
        mode: Mode::SideBySide,
        fill: 1.0,
        ..Default::default()
    };
    let cubes = voxel_instances(
        &VoxelGrid::SEMANTIC_KITTI,
        Some(&empty),
        Some(&gt),
        None,
        &SEMANTIC_KITTI,
        &style,
    );
    // Both grids in view: the ground truth 1.08 grid widths to the right (-y).
    let cam = OrbitCamera::top_down(Vec3::new(25.6, -27.6, -2.0), 120.0);
    let img = renderer().render_image(
        &cam,
        &Layers {
            cubes,
            spheres: Vec::new(),
        },
        600,
        600,
    );
    let s = shares(&img);
    assert!(share(&s, rgb(ROAD)) > 0.05, "{:?}", share(&s, rgb(ROAD)));
    // The empty prediction draws nothing: all road is right of the centre column.
    let left_road = img
        .data
        .chunks_exact(3)
        .enumerate()
        .filter(|(i, p)| (i % 600) < 280 && [p[0], p[1], p[2]] == rgb(ROAD))
        .count();
    assert_eq!(left_road, 0);

    // One opaque Gaussian of class car, 2 m sigma, seen from above: a disc of radius 2 m
    // (1 sigma) or 6 m (3 sigma) in the car colour.
    let g = Ellipsoid {
        mean: Vec3::new(25.6, 0.0, 0.0),
        sigma: Vec3::splat(2.0),
        rotation: Quat::IDENTITY,
        opacity: 1.0,
        class: CAR,
    };
    for k in [1.0f32, 3.0] {
        let spheres = ellipsoid_instances(&[g], k, &SEMANTIC_KITTI, &[]);
        let img = renderer().render_image(
            &top_camera(),
            &Layers {
                cubes: Vec::new(),
                spheres,
            },
            512,
            512,
        );
        let area = share(&shares(&img), rgb(CAR)) * 51.2 * 51.2;
        let want = std::f32::consts::PI * (2.0 * k) * (2.0 * k);
        println!("{k} sigma: disc of {area:.1} m^2, expected {want:.1}");
        assert!((area as f32 - want).abs() < 0.08 * want);
    }
}

#[test]
fn render_command_draws_the_demo_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let p = |n: &str| tmp.path().join(n).to_str().unwrap().to_string();
    // 3D with the model's Gaussians and anchors.
    let (ok, text) = common::sphere_cmd(&[
        "render",
        "--out",
        &p("scene.png"),
        "--gaussians",
        "--anchors",
        "--frustum",
        "--width",
        "320",
        "--height",
        "200",
    ]);
    assert!(ok, "{text}");
    common::assert_on_adapter(&text);
    let img = read_rgb(&tmp.path().join("scene.png")).unwrap();
    assert_eq!((img.width, img.height), (320, 200));
    let bg = share(&shares(&img), BACKGROUND);
    assert!(bg > 0.2 && bg < 0.95, "background share {bg}");
    // Ground truth only, bird's-eye: no model needed.
    let (ok, text) = common::sphere_cmd(&[
        "render",
        "--out",
        &p("bev.png"),
        "--pred",
        "none",
        "--mode",
        "ground-truth",
        "--view",
        "bev",
    ]);
    assert!(ok, "{text}");
    let img = read_rgb(&tmp.path().join("bev.png")).unwrap();
    assert_eq!((img.width, img.height), (512, 512));
    // Every column of the synthetic street has ground; colours are shaded by height.
    let colours = shares(&img).len();
    assert!(colours >= 8, "{colours} colours");
    // The prediction over the camera image.
    let (ok, text) = common::sphere_cmd(&["render", "--out", &p("image.png"), "--view", "image"]);
    assert!(ok, "{text}");
    assert_eq!(read_rgb(&tmp.path().join("image.png")).unwrap().width, 1241);
    // Bad options are clear errors.
    let (ok, text) = common::sphere_cmd(&[
        "render",
        "--out",
        &p("x.png"),
        "--hide",
        "unicorn",
        "--pred",
        "none",
    ]);
    assert!(!ok && text.contains("unicorn"), "{text}");
}
