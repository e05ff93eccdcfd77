//! `sphere bench kernels`: GFLOP/s of the heavy kernels on the chosen backend next
//! to the plain CPU references, in the same process.
use std::time::Instant;

use clap::{Args, Subcommand};
use sphere::graph::cpu::CpuExecutor;
use sphere::ops::conv::Conv;
use sphere::ops::matmul::MatMul;
use sphere::selfcheck::random_tensor;
use sphere::{DType, Graph, HostTensor};

use super::common::BackendArgs;

#[derive(Args, Debug)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

#[derive(Subcommand, Debug)]
pub enum BenchWhat {
    /// Micro-benchmarks of conv3d 3x3x3 (C=32, C=128) and matmul 1024^3.
    Kernels {
        #[command(flatten)]
        backend: BackendArgs,
        /// Timed runs per kernel (the median is reported).
        #[arg(long, default_value_t = 5)]
        runs: usize,
        /// Skip the CPU reference (it is slow).
        #[arg(long)]
        no_cpu: bool,
    },
    /// The whole network on a synthetic frame: time per stage, total, memory.
    Model(ModelBenchArgs),
    /// Semi-global matching of the embedded demo pair, cropped: time per stage, total.
    Stereo(StereoBenchArgs),
}

#[derive(Args, Debug)]
pub struct StereoBenchArgs {
    #[command(flatten)]
    pub backend: BackendArgs,
    /// Crop width (top-left of the 1241x376 demo pair; KITTI's common size by default).
    #[arg(long, default_value_t = 1226)]
    pub width: u32,
    /// Crop height.
    #[arg(long, default_value_t = 370)]
    pub height: u32,
    /// Timed runs after one warm-up (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    #[command(flatten)]
    pub sgm: super::stereo::SgmArgs,
}

#[derive(Args, Debug)]
pub struct ModelBenchArgs {
    #[command(flatten)]
    pub backend: BackendArgs,
    /// Shipped config name (full, small, tiny).
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Weights file (default: random weights for the config).
    #[arg(long)]
    pub weights: Option<std::path::PathBuf>,
    /// Timed runs after one warm-up (the median total is reported).
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also save the weights used (e.g. the random ones) to this safetensors file, so
    /// the PyTorch comparison can load the same model.
    #[arg(long)]
    pub write_weights: Option<std::path::PathBuf>,
    /// Also list the N slowest nodes of the last run (name, ms, GFLOP/s).
    #[arg(long, default_value_t = 0)]
    pub nodes: usize,
    /// Also time every launch (one submission each) and list the N kernels
    /// (shader:entry) with the most time over the last run: ms, launches, share.
    /// GPU adapters only; node times then include a submission's overhead a launch.
    #[arg(long, default_value_t = 0)]
    pub kernels: usize,
    /// Storage of the feature maps: f32, or f16 (f32 arithmetic).
    #[arg(long, value_enum, default_value = "f32")]
    pub precision: sphere::model::Precision,
}

struct Case {
    name: String,
    graph: Graph,
    inputs: Vec<(sphere::ValueId, HostTensor)>,
    flops: f64,
}

fn conv3d_case(c: usize, dims: [usize; 3]) -> anyhow::Result<Case> {
    let mut g = Graph::new();
    let x = g.input("x", &[c, dims[0], dims[1], dims[2]], DType::F32);
    let conv = Conv::new(random_tensor(&[c, c, 3, 3, 3], 1), Some(vec![0.1; c]), 1, 1).relu(true);
    let y = g.add("conv3d", conv, &[x])?;
    g.output(y);
    let voxels: usize = dims.iter().product();
    Ok(Case {
        name: format!("conv3d 3x3x3 C={c} {}x{}x{}", dims[0], dims[1], dims[2]),
        graph: g,
        inputs: vec![(x, random_tensor(&[c, dims[0], dims[1], dims[2]], 2))],
        flops: 2.0 * (voxels * c * c * 27) as f64,
    })
}

