//! The `bench` subcommand: time the forward on seeded random inputs so a user can size the
//! engine on their own robot computer. (The project's own performance numbers come from the
//! criterion benches in `benches/`.)

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use vertiformer::model::random;
use vertiformer::{Backend, Engine, Futures, History, Named, Precision, Result, Task};

use crate::{args, commands};

/// Arguments of `vertiformer bench`.
#[derive(Args)]
pub struct BenchArgs {
    /// Checkpoint. Default: the bundled small checkpoint.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Candidates per forward.
    #[arg(long, default_value_t = 1000, allow_hyphen_values = true)]
    batch: usize,
    /// Task.
    #[arg(long, value_parser = args::named::<Task>(), default_value_t = Task::Fkd)]
    task: Task,
    /// Backend.
    #[arg(long, value_parser = args::named::<Backend>(), default_value_t = Backend::Auto)]
    backend: Backend,
    /// Timed iterations (after warm-up).
    #[arg(long, default_value_t = 10, allow_hyphen_values = true)]
    iters: usize,
    /// Untimed warm-up iterations.
    #[arg(long, default_value_t = 2, allow_hyphen_values = true)]
    warmup: usize,
    /// Time the decoder only, against one context encoded for batch 1 and shared by all
    /// candidates (what a planner does in its first chunk).
    #[arg(long)]
    shared_context: bool,
    /// Attention heads override.
    #[arg(long, allow_hyphen_values = true)]
    heads: Option<usize>,
    /// Arithmetic of the products: `f32`; `bf16` (CPU backend, a CPU with AVX512-BF16); `f16`
    /// weights (GPU backend, an adapter with shader-f16).
    #[arg(long, value_parser = args::named::<Precision>(), default_value_t = Precision::F32)]
    precision: Precision,
    /// Random seed of the inputs.
    #[arg(long, default_value_t = 0, allow_hyphen_values = true)]
    seed: u64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Time one GPU GEMM `Y = X·Wᵀ + b` of shape `M,N,K` instead of the forward (GPU backend).
    #[arg(long, value_name = "M,N,K", value_parser = parse_gemm)]
    gemm: Option<(usize, usize, usize)>,
    /// With `--gemm`: products per submission (as a forward chains them), 1 to 64.
    #[arg(long, default_value_t = 20, allow_hyphen_values = true)]
    per_submit: usize,
}

/// `M,N,K`, each at least 1.
fn parse_gemm(s: &str) -> std::result::Result<(usize, usize, usize), String> {
    let v: Vec<usize> = s
        .split(',')
        .map(|d| d.trim().parse::<usize>().ok().filter(|&d| d > 0))
        .collect::<Option<_>>()
        .ok_or_else(|| format!("`{s}` is not M,N,K (three positive integers)"))?;
    match v[..] {
        [m, n, k] => Ok((m, n, k)),
        _ => Err(format!("`{s}` is not M,N,K (three positive integers)")),
    }
}

/// Runs the benchmark.
pub fn run(a: &BenchArgs) -> Result<()> {
    if let Some(shape) = a.gemm {
        return gemm(a, shape);
    }
    let engine = commands::engine(a.weights.as_deref(), a.heads, (a.backend, a.precision))?;
    let cfg = *engine.config();
    let task: Task = a.task;
    vertiformer::budget::check(
        "--batch",
        &format!("a forward of {} candidates", a.batch),
        vertiformer::budget::forward_bytes(&cfg, a.batch),
    )?;
    let set = random::inputs(&cfg, a.batch, a.seed);
    let futures: Futures<'_> = set.futures(task)?;
    let history = set.history();
    let shared = if a.shared_context {
        let one = random::inputs(&cfg, 1, a.seed);
        Some(engine.encode(&one.history())?)
    } else {
        None
    };
    let run_once = || -> Result<f64> {
        let start = Instant::now();
        match &shared {
            Some(ctx) => engine.decode(ctx, &futures, a.batch)?,
            None => engine.forward(&history, &futures)?,
        };
        Ok(start.elapsed().as_secs_f64() * 1e3)
    };
    for _ in 0..a.warmup {
        run_once()?;
    }
    let mut times = (0..a.iters.max(1))
        .map(|_| run_once())
        .collect::<Result<Vec<f64>>>()?;
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let (min, max) = (times[0], times[times.len() - 1]);
    let macs = cfg.macs_per_candidate();
    let gflop = if a.shared_context {
        macs.shared_decode_gflop(a.batch)
    } else {
        macs.forward_gflop(a.batch)
    };
    let gflops = gflop / (median / 1e3);
    let what = if a.shared_context {
        "decode (shared context)"
    } else {
        "forward"
    };
    let kernel = commands::kernel(&engine);
    let profile = if a.shared_context {
        None
    } else {
        gpu_profile(&engine, &history, &futures)?
    };
    if a.json {
        let obj = serde_json::json!({
            "backend": engine.backend().name(),
            "kernel": kernel,
            "gpu_style": commands::gpu_style(&engine).map(|(s, _)| s),
            "precision": engine.precision().name(),
            "adapter": engine.adapter(),
            "batch": a.batch,
            "task": task.name(),
            "what": what,
            "iters": times.len(),
            "median_ms": median,
            "min_ms": min,
            "max_ms": max,
            "gflop_per_forward": gflop,
            "gflop_per_s": gflops,
            "dispatches": profile.as_ref().map(|p| p.0),
            "breakdown": profile.as_ref().and_then(|p| p.1.clone()),
        });
        println!("{obj}");
    } else {
        println!(
            "{} {what}, batch {}, {} on {} ({}, {kernel} kernels): median {median:.3} ms, min {min:.3} ms, \
             max {max:.3} ms over {} runs; {gflop:.2} GFLOP per call, {gflops:.1} GFLOP/s",
            task.name(),
            a.batch,
            cfg.d_model,
            engine.backend(),
            engine.adapter(),
            times.len()
        );
        if let Some((dispatches, by)) = &profile {
            let by = by
                .as_ref()
                .map_or("no timestamp queries".into(), |b| b.to_string());
            println!("  one forward: {dispatches} dispatches; device ms by kernel class: {by}");
        }
    }
    Ok(())
}

