//! The `accuracy` subcommand: the paper's open-loop accuracy table (FKD error rate, IKD action
//! error, BC errors) on held-out data from `collect`, for the model and two baselines.

use std::path::PathBuf;

use clap::Args;
use vertiformer::Result;
use vertiformer::collect::Dataset;
use vertiformer::eval::{Accuracy, Predictor, accuracy};

use crate::{args, commands};
use vertiformer::{Backend, Precision};

/// Arguments of `vertiformer accuracy`.
#[derive(Args)]
pub struct AccuracyArgs {
    /// Checkpoint. Default: the bundled one.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Held-out data: a folder `vertiformer collect --out` wrote.
    #[arg(long)]
    data: PathBuf,
    /// Backend of the model.
    #[arg(long, value_parser = args::named::<Backend>(), default_value_t = Backend::Cpu)]
    backend: Backend,
    /// One JSON object with a row per predictor instead of the table.
    #[arg(long)]
    json: bool,
}

/// Runs `vertiformer accuracy`.
pub fn run(a: &AccuracyArgs) -> Result<()> {
    let data = Dataset::load(&a.data)?;
    let engine = commands::engine(a.weights.as_deref(), None, (a.backend, Precision::F32))?;
    let rows = accuracy(
        &data,
        Some(&engine),
        &[
            Predictor::Model,
            Predictor::ConstantVelocity,
            Predictor::Kinematic,
        ],
    )?;
    if a.json {
        let json = serde_json::json!({
            "data": a.data.display().to_string(),
            "episodes": data.episodes.len(),
            "predictors": rows,
        });
        println!("{json}");
    } else {
        print!("{}", markdown(&rows));
    }
    Ok(())
}

/// The table as markdown.
fn markdown(rows: &[Accuracy]) -> String {
    let pair = |v: Option<[f32; 2]>| v.map_or("–".into(), |[a, b]| format!("{a:.3} / {b:.3}"));
    let one = |v: Option<f32>| v.map_or("–".into(), |x| format!("{x:.3}"));
    let mut s = String::from(
        "| predictor | FKD error rate (X, Y, Z) | roll, pitch, yaw | FKD xyz error (m) | \
         final position (m) | IKD action error (m/s / rad/s) | BC error rate | BC action error |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let [x, y, z] = r.fkd_error_rate_xyz;
        let [roll, pitch, yaw] = r.fkd_error_rate_rpy;
        s += &format!(
            "| {} | {:.3} ({x:.3}, {y:.3}, {z:.3}) | {roll:.3}, {pitch:.3}, {yaw:.3} | {:.4} | \
             {:.4} | {} | {} | {} |\n",
            r.predictor,
            r.fkd_error_rate,
            r.fkd_xyz_error,
            r.fkd_final_position_error,
            pair(r.ikd_action_error),
            one(r.bc_error_rate),
            pair(r.bc_action_error),
        );
    }
    s += &format!("\n{} windows.\n", rows.first().map_or(0, |r| r.samples));
    s
}
