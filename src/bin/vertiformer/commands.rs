//! The `infer`, `info` and `init` subcommands.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use vertiformer::model::tensors::{self, TensorFile};
use vertiformer::model::weights::{HeadsSource, LoadOptions, LoadReport};
use vertiformer::model::{InputSet, Prediction, Preset, random};
use vertiformer::{Backend, Engine, Named, Precision, Result, Task, Weights};

/// The bundled default checkpoint: the small model trained on simulated driving
/// (`weights/MODEL_CARD.md`).
const BUNDLED: &[u8] = include_bytes!("../../../weights/vertiformer-small.safetensors");

/// Loads `path`, or the bundled checkpoint when `None`, saying which on stderr.
pub fn load_weights(path: Option<&Path>, heads: Option<usize>) -> Result<(Weights, LoadReport)> {
    let opts = LoadOptions { heads };
    match path {
        Some(p) => Weights::load(p, opts),
        None => {
            eprintln!(
                "note: using the bundled vertiformer-small checkpoint (trained in simulation, \
                 weights/MODEL_CARD.md); pass --weights for another"
            );
            Weights::from_file(
                &TensorFile::from_bytes(BUNDLED.to_vec(), "bundled checkpoint")?,
                opts,
            )
        }
    }
}

/// Loads the weights and builds an engine, printing load warnings and backend notes.
pub fn engine(
    path: Option<&Path>,
    heads: Option<usize>,
    (backend, precision): (Backend, Precision),
) -> Result<Engine> {
    let (weights, report) = load_weights(path, heads)?;
    for w in report.warnings() {
        eprintln!("warning: {w}");
    }
    let engine = Engine::with_precision(Arc::new(weights), backend, precision)?;
    if let Some(note) = engine.note() {
        eprintln!("note: {note}");
    }
    if let Some((_, env)) = gpu_style(&engine) {
        eprintln!(
            "note: GPU on {} ({env} forces the kernel style)",
            engine.adapter()
        );
    }
    Ok(engine)
}

/// The GPU kernels' style (`shared`, `direct`) on the GPU backend, with the environment
/// variable that forces it.
pub fn gpu_style(engine: &Engine) -> Option<(&'static str, &'static str)> {
    #[cfg(feature = "gpu")]
    return engine
        .gpu_style()
        .map(|s| (s.name(), vertiformer::gpu::STYLE_ENV));
    #[cfg(not(feature = "gpu"))]
    {
        let _ = engine;
        None
    }
}

/// `vertiformer infer`.
pub fn infer(
    weights: Option<&Path>,
    inputs: &Path,
    output: &Path,
    task: Option<Task>,
    backend: (Backend, Precision),
    heads: Option<usize>,
) -> Result<()> {
    let mut read = vec![("--inputs", inputs)];
    read.extend(weights.map(|w| ("--weights", w)));
    vertiformer::files::check_output("--output", output, &read)?;
    let engine = engine(weights, heads, backend)?;
    let set = InputSet::read(inputs)?;
    let batch = set.validate(engine.config())?;
    let task = task.unwrap_or_else(|| set.implied_task());
    let futures = set.futures(task)?;
    let start = Instant::now();
    let pred = engine.forward(&set.history(), &futures)?;
    let ms = start.elapsed().as_secs_f64() * 1e3;
    let p = engine.config().pred_len;
    // `Engine::forward` has refused a non-finite prediction: nothing NaN is written.
    tensors::write(
        output,
        &pred.tensors(p),
        Some(Prediction::metadata(task, engine.backend())),
    )?;
    println!(
        "{}: batch {batch}, {:.2} ms on {} ({}); wrote pred_poses [{batch},{p},6] and \
         pred_actions [{batch},{p},2] to {}",
        task.name(),
        ms,
        engine.backend(),
        engine.adapter(),
        output.display()
    );
    let show = |name: &str, v: &[f32], w: usize| {
        let row: Vec<String> = v[..w].iter().map(|x| format!("{x:+.4}")).collect();
        println!("  candidate 0, step 0 {name}: [{}]", row.join(", "));
    };
    show("pred_poses", &pred.poses, 6);
    show("pred_actions", &pred.actions, 2);
    Ok(())
}

/// The kernel family `engine` runs: the CPU's instruction-set family on the CPU backend
/// (`avx512`, `avx2`, `portable`; `avx512-bf16` for bf16 products), `wgsl` on the GPU.
pub fn kernel(engine: &Engine) -> &'static str {
    match (engine.backend(), engine.precision()) {
        (Backend::Gpu, _) => "wgsl",
        (_, Precision::Bf16) => "avx512-bf16",
        _ => vertiformer::cpu::Isa::detected().name(),
    }
}