fn matmul_case(n: usize) -> anyhow::Result<Case> {
    let mut g = Graph::new();
    let a = g.input("a", &[n, n], DType::F32);
    let b = g.input("b", &[n, n], DType::F32);
    let y = g.add("matmul", MatMul, &[a, b])?;
    g.output(y);
    Ok(Case {
        name: format!("matmul {n}x{n}x{n}"),
        graph: g,
        inputs: vec![
            (a, random_tensor(&[n, n], 3)),
            (b, random_tensor(&[n, n], 4)),
        ],
        flops: 2.0 * (n * n * n) as f64,
    })
}

/// A `/proc/self/status` field in bytes (Linux), e.g. "VmHWM" (peak resident set).
fn proc_status_bytes(field: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    let (backend, runs, no_cpu) = match &args.what {
        BenchWhat::Kernels {
            backend,
            runs,
            no_cpu,
        } => (backend, runs, no_cpu),
        BenchWhat::Model(m) => return bench_model(m),
        BenchWhat::Stereo(a) => return bench_stereo(a),
    };
    let backend = backend.open()?;
    println!("backend: {}", backend.name());
    let cases = [
        conv3d_case(32, [32, 32, 16])?,
        conv3d_case(128, [16, 16, 16])?,
        matmul_case(1024)?,
    ];
    println!(
        "{:<34} {:>10} {:>9} {:>10} {:>9} {:>8} {:>10}",
        "kernel", "ms", "GFLOP/s", "cpu ms", "GFLOP/s", "speedup", "max diff"
    );
    for case in cases {
        let refs: Vec<_> = case.inputs.iter().map(|(id, t)| (*id, t)).collect();
        let mut exec = backend.executor(case.graph.clone())?;
        let out = exec.run(&refs)?; // warm-up: pipelines, first-touch
        let mut times = Vec::new();
        for _ in 0..(*runs).max(1) {
            let t0 = Instant::now();
            exec.run(&refs)?;
            let wall = t0.elapsed().as_secs_f64();
            // Prefer the device's own clock for the kernel; fall back to wall time.
            times.push(
                exec.profile()
                    .map(|p| p.total_seconds())
                    .filter(|s| *s > 0.0)
                    .unwrap_or(wall),
            );
        }
        let t = median(times);
        let (cpu_ms, cpu_gflops, diff) = if *no_cpu {
            ("-".to_string(), "-".to_string(), "-".to_string())
        } else {
            let t0 = Instant::now();
            let want = CpuExecutor::new(case.graph.clone())?.run(&refs)?;
            let tc = t0.elapsed().as_secs_f64();
            (
                format!("{:.1}", tc * 1e3),
                format!("{:.2}", case.flops / tc / 1e9),
                format!("{:.2e}", out[0].max_abs_diff(&want[0])),
            )
        };
        let speedup = cpu_ms
            .parse::<f64>()
            .map(|c| format!("{:.1}x", c / (t * 1e3)))
            .unwrap_or_else(|_| "-".into());
        println!(
            "{:<34} {:>10.1} {:>9.2} {:>10} {:>9} {:>8} {:>10}",
            case.name,
            t * 1e3,
            case.flops / t / 1e9,
            cpu_ms,
            cpu_gflops,
            speedup,
            diff
        );
    }
    Ok(())
}

