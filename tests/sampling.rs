//! One convention for averaged steps (`vertiformer.sampling`): the history a robot's
//! [`TickLog`] builds at run time is the history `collect`'s windows train on, value for value,
//! for the same log; and the closed loop drives an averaging checkpoint at its log rate.
#![cfg(feature = "sim")]

use vertiformer::collect::{Dataset, Episode, EpisodeInfo};
use vertiformer::model::Sampling;
use vertiformer::planner::{HistoryWindow, TickLog};
use vertiformer::sim::Event;
use vertiformer::world::{DeltaFrame, PatchSpec, Pose};

/// A log of `steps` model steps at `stride` samples each: a robot turning and rocking (roll and
/// pitch oscillating every three samples, what the averaging smooths), a command held per step.
fn log(steps: usize, stride: usize) -> (Vec<Pose>, Vec<[f32; 2]>) {
    let n = stride * (steps - 1) + 1;
    let poses = (0..n)
        .map(|i| {
            let t = i as f32 / (3.0 * stride as f32);
            let rock = 0.04 * (2.1 * i as f32).sin();
            Pose {
                x: 0.6 * t + 0.1 * (2.0 * t).sin(),
                y: 0.2 * t * t,
                z: 0.05 * (3.0 * t).sin(),
                roll: rock + 0.1 * t,
                pitch: -rock + 0.05 * (t).cos(),
                yaw: 0.3 * t,
            }
        })
        .collect();
    let commands = (0..n)
        .map(|i| {
            let k = (i / stride) as f32;
            [0.5 + 0.1 * (k * 0.7).sin(), 0.3 * (k * 1.3).cos()]
        })
        .collect();
    (poses, commands)
}

fn episode(steps: usize, stride: usize, s: usize) -> Episode {
    let (poses, actions) = log(steps, stride);
    Episode {
        info: EpisodeInfo {
            name: "ep".into(),
            terrain: "synthetic".into(),
            seed: 0,
            extent: 4.0,
            relief: 0.0,
            event: Event::Timeout,
        },
        stride,
        poses,
        actions,
        patches: (0..steps * s * s).map(|v| (v % 11) as f32 / 11.0).collect(),
    }
}

#[test]
fn a_tick_log_builds_the_history_the_training_windows_hold() {
    let (steps, s, t, p) = (16, 2, 6, 3);
    for sampling in [
        Sampling::REFERENCE,
        Sampling {
            stride: 4,
            average: 3,
        },
        Sampling {
            stride: 4,
            average: 1,
        },
    ] {
        let e = episode(steps, sampling.stride, s);
        let set = Dataset {
            patch: PatchSpec::centred(s),
            episodes: vec![e.clone()],
        };
        let windows = set.windows(&e, t, p, sampling).unwrap();
        // Run time: the robot at rest at the first pose, then every sample of the log.
        let patch = |k: usize| &e.patches[k * s * s..(k + 1) * s * s];
        let mut history = HistoryWindow::at_rest(t, patch(0));
        let mut tick = TickLog::at_rest(sampling, DeltaFrame::Body, e.poses[0]);
        let mut checked = 0;
        for k in 1..steps {
            for i in sampling.stride * (k - 1)..sampling.stride * k {
                tick.sample(e.actions[i], e.poses[i + 1]);
            }
            let (action, delta) = tick.step().unwrap();
            history.push_step(
                patch(k),
                action,
                delta,
                e.actions[sampling.stride * (k - 1)],
            );
            // The window whose newest step is k (the first one has k = t).
            if let Some(w) = k.checked_sub(t).and_then(|j| windows.get(j)) {
                assert_eq!(w.patches, history.patches, "{sampling:?} step {k}");
                for (a, b) in w.actions.iter().zip(&history.actions) {
                    for c in 0..2 {
                        assert!(
                            (a[c] - b[c]).abs() < 1e-6,
                            "{sampling:?} step {k}: {a:?} {b:?}"
                        );
                    }
                }
                for (a, b) in w.deltas.iter().zip(&history.deltas) {
                    for c in 0..6 {
                        assert!(
                            (a[c] - b[c]).abs() < 1e-6,
                            "{sampling:?} step {k}: {a:?} {b:?}"
                        );
                    }
                }
                checked += 1;
            }
        }
        assert_eq!(checked, windows.len(), "{sampling:?}");
        // A step is `stride` samples: asking between them is an error, not a half step.
        tick.sample([0.0; 2], e.poses[0]);
        assert!(
            tick.step()
                .unwrap_err()
                .to_string()
                .contains("samples since")
        );
    }
}

#[test]
fn averaging_smooths_the_rocking_out_of_the_attitude_deltas() {
    // The log rocks by ±0.04 rad every three samples; one step's snapshot delta keeps it, the
    // 8-sample mean mostly cancels it (what makes the attitude targets learnable).
    let e = episode(16, 4, 2);
    let set = Dataset {
        patch: PatchSpec::centred(2),
        episodes: vec![e.clone()],
    };
    let spread = |sampling| {
        let w = set.windows(&e, 6, 3, sampling).unwrap();
        let d: Vec<f32> = w
            .iter()
            .flat_map(|w| w.deltas.iter().map(|d| d[3]))
            .collect();
        let m = d.iter().sum::<f32>() / d.len() as f32;
        (d.iter().map(|v| (v - m).powi(2)).sum::<f32>() / d.len() as f32).sqrt()
    };
    let (snap, avg) = (
        spread(Sampling {
            stride: 4,
            average: 1,
        }),
        spread(Sampling::REFERENCE),
    );
    assert!(
        avg < 0.5 * snap,
        "roll delta spread {avg} averaged, {snap} snapshots"
    );
}
