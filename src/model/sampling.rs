//! How a checkpoint's model steps are taken from a robot's log (SPEC §6, issue 20): the log runs
//! at `stride` samples per model step (12 Hz for stride 4 at the model's 3 Hz), and each step's
//! pose delta and action is the mean of its `average` most recent samples, as the reference's
//! dataloader smooths its 10 Hz log over 7 samples before taking every third. It travels with a
//! checkpoint as the `vertiformer.sampling` metadata ([`SAMPLING_KEY`]); a checkpoint without it
//! was trained on instantaneous snapshots ([`Sampling::SNAPSHOT`]).
//!
//! The one convention, for training windows (`collect::Dataset::windows`, `weights/train.py`)
//! and the planner's history (`planner::TickLog`) alike: the delta into step `k` (log sample
//! `s·k`) is the mean over `m < a` of the delta from sample `s·k − m − s` to sample `s·k − m`
//! (one model step's motion, ending `m` samples ago); the action leaving step `k` is the mean
//! over `m < a` of the command at sample `s·k + s − 1 − m` (the command of sample `i` drives it to
//! sample `i + 1`). Both windows end where the quantity does, so the planner can build them from
//! what it has logged and planned: the reference centres its window, which at the newest history
//! step would need 0.3 s of the future. Samples before the log's start are the robot at rest
//! (the first pose, zero command), as `HistoryWindow::at_rest` is.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::model::config::strict;

/// Metadata key of the sampling convention (of a checkpoint; a dataset's shards carry its
/// `stride` alone, the log it holds).
pub const SAMPLING_KEY: &str = "vertiformer.sampling";

/// The largest stride and window accepted (a log at 64 × 3 Hz, a window of 64 samples).
pub const MAX_SAMPLES: usize = 64;

/// Log samples per model step and the averaging window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sampling {
    /// Log samples per model step (`s`).
    pub stride: usize,
    /// Samples each step's delta and action average over (`a`; 1: snapshots).
    pub average: usize,
}

/// The `vertiformer.sampling` object.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct SamplingMetadata {
    stride: Option<usize>,
    average: Option<usize>,
}

impl Sampling {
    /// One sample per step, no averaging: what a checkpoint without the key was trained on.
    pub const SNAPSHOT: Sampling = Sampling {
        stride: 1,
        average: 1,
    };

    /// The reference's smoothing at this project's model step: a 12 Hz log (four samples per
    /// 1/3 s step; the reference's every third of 10 Hz makes a 0.3 s step) averaged over 8
    /// samples (0.67 s; the reference's 7 at 10 Hz span 0.7 s).
    pub const REFERENCE: Sampling = Sampling {
        stride: 4,
        average: 8,
    };

