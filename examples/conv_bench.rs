//! Times one convolution node on the GPU: `cargo run --release --example conv_bench --
//! IC OC D H W [BLOCK_MIB]` (a 3x3x3 conv, padding 1; D = 1 for a 3x3 2D conv; `K1=1`:
//! a 1x1 conv), with Winograd on (blocks of BLOCK_MIB MiB) and off, in one process
//! (`MODES=on`: on only; `NO_SUBGROUPS=1`: the portable kernels; `STRIDE=2`: stride 2,
//! where Winograd does not apply; `K=7`: a 7x7 (or any odd size) kernel; `RES=1`: with
//! a residual input, as in a ResNet block; `LAUNCHES=1`: also the time of each kernel,
//! every launch timed alone).
use std::sync::Arc;
use std::time::Instant;

use sphere::graph::gpu::GpuExecutor;
use sphere::ops::conv::Conv;
use sphere::ops::Op;
use sphere::selfcheck::{random_tensor, random_values};
use sphere::{DType, GpuContext, GpuOptions, Graph};

fn main() {
    let a: Vec<usize> = std::env::args()
        .skip(1)
        .map(|s| s.parse().expect("a number"))
        .collect();
    let (ic, oc, d, h, w) = (a[0], a[1], a[2], a[3], a[4]);
    let block = a.get(5).copied().unwrap_or(16);
    let ctx = Arc::new(
        GpuContext::new(&GpuOptions {
            no_subgroups: std::env::var_os("NO_SUBGROUPS").is_some(),
            ..Default::default()
        })
        .expect("adapter"),
    );
    let k = if std::env::var_os("K1").is_some() {
        1
    } else {
        std::env::var("K").map_or(3, |s| s.parse().expect("a kernel size"))
    };
    let (wshape, xshape) = if d == 1 {
        (vec![oc, ic, k, k], vec![ic, h, w])
    } else {
        (vec![oc, ic, k, k, k], vec![ic, d, h, w])
    };
    let x = random_tensor(&xshape, 1);
    let stride: usize = std::env::var("STRIDE").map_or(1, |s| s.parse().expect("a stride"));
    let modes: Vec<bool> = match std::env::var("MODES").as_deref() {
        Ok("on") => vec![true, true],
        _ => vec![true, false, true, false],
    };
    let residual = std::env::var_os("RES").is_some();
    for on in modes {
        let conv = Conv::new(
            random_tensor(&wshape, 2),
            Some(random_values(oc, 3)),
            stride,
            k / 2,
        )
        .relu(true)
        .winograd(on)
        .winograd_min_channels(1)
        .winograd_block_bytes(block << 20)
        .with_residual(residual)
        .storing(DType::F32);
        let mut g = Graph::new();
        let xv = g.input("x", &x.shape, DType::F32);
        let out_shape = conv.out_shape(&x.shape).expect("a shape");
        let r = random_tensor(&out_shape, 4);
        let rv = residual.then(|| g.input("r", &out_shape, DType::F32));
        let ins: Vec<_> = [Some(xv), rv].into_iter().flatten().collect();
        let y = g.add("conv", Op::new(conv), &ins).unwrap();
        g.output(y);
        let mut ex = GpuExecutor::new(&ctx, g).expect("executor");
        ex.set_launch_timing(std::env::var_os("LAUNCHES").is_some());
        let n = ex.dispatch_count();
        let feed: Vec<_> = [Some((xv, &x)), rv.map(|rv| (rv, &r))]
            .into_iter()
            .flatten()
            .collect();
        ex.run(&feed).unwrap();
        let t = Instant::now();
        ex.run(&feed).unwrap();
        let node_ms = ex.profile().map_or(f64::NAN, |p| p.total_seconds() * 1e3);
        println!(
            "winograd {on}: {:.1} ms, node {node_ms:.1} ms ({n} dispatches)",
            t.elapsed().as_secs_f64() * 1e3
        );
        for k in ex.profile().map(|p| p.kernels()).unwrap_or_default() {
            println!("  {} {:.1} ms x{}", k.kernel, k.seconds * 1e3, k.count);
        }
    }
}