/// `vertiformer info`.
pub fn info(weights: Option<&Path>, heads: Option<usize>, backend: Option<Backend>) -> Result<()> {
    let (w, report) = load_weights(weights, heads)?;
    let w = Arc::new(w);
    if let Some(b) = backend {
        let engine = Engine::new(w.clone(), b)?;
        println!("backend: {} on {}", engine.backend(), engine.adapter());
        if let Some((style, env)) = gpu_style(&engine) {
            println!("  GPU kernel style: {style} ({env} forces `shared` or `direct`)");
        }
        #[cfg(feature = "gpu")]
        if let Some(report) = engine.gpu_report() {
            for line in report.lines().skip(1) {
                println!("  {line}");
            }
        }
        if let Some(note) = engine.note() {
            println!("  ({note})");
        }
    }
    println!(
        "CPU kernels: {} (CPU features: {}; {} caps them)",
        vertiformer::cpu::Isa::detected(),
        vertiformer::cpu::Isa::feature_list(),
        vertiformer::cpu::isa::KERNELS_ENV
    );
    let c = w.config;
    let heads_from = match report.heads_source {
        Some(HeadsSource::Override) => "--heads",
        Some(HeadsSource::Metadata) => "metadata",
        _ => "default: no metadata",
    };
    println!("configuration (inferred from tensor shapes):");
    println!("  d_model          {}", c.d_model);
    println!("  nhead            {} ({heads_from})", c.nhead);
    println!("  dim_feedforward  {}", c.dim_feedforward);
    println!("  encoder_layers   {}", c.encoder_layers);
    println!("  decoder_layers   {}", c.decoder_layers);
    println!("  history_len      {}", c.history_len);
    println!("  pred_len         {}", c.pred_len);
    println!("  patch_size       {}", c.patch_size);
    let g = &w.patch;
    println!(
        "patch: {} m along the heading × {} m across, centre {:+} m ahead, {:?}, clip {} m{}",
        g.length,
        g.width,
        g.offset,
        g.axes,
        g.clip,
        if w.patch == vertiformer::world::PatchSpec::reference(c.patch_size) {
            " (the reference's crop)"
        } else {
            ""
        }
    );
    let s = w.sampling;
    if s.is_snapshot() {
        println!("steps: one snapshot per 1/3 s step");
    } else {
        println!(
            "steps: a log at {} samples per step ({} Hz), each step's delta and action the mean \
             of {} samples (vertiformer.sampling)",
            s.stride,
            3 * s.stride,
            s.average
        );
    }
    println!("parameters used by the forward: {}", w.parameter_count());
    let m = c.macs_per_candidate();
    println!(
        "GFLOP per candidate: forward {:.4} (encode {:.4}, decode {:.4}); decode against a \
         shared context {:.4}",
        m.forward_gflop(1),
        2.0 * m.encode as f64 / 1e9,
        2.0 * m.decode as f64 / 1e9,
        m.shared_decode_gflop(1)
    );
    if w.stats != Default::default() {
        println!("normalisation statistics: {:?}", w.stats);
    }
    let list = |title: &str, names: &[String]| {
        println!("{title} ({}):", names.len());
        for n in names {
            println!("  {n}");
        }
    };
    list("tensors used", &report.used);
    list("tensors derived", &report.derived);
    list("tensors ignored (training-only or unused)", &report.ignored);
    list("unknown tensors (ignored)", &report.unknown);
    Ok(())
}

/// `vertiformer init`.
pub fn init(preset: Preset, seed: u64, output: &Path) -> Result<()> {
    vertiformer::files::check_output("--output", output, &[])?;
    let cfg = preset.config();
    let ck = random::checkpoint(&cfg, seed);
    tensors::write(output, &ck.tensors, Some(ck.metadata))?;
    let params: usize = ck.tensors.iter().map(|(_, t)| t.data.len()).sum();
    println!(
        "wrote {} ({} tensors, {params} values, d_model {}, {} + {} layers), seed {seed}. \
         These are random numbers for benchmarks and tests, not a trained model.",
        output.display(),
        ck.tensors.len(),
        cfg.d_model,
        cfg.encoder_layers,
        cfg.decoder_layers
    );
    Ok(())
}
