//! `vertiformer`: run, inspect, create and time VertiFormer checkpoints from the command line.

mod accuracy;
mod args;
mod bench;
mod collect;
mod commands;
mod eval;
mod plan;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use vertiformer::model::Preset;
use vertiformer::{Backend, Precision, Task};

/// VertiFormer kinodynamic model inference (CPU and GPU).
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the model on input tensors from a safetensors file.
    Infer {
        /// Checkpoint (safetensors, reference names). Default: the bundled small checkpoint.
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Inputs: `patches [B,T,S,S]`, `actions [B,T,2]`, `poses [B,T,6]`, optionally
        /// `future_actions [B,P,2]`, `future_poses [B,P,6]` (f32).
        #[arg(long)]
        inputs: PathBuf,
        /// Where to write `pred_poses [B,P,6]` and `pred_actions [B,P,2]`.
        #[arg(long)]
        output: PathBuf,
        /// Task; default: follows from which future tensors are present.
        #[arg(long, value_parser = args::named::<Task>())]
        task: Option<Task>,
        /// Backend.
        #[arg(long, value_parser = args::named::<Backend>(), default_value_t = Backend::Auto)]
        backend: Backend,
        /// Attention heads (overrides the checkpoint's metadata; default 8 without metadata).
        #[arg(long, allow_hyphen_values = true)]
        heads: Option<usize>,
        /// Arithmetic of the products: `f32`; `bf16` (CPU backend, a CPU with AVX512-BF16);
        /// `f16` weights (GPU backend, an adapter with shader-f16).
        #[arg(long, value_parser = args::named::<Precision>(), default_value_t = Precision::F32)]
        precision: Precision,
    },
    /// Print a checkpoint's configuration, parameter count and which tensors were used.
    Info {
        /// Checkpoint. Default: the bundled small checkpoint.
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Attention heads override.
        #[arg(long, allow_hyphen_values = true)]
        heads: Option<usize>,
        /// Also report which device this backend would run on.
        #[arg(long, value_parser = args::named::<Backend>())]
        backend: Option<Backend>,
    },
    /// Write a randomly initialised checkpoint (reference names and metadata; not a trained
    /// model) for benchmarks and tests.
    Init {
        /// Model size.
        #[arg(long, value_parser = args::named::<Preset>(), default_value_t = Preset::Paper)]
        preset: Preset,
        /// Random seed.
        #[arg(long, default_value_t = 0, allow_hyphen_values = true)]
        seed: u64,
        /// Output file.
        #[arg(long)]
        output: PathBuf,
    },
    /// Time the forward on random inputs after a warm-up.
    Bench(bench::BenchArgs),
    /// Plan on a terrain with MPPI (or IKD, BC) in closed loop and draw the plan as a PNG.
    /// With no arguments: the bundled weights on a built-in Verti-Bench world.
    Plan(plan::PlanArgs),
    /// Closed-loop trials in the simulator: success, traversal time, roll and pitch per
    /// controller (fkd, ikd, bc, mppi-kinematic, pursuit; the ablation fkd-no-attitude and the
    /// geometry-only mppi-geometric), the table.
    Eval(eval::EvalArgs),
    /// Training data from the simulator: episodes of a demonstration policy on rock testbeds
    /// and Verti-Bench training maps, as safetensors shards with their statistics.
    Collect(collect::CollectArgs),
    /// Open-loop accuracy on held-out data from `collect`: the paper's FKD error rate, the IKD
    /// action error and BC's errors, for the model, constant velocity and the kinematic model.
    Accuracy(accuracy::AccuracyArgs),
}

/// Mesa's Vulkan drivers print `XDG_RUNTIME_DIR is invalid or not set` on headless machines
/// (CI, robots over ssh) whenever an adapter is probed; point the variable at a private
/// directory first when it is unset.
fn quiet_mesa() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_some() {
        return;
    }
    let user = std::env::var("USER").unwrap_or_else(|_| "user".into());
    let dir = std::env::temp_dir().join(format!("vertiformer-xdg-{user}"));
    let mut builder = std::fs::DirBuilder::new();
    #[cfg(unix)]
    std::os::unix::fs::DirBuilderExt::mode(&mut builder, 0o700);
    if builder.create(&dir).is_ok() || dir.is_dir() {
        // SAFETY: called first thing in `main`, before any other thread exists.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
    }
}

/// Exit status of a program whose output pipe was closed (128 + SIGPIPE, what a shell reports
/// for a Unix tool killed by the signal).
const BROKEN_PIPE_EXIT: i32 = 141;

/// A closed stdout (`vertiformer info | head -3`) ends the program quietly with
/// [`BROKEN_PIPE_EXIT`], as Unix tools end, instead of with `println!`'s panic: Rust ignores
/// SIGPIPE, so the write fails and `println!` panics with "failed printing to stdout".
fn quiet_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if message.starts_with("failed printing to stdout") && message.contains("Broken pipe") {
            std::process::exit(BROKEN_PIPE_EXIT);
        }
        default(info);
    }));
}

fn main() -> ExitCode {
    quiet_mesa();
    quiet_broken_pipe();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Infer {
            weights,
            inputs,
            output,
            task,
            backend,
            heads,
            precision,
        } => commands::infer(
            weights.as_deref(),
            &inputs,
            &output,
            task,
            (backend, precision),
            heads,
        ),
        Command::Info {
            weights,
            heads,
            backend,
        } => commands::info(weights.as_deref(), heads, backend),
        Command::Init {
            preset,
            seed,
            output,
        } => commands::init(preset, seed, &output),
        Command::Bench(args) => bench::run(&args),
        Command::Plan(args) => plan::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Collect(args) => collect::run(&args),
        Command::Accuracy(args) => accuracy::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