/// A forward's dispatch count and its device milliseconds by kernel class (an object; `None`
/// where the adapter has no timestamp queries).
type Profile = (usize, Option<serde_json::Value>);

/// On the GPU backend, one more forward with every dispatch timed
/// ([`vertiformer::gpu::GpuModel::profile_forward`]); `None` on the CPU.
fn gpu_profile(engine: &Engine, h: &History<'_>, f: &Futures<'_>) -> Result<Option<Profile>> {
    #[cfg(feature = "gpu")]
    {
        let Some(p) = engine.profile_gpu_forward(h, f)? else {
            return Ok(None);
        };
        let by = p.by_class.map(|v| {
            let m = v.into_iter().map(|(c, ms)| (c.to_string(), ms.into()));
            serde_json::Value::Object(m.collect())
        });
        Ok(Some((p.dispatches, by)))
    }
    #[cfg(not(feature = "gpu"))]
    {
        let _ = (engine, h, f);
        Ok(None)
    }
}

/// `bench --gemm M,N,K`: `--per-submit` GPU products per submission, `--iters` submissions
/// after `--warmup`; the median time per product and its GFLOP/s.
fn gemm(a: &BenchArgs, (m, n, k): (usize, usize, usize)) -> Result<()> {
    if a.backend != Backend::Gpu {
        return Err(vertiformer::Error::input(
            "--gemm",
            "times the GPU GEMM: pass --backend gpu",
        ));
    }
    #[cfg(feature = "gpu")]
    {
        use vertiformer::bench_support::GemmBench;
        if !(1..=GemmBench::MAX_PER_SUBMIT).contains(&a.per_submit) {
            return Err(vertiformer::Error::input(
                "--per-submit",
                format!(
                    "{} is not in 1..={}",
                    a.per_submit,
                    GemmBench::MAX_PER_SUBMIT
                ),
            ));
        }
        vertiformer::budget::check(
            "--gemm",
            &format!("a {m}×{k} by {n}×{k} product"),
            4 * (m * k + n * k + m * n) as u64,
        )?;
        let gpu = vertiformer::gpu::Gpu::new()?;
        let mut bench = GemmBench::new(&gpu, (m, n, k), a.seed, a.precision)?;
        for _ in 0..a.warmup {
            bench.run(a.per_submit)?;
        }
        let mut times = (0..a.iters.max(1))
            .map(|_| {
                let start = Instant::now();
                bench.run(a.per_submit)?;
                Ok(start.elapsed().as_secs_f64() * 1e3 / a.per_submit as f64)
            })
            .collect::<Result<Vec<f64>>>()?;
        times.sort_by(f64::total_cmp);
        let median = times[times.len() / 2];
        let gflops = 2.0 * (m * n * k) as f64 / (median / 1e3) / 1e9;
        if a.json {
            let obj = serde_json::json!({
                "backend": "gpu",
                "what": "gemm",
                "adapter": gpu.describe(),
                "gpu_style": gpu.style().name(),
                "gemm_kernel": bench.variant(),
                "precision": a.precision.name(),
                "m": m, "n": n, "k": k,
                "per_submit": a.per_submit,
                "iters": times.len(),
                "median_ms": median,
                "gflop_per_s": gflops,
            });
            println!("{obj}");
        } else {
            println!(
                "gemm {m}×{n}×{k} on {} ({} kernel, {} weights): median {median:.3} ms per \
                 product ({} per submission, {} submissions), {gflops:.1} GFLOP/s",
                gpu.describe(),
                bench.variant(),
                a.precision.name(),
                a.per_submit,
                times.len()
            );
        }
        Ok(())
    }
    #[cfg(not(feature = "gpu"))]
    {
        let _ = (m, n, k);
        Err(vertiformer::Error::input(
            "--gemm",
            "times the GPU GEMM, and vertiformer was built without the `gpu` feature",
        ))
    }
}