fn bench_model(args: &ModelBenchArgs) -> anyhow::Result<()> {
    use sphere::model::random::random_weights;
    use sphere::model::stages::{stage_index, STAGES};
    use sphere::model::synthetic::synthetic_frame;
    use sphere::model::{Config, Engine, EngineOptions, Weights};

    let cfg = Config::named(&args.config)?;
    let weights = match &args.weights {
        Some(p) => Weights::read(p)?,
        None => random_weights(&cfg, 1),
    };
    if let Some(p) = &args.write_weights {
        weights.write(p, &cfg)?;
        eprintln!("wrote {}", p.display());
    }
    let backend = args.backend.open()?;
    let t0 = Instant::now();
    let options = EngineOptions {
        precision: args.precision,
        ..Default::default()
    };
    let mut engine = Engine::new(&backend, &cfg, &weights, options)?;
    if args.kernels > 0 {
        anyhow::ensure!(
            !matches!(backend, sphere::backend::Backend::Cpu),
            "--kernels times GPU launches; the cpu backend has none (use --nodes)"
        );
        engine.set_launch_timing(true);
    }
    let build = t0.elapsed().as_secs_f64();
    let frame = synthetic_frame(&cfg, 7);
    let t0 = Instant::now();
    engine.run(&frame)?;
    let first = t0.elapsed().as_secs_f64();
    let mut totals = Vec::new();
    let mut per_stage: Vec<Vec<f64>> = vec![Vec::new(); STAGES.len()];
    let mut flops = vec![0u64; STAGES.len()];
    let mut slowest: Vec<(String, f64, u64)> = Vec::new();
    let mut kernels = Vec::new();
    for _ in 0..args.runs.max(1) {
        let t0 = Instant::now();
        engine.run(&frame)?;
        totals.push(t0.elapsed().as_secs_f64());
        if let Some(p) = engine.profile() {
            let mut s = vec![0.0; STAGES.len()];
            flops = vec![0u64; STAGES.len()];
            kernels = p.kernels();
            slowest = p
                .nodes
                .iter()
                .map(|n| (n.name.clone(), n.seconds, n.flops))
                .collect();
            for n in &p.nodes {
                let i = stage_index(&n.name);
                s[i] += n.seconds;
                flops[i] += n.flops;
            }
            for (acc, v) in per_stage.iter_mut().zip(s) {
                acc.push(v);
            }
        }
    }
    let total = median(totals);
    let stage_times: Vec<f64> = per_stage
        .into_iter()
        .map(|v| if v.is_empty() { 0.0 } else { median(v) })
        .collect();
    let memory = engine.memory();
    if args.json {
        let stages: Vec<serde_json::Value> = STAGES
            .iter()
            .zip(&stage_times)
            .zip(&flops)
            .map(|((name, t), f)| serde_json::json!({"stage": name, "seconds": t, "gflop": *f as f64 / 1e9}))
            .collect();
        let out = serde_json::json!({
            "config": cfg.name, "backend": backend.name(), "build_seconds": build,
            "precision": format!("{:?}", args.precision).to_lowercase(),
            "first_run_seconds": first, "median_seconds": total, "runs": args.runs,
            "stages": stages,
            "kernels": kernels.iter().take(args.kernels).map(|k| serde_json::json!({
                "kernel": k.kernel, "seconds": k.seconds, "launches": k.count,
            })).collect::<Vec<_>>(),
            "planned_activation_bytes": memory.map(|m| m.0),
            "naive_activation_bytes": memory.map(|m| m.1),
            "weight_bytes": memory.map(|m| m.2),
            // On a software adapter device memory is host memory: the process's peak
            // resident set bounds what the run really used (weights on the host included).
            "peak_rss_bytes": proc_status_bytes("VmHWM"),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "config {} ({:?}) on {}: build {build:.2} s, first run {first:.2} s",
        cfg.name,
        args.precision,
        backend.name()
    );
    let staged: f64 = stage_times.iter().sum();
    println!(
        "{:<34} {:>10} {:>7} {:>9} {:>9}",
        "stage", "ms", "share", "GFLOP", "GFLOP/s"
    );
    for ((name, t), f) in STAGES.iter().zip(&stage_times).zip(&flops) {
        let gf = *f as f64 / 1e9;
        println!(
            "{name:<34} {:>10.1} {:>6.1}% {gf:>9.2} {:>9.2}",
            t * 1e3,
            100.0 * t / staged.max(1e-12),
            if *t > 0.0 { gf / t } else { 0.0 }
        );
    }
    println!(
        "{:<34} {:>10.1}  (sum of node times)",
        "total (device)",
        staged * 1e3
    );
    println!(
        "{:<34} {:>10.1}  (median of {} runs, wall clock)",
        "total per frame",
        total * 1e3,
        args.runs
    );
    slowest.sort_by(|a, b| b.1.total_cmp(&a.1));
    for (name, t, f) in slowest.iter().take(args.nodes) {
        println!(
            "  node {name:<40} {:>10.1} ms {:>7.2} GFLOP/s",
            t * 1e3,
            if *t > 0.0 { *f as f64 / 1e9 / t } else { 0.0 }
        );
    }
    let launched: f64 = kernels.iter().map(|k| k.seconds).sum();
    for k in kernels.iter().take(args.kernels) {
        println!(
            "  kernel {:<38} {:>10.1} ms {:>5} launches {:>6.1}%",
            k.kernel,
            k.seconds * 1e3,
            k.count,
            100.0 * k.seconds / launched.max(1e-12)
        );
    }
    if let Some((planned, naive, weights)) = memory {
        let mib = |b: u64| b as f64 / (1 << 20) as f64;
        println!(
            "device memory: activations planned {:.1} MiB (naive {:.1} MiB), weights {:.1} MiB, total {:.1} MiB",
            mib(planned),
            mib(naive),
            mib(weights),
            mib(planned + weights)
        );
    }
    if let Some(peak) = proc_status_bytes("VmHWM") {
        println!(
            "process peak resident set {:.1} MiB (includes device memory on a software adapter)",
            peak as f64 / (1 << 20) as f64
        );
    }
    Ok(())
}

fn bench_stereo(args: &StereoBenchArgs) -> anyhow::Result<()> {
    use sphere::data::image::{decode_rgb, RgbImage};
    use sphere::stereo::StereoMatcher;

    let demo = |rel: &str| -> anyhow::Result<RgbImage> {
        let (_, bytes) = sphere::assets::DEMO_FILES
            .iter()
            .find(|(p, _)| *p == rel)
            .ok_or_else(|| anyhow::anyhow!("no embedded {rel}"))?;
        Ok(decode_rgb(bytes, std::path::Path::new(rel))?)
    };
    let crop = |img: RgbImage| -> anyhow::Result<RgbImage> {
        let (w, h) = (args.width, args.height);
        anyhow::ensure!(
            w <= img.width && h <= img.height && w > 0 && h > 0,
            "crop {w}x{h} does not fit the {}x{} demo pair",
            img.width,
            img.height
        );
        let mut data = Vec::with_capacity((w * h * 3) as usize);
        for y in 0..h as usize {
            let row = y * img.width as usize * 3;
            data.extend_from_slice(&img.data[row..row + w as usize * 3]);
        }
        Ok(RgbImage {
            width: w,
            height: h,
            data,
        })
    };
    let left = crop(demo("sequences/00/image_2/000000.png")?)?;
    let right = crop(demo("sequences/00/image_3/000000.png")?)?;
    let cfg = args.sgm.config(sphere::stereo::SgmConfig::default());
    let backend = args.backend.open()?;
    let t0 = Instant::now();
    let mut m = StereoMatcher::new(&backend, left.width, left.height, &cfg)?;
    m.run(&left, &right)?;
    let first = t0.elapsed().as_secs_f64();
    let mut totals = Vec::new();
    let mut stages: Vec<(String, Vec<f64>, u64)> = Vec::new();
    for _ in 0..args.runs.max(1) {
        let t0 = Instant::now();
        m.run(&left, &right)?;
        totals.push(t0.elapsed().as_secs_f64());
        if let Some(p) = m.profile() {
            for (i, n) in p.nodes.iter().enumerate() {
                if stages.len() <= i {
                    stages.push((n.name.clone(), Vec::new(), n.flops));
                }
                stages[i].1.push(n.seconds);
            }
        }
    }
    println!(
        "stereo {}x{} on {}: {}; build + first run {first:.2} s",
        left.width,
        left.height,
        backend.name(),
        super::stereo::describe(&cfg)
    );
    println!(
        "{:<24} {:>10} {:>7} {:>16}",
        "stage", "ms", "share", "M cell updates/s"
    );
    let times: Vec<f64> = stages.iter().map(|s| median(s.1.clone())).collect();
    let sum: f64 = times.iter().sum();
    for ((name, _, work), t) in stages.iter().zip(&times) {
        println!(
            "{name:<24} {:>10.1} {:>6.1}% {:>16.1}",
            t * 1e3,
            100.0 * t / sum.max(1e-12),
            *work as f64 / t.max(1e-12) / 1e6
        );
    }
    println!(
        "{:<24} {:>10.1}  (sum of stage times)",
        "total (device)",
        sum * 1e3
    );
    println!(
        "{:<24} {:>10.1}  (median of {} runs, with upload and readback)",
        "wall per pair",
        median(totals) * 1e3,
        args.runs.max(1)
    );
    if let Some(b) = m.device_bytes() {
        println!(
            "planned device memory {:.1} MiB",
            b as f64 / (1u64 << 20) as f64
        );
    }
    Ok(())
}