    const FIELDS: &'static [&'static str] = &["stride", "average"];

    /// Whether a step's quantities are single samples (then the log's rate does not matter).
    pub fn is_snapshot(&self) -> bool {
        self.average == 1
    }

    /// Errors on a stride or window of 0 or past [`MAX_SAMPLES`], naming `what`.
    pub fn validate(&self, what: &str) -> Result<()> {
        for (field, v) in [("stride", self.stride), ("average", self.average)] {
            if !(1..=MAX_SAMPLES).contains(&v) {
                return Err(Error::config(
                    format!("{what}.{field}"),
                    format!("{v} is not between 1 and {MAX_SAMPLES}"),
                ));
            }
        }
        Ok(())
    }

    /// Parses a checkpoint's `vertiformer.sampling` (both fields required).
    pub fn from_metadata(json: &str) -> Result<Sampling> {
        let m: SamplingMetadata = strict(SAMPLING_KEY, json, Self::FIELDS)?;
        let field = |v: Option<usize>, name: &str| {
            v.ok_or_else(|| Error::config(format!("{SAMPLING_KEY}.{name}"), "missing"))
        };
        let s = Sampling {
            stride: field(m.stride, "stride")?,
            average: field(m.average, "average")?,
        };
        s.validate(SAMPLING_KEY)?;
        Ok(s)
    }

    /// The `vertiformer.sampling` JSON.
    pub fn to_metadata(&self) -> String {
        serde_json::to_string(&SamplingMetadata {
            stride: Some(self.stride),
            average: Some(self.average),
        })
        .expect("plain fields serialise")
    }

    /// The averaged delta into step `k`, with `delta(i, j)` the delta from log sample `i` to
    /// sample `j` (indices below 0 are the start: callers clamp them).
    pub fn delta_into(&self, k: usize, delta: impl Fn(isize, isize) -> [f32; 6]) -> [f32; 6] {
        let (s, end) = (self.stride as isize, (self.stride * k) as isize);
        self.mean((0..self.average as isize).map(|m| delta(end - m - s, end - m)))
    }

    /// The averaged action leaving step `k`, with `command(i)` the command of log sample `i`
    /// (zero before the start).
    pub fn action_leaving(&self, k: isize, command: impl Fn(isize) -> [f32; 2]) -> [f32; 2] {
        let s = self.stride as isize;
        let last = s * k + s - 1;
        self.mean((0..self.average as isize).map(|m| command(last - m)))
    }

    /// What the planner's future actions are when each command is held for a whole step: the
    /// weight of the command of step `k − j` in the action leaving step `k`, for `j = 0, 1, …`
    /// (`[1]` for snapshots; `[0.5, 0.5]` for [`Self::REFERENCE`]).
    pub fn action_taps(&self) -> Vec<f32> {
        let s = self.stride as isize;
        let mut taps: Vec<f32> = Vec::new();
        for m in 0..self.average as isize {
            // Sample s − 1 − m of step 0 lies in step floor((s − 1 − m) / s) ≤ 0.
            let j = (-(s - 1 - m).div_euclid(s)) as usize;
            if taps.len() <= j {
                taps.resize(j + 1, 0.0);
            }
            taps[j] += 1.0 / self.average as f32;
        }
        taps
    }

    fn mean<const N: usize>(&self, values: impl Iterator<Item = [f32; N]>) -> [f32; N] {
        let mut sum = [0f64; N];
        for v in values {
            for (s, x) in sum.iter_mut().zip(v) {
                *s += f64::from(x);
            }
        }
        sum.map(|s| (s / self.average as f64) as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_weigh_the_steps_a_window_covers() {
        assert_eq!(Sampling::SNAPSHOT.action_taps(), vec![1.0]);
        assert_eq!(Sampling::REFERENCE.action_taps(), vec![0.5, 0.5]);
        let odd = Sampling {
            stride: 4,
            average: 7,
        };
        let t = odd.action_taps();
        assert_eq!(t.len(), 2);
        assert!((t[0] - 4.0 / 7.0).abs() < 1e-6 && (t[1] - 3.0 / 7.0).abs() < 1e-6);
    }

    #[test]
    fn taps_agree_with_the_averaged_log_of_held_commands() {
        for sampling in [
            Sampling::REFERENCE,
            Sampling {
                stride: 3,
                average: 7,
            },
        ] {
            let s = sampling.stride as isize;
            let held = |step: isize| [step as f32, -2.0 * step as f32];
            let command = |i: isize| held(i.div_euclid(s));
            let taps = sampling.action_taps();
            for k in 0..4isize {
                let want = sampling.action_leaving(k, command);
                let mut got = [0f32; 2];
                for (j, w) in taps.iter().enumerate() {
                    let u = held(k - j as isize);
                    got = [got[0] + w * u[0], got[1] + w * u[1]];
                }
                assert!((want[0] - got[0]).abs() < 1e-5 && (want[1] - got[1]).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn metadata_round_trips_and_bad_fields_are_named() {
        let json = Sampling::REFERENCE.to_metadata();
        assert_eq!(Sampling::from_metadata(&json).unwrap(), Sampling::REFERENCE);
        let e = Sampling::from_metadata(r#"{"stride":4,"averge":8}"#).unwrap_err();
        assert!(e.to_string().contains("averge"), "{e}");
        let e = Sampling::from_metadata(r#"{"stride":0,"average":8}"#).unwrap_err();
        assert!(e.to_string().contains("stride"), "{e}");
        let e = Sampling::from_metadata(r#"{"stride":4}"#).unwrap_err();
        assert!(e.to_string().contains("average"), "{e}");
    }
}
