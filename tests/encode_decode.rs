//! The encode/decode split: a context encoded once for batch 1 and broadcast to a decode of
//! many candidates gives what encoding every candidate's (identical) history gives.

mod common;

use std::sync::Arc;

use common::{errors, fixture, wide};
use vertiformer::cpu::CpuModel;
use vertiformer::model::weights::LoadOptions;
use vertiformer::model::{Futures, History, InputSet, TensorFile, Weights};

#[test]
fn shared_context_decode_equals_broadcast_history_decode() {
    let (w, _) = Weights::load(
        &fixture("official_small_weights.safetensors"),
        LoadOptions::default(),
    )
    .unwrap();
    let model = CpuModel::new(Arc::new(w));
    let set =
        InputSet::take(&TensorFile::read(&fixture("official_small_golden.safetensors")).unwrap())
            .unwrap();
    let one = |v: &[f32], b: usize| v[..v.len() / b].to_vec();
    let (p1, a1, q1) = (
        one(&set.patches.data, 4),
        one(&set.actions.data, 4),
        one(&set.poses.data, 4),
    );
    let h1 = History {
        batch: 1,
        patches: &p1,
        actions: &a1,
        poses: &q1,
    };
    let rep = |v: &[f32]| v.repeat(4);
    let (p4, a4, q4) = (rep(&p1), rep(&a1), rep(&q1));
    let h4 = History {
        batch: 4,
        patches: &p4,
        actions: &a4,
        poses: &q4,
    };
    let fa = &set.future_actions.as_ref().unwrap().data;
    let fp = &set.future_poses.as_ref().unwrap().data;
    for f in [
        Futures {
            actions: Some(fa),
            poses: None,
        },
        Futures {
            actions: None,
            poses: Some(fp),
        },
        Futures::default(),
    ] {
        let shared = model.decode(&model.encode(&h1).unwrap(), &f, 4).unwrap();
        let full = model.forward(&h4, &f).unwrap();
        // Same function on the same numbers; the GEMM's blocking (and so its summation order)
        // differs with the batch size and the shared path computes token 0's cross-attention
        // output once. Each f32 evaluation is within ~1e-6 relative of the exact value (the
        // reference parity test measures 5e-7 to 9e-7), so two of them agree to a few 1e-6.
        for (a, b) in [
            (&shared.poses, &full.poses),
            (&shared.actions, &full.actions),
        ] {
            let (rel, max) = errors(a, &wide(b));
            assert!(
                rel < 5e-6 && max < 1e-5,
                "{:?}: rel {rel:e} max {max:e}",
                f.task()
            );
        }
        // The futures differ per candidate, so the candidates' predictions differ.
        if f.actions.is_some() {
            assert_ne!(shared.poses[..18], shared.poses[18..36]);
        }
    }
}
