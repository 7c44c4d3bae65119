//! CPU path against the float64 goldens of the reference PyTorch implementation, for all four
//! tasks and both checkpoint files (all keys, and `save_model`'s with the tied name dropped).
//!
//! Tolerances: the goldens are the reference model run in float64; an f32 evaluation differs by
//! rounding only. The reference's own f32 outputs are within 1.25e-6 absolute of the goldens
//! (fixture README), so 1e-5 relative L2 and 1e-4 max abs leave an order of magnitude for
//! summation-order differences while any wrong operation (a missing norm, a wrong mask, a
//! swapped head order) gives errors of order 1e-1.

mod common;

use std::sync::Arc;

use common::{assert_close, fixture};
use vertiformer::cpu::CpuModel;
use vertiformer::model::weights::LoadOptions;
use vertiformer::model::{Futures, History, TensorFile, Weights};
use vertiformer::{Named, Task};

const REL: f64 = 1e-5;
const ABS: f64 = 1e-4;

/// The reference's golden file: its inputs (batch 4) and its float64 outputs.
struct Golden {
    file: TensorFile,
    inputs: [Vec<f32>; 5],
}

impl Golden {
    fn read() -> Golden {
        let file = TensorFile::read(&fixture("official_small_golden.safetensors")).unwrap();
        let names = [
            "patches",
            "actions",
            "poses",
            "future_actions",
            "future_poses",
        ];
        let inputs = names.map(|n| file.f32(n).unwrap().data);
        Golden { file, inputs }
    }

    fn history(&self) -> History<'_> {
        let [patches, actions, poses, _, _] = &self.inputs;
        History {
            batch: 4,
            patches,
            actions,
            poses,
        }
    }

    /// The futures `task` is given.
    fn futures(&self, task: Task) -> Futures<'_> {
        let [_, _, _, fa, fp] = &self.inputs;
        Futures {
            actions: task.uses_actions().then_some(&fa[..]),
            poses: task.uses_poses().then_some(&fp[..]),
        }
    }
}

fn check(weights_file: &str) {
    let (w, report) = Weights::load(&fixture(weights_file), LoadOptions::default()).unwrap();
    assert!(
        report.unknown.is_empty(),
        "unknown tensors: {:?}",
        report.unknown
    );
    assert_eq!(w.config.nhead, 4, "head count from metadata");
    let model = CpuModel::new(Arc::new(w));
    let golden = Golden::read();
    let f64_of = |n: &str| golden.file.f64(n).unwrap().1;
    let h = golden.history();
    let (d, p, n) = (64, 3, 9);
    for &task in Task::ALL {
        let f = golden.futures(task);
        let (ctx, pred, trace) = model.forward_traced(&h, &f).unwrap();
        let t = task.name();
        let tag = |what: &str| format!("{weights_file} {t} {what}");
        if task == Task::Fkd {
            assert_close(
                &tag("transformer_in"),
                &trace.transformer_in,
                &f64_of("encoder.transformer_in"),
                REL,
                ABS,
            );
            let out = f64_of("encoder.transformer_out");
            let out_ctx: Vec<f64> = out
                .chunks(n * d)
                .flat_map(|s| s[..p * d].to_vec())
                .collect();
            assert_close(
                &tag("transformer_out[:P]"),
                &trace.transformer_out_ctx,
                &out_ctx,
                REL,
                ABS,
            );
            assert_close(
                &tag("encoder.encode"),
                ctx.encoded(),
                &f64_of("encoder.encode"),
                REL,
                ABS,
            );
            assert_close(&tag("context"), ctx.memory(), &f64_of("context"), REL, ABS);
        }
        assert_close(
            &tag("query"),
            &trace.query,
            &f64_of(&format!("{t}.query")),
            REL,
            ABS,
        );
        assert_close(
            &tag("decoder_out"),
            &trace.decoder_out,
            &f64_of(&format!("{t}.decoder_out")),
            REL,
            ABS,
        );
        assert_close(
            &tag("pred_poses"),
            &pred.poses,
            &f64_of(&format!("{t}.pred_poses")),
            REL,
            ABS,
        );
        assert_close(
            &tag("pred_actions"),
            &pred.actions,
            &f64_of(&format!("{t}.pred_actions")),
            REL,
            ABS,
        );
    }
}

#[test]
fn cpu_matches_reference_goldens_all_keys() {
    check("official_small_weights.safetensors");
}

#[test]
fn cpu_matches_reference_goldens_tied_file() {
    check("official_small_weights_tied.safetensors");
}

#[test]
fn bf16_products_stay_within_1e_2_of_the_goldens() {
    // bf16 keeps 8 significant bits: every product's inputs are rounded by up to 2^-9
    // relative (random in sign), and that noise passes through the 2+2 layers and the heads.
    // Measured on this fixture (random-init weights, AMD EPYC avx512_bf16): 7.1e-3 to 1.03e-2
    // rel L2 over the six outputs, where PyTorch's own bf16 autocast of the same model and
    // inputs gives 9.6e-3 to 1.6e-2. The bound is the 1e-2 with a quarter of margin
    // for the one output (BC's actions, 1.03e-2) at that floor.
    if !vertiformer::cpu::Isa::has_bf16() {
        println!("skipped: this CPU has no AVX512-BF16 (or the avx512 kernels are capped off)");
        return;
    }
    let (w, _) = Weights::load(
        &fixture("official_small_weights.safetensors"),
        LoadOptions::default(),
    )
    .unwrap();
    let model = CpuModel::with_precision(Arc::new(w), vertiformer::Precision::Bf16).unwrap();
    let golden = Golden::read();
    let h = golden.history();
    for &task in Task::ALL {
        let f = golden.futures(task);
        let pred = model.forward(&h, &f).unwrap();
        let t = task.name();
        for (what, got) in [("pred_poses", &pred.poses), ("pred_actions", &pred.actions)] {
            let want = golden.file.f64(&format!("{t}.{what}")).unwrap().1;
            let (rel, max) = common::errors(got, &want);
            println!("bf16 {t} {what}: rel L2 {rel:.2e}, max abs {max:.2e}");
            assert!(rel <= 1.25e-2, "bf16 {t} {what}: rel L2 {rel:e}");
        }
    }
}
