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

#[test]
fn a_batch_run_in_candidate_blocks_equals_its_candidates_run_alone() {
    // 600 distinct candidates: the forward splits them into blocks over the threads (and runs
    // `forward_traced` as one block); every candidate's prediction must not depend on which
    // block it landed in, nor on its neighbours.
    let model = CpuModel::new(common::small_weights());
    let cfg = model.weights().config;
    let b = 600;
    let (t, p, ss) = (
        cfg.history_len,
        cfg.pred_len,
        cfg.patch_size * cfg.patch_size,
    );
    let mut state = 0x9e37_79b9_u32;
    let mut values = |n: usize| uniform(&mut state, n, 1.0);
    let (patches, actions, poses, fa) = (
        values(b * t * ss),
        values(b * t * 2),
        values(b * t * 6),
        values(b * p * 2),
    );
    let h = History {
        batch: b,
        patches: &patches,
        actions: &actions,
        poses: &poses,
    };
    let f = Futures {
        actions: Some(&fa),
        poses: None,
    };
    let full = model.forward(&h, &f).unwrap();
    let (_, traced, _) = model.forward_traced(&h, &f).unwrap();
    // As above: two f32 evaluations of one function with different GEMM blockings.
    let close = |what: &str, a: &[f32], b: &[f32]| {
        let (rel, max) = errors(a, &wide(b));
        assert!(rel < 5e-6 && max < 1e-5, "{what}: rel {rel:e} max {max:e}");
    };
    close("one block", &full.poses, &traced.poses);
    for i in [0, 1, 199, 200, 201, 399, 400, 401, 599] {
        fn one(v: &[f32], b: usize, i: usize) -> &[f32] {
            let n = v.len() / b;
            &v[i * n..(i + 1) * n]
        }
        let one = |v| one(v, b, i);
        let hi = History {
            batch: 1,
            patches: one(&patches),
            actions: one(&actions),
            poses: one(&poses),
        };
        let fi = Futures {
            actions: Some(one(&fa)),
            poses: None,
        };
        let alone = model.forward(&hi, &fi).unwrap();
        close(
            &format!("candidate {i} poses"),
            one(&full.poses),
            &alone.poses,
        );
        close(
            &format!("candidate {i} actions"),
            one(&full.actions),
            &alone.actions,
        );
    }
}

#[test]
fn a_context_in_a_dropped_contexts_buffer_equals_a_fresh_one() {
    // Encodes reuse the buffers of dropped contexts without clearing them: every value must be
    // written again, whatever the earlier context's batch. One model encodes a larger and then
    // a smaller batch into reused buffers; a fresh model encodes the smaller one into new ones.
    let weights = common::small_weights();
    let cfg = weights.config;
    let ss = cfg.patch_size * cfg.patch_size;
    let t = cfg.history_len;
    let inputs = |b: usize, seed: u32| {
        let mut state = seed;
        let mut values = |n: usize| uniform(&mut state, n, 2.0);
        (values(b * t * ss), values(b * t * 2), values(b * t * 6))
    };
    fn history(b: usize, v: &(Vec<f32>, Vec<f32>, Vec<f32>)) -> History<'_> {
        History {
            batch: b,
            patches: &v.0,
            actions: &v.1,
            poses: &v.2,
        }
    }
    let reused = CpuModel::new(Arc::clone(&weights));
    let (big, small) = (inputs(300, 7), inputs(37, 11));
    for (b, v) in [(300, &big), (37, &small), (300, &big)] {
        drop(reused.encode(&history(b, v)).unwrap());
    }
    let again = reused.encode(&history(37, &small)).unwrap();
    let fresh = CpuModel::new(weights).encode(&history(37, &small)).unwrap();
    assert_eq!(again.batch(), 37);
    assert_eq!(again.encoded(), fresh.encoded(), "encoded");
    assert_eq!(again.memory(), fresh.memory(), "memory");
    let f = Futures {
        actions: None,
        poses: None,
    };
    let (a, b) = (
        reused.decode(&again, &f, 37).unwrap(),
        CpuModel::new(common::small_weights())
            .decode(&fresh, &f, 37)
            .unwrap(),
    );
    assert_eq!(a.poses, b.poses, "poses decoded from the reused context");
    assert_eq!(
        a.actions, b.actions,
        "actions decoded from the reused context"
    );
}

/// `n` values in `[-half, half)` from a linear congruential generator at `state`.
fn uniform(state: &mut u32, n: usize, half: f32) -> Vec<f32> {
    (0..n)
        .map(|_| {
            *state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            ((*state >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0) * half
        })
        .collect()
}
