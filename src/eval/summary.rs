//! The per-controller table of a sweep's trials: success with its Wilson 95 % interval, the
//! exact McNemar p-value of each controller's paired outcomes against fkd's, the events that
//! ended the runs, traversal time, mean and max |roll| and |pitch|, the one-second prediction
//! error of the plans it executed. Trials that could not start
//! ([`Event::InvalidStart`]) are counted apart and left out of everything else; trials whose
//! controller found no path ([`Event::NoPath`]) are failures that never moved.

use std::collections::HashMap;

use serde::Serialize;

use crate::eval::controller::ControllerKind;
use crate::eval::trial::TrialResult;
use crate::sim::Event;

/// The normal quantile of a two-sided 95 % interval.
const Z95: f64 = 1.959_963_984_540_054;

/// One controller's row of the table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// The controller.
    pub controller: String,
    /// Trials run (those that could not start left out).
    pub trials: usize,
    /// Trials that could not start ([`Event::InvalidStart`]), not counted in the rates.
    pub invalid: usize,
    /// Trials that reached the goal.
    pub success: usize,
    /// The Wilson score 95 % interval of the success rate, `[low, high]` (`None` without
    /// trials).
    pub success_ci: Option<[f64; 2]>,
    /// The exact (binomial) McNemar p-value of this controller's outcomes against fkd's over
    /// the start/goal pairs both ran (`None` for fkd itself, or without fkd in the sweep).
    pub mcnemar_p: Option<f64>,
    /// The pairs that p-value is over.
    pub paired: usize,
    /// Trials ending in a rollover.
    pub rollover: usize,
    /// Trials ending stuck.
    pub stuck: usize,
    /// Trials ending off the map.
    pub off_map: usize,
    /// Trials ending at the time limit.
    pub timeout: usize,
    /// Trials whose controller found no path to follow ([`Event::NoPath`]): failures that
    /// never moved, left out of the time and attitude means.
    pub no_path: usize,
    /// Mean traversal time of the successful trials (s; `None` without one).
    pub time_mean: Option<f32>,
    /// Its sample standard deviation.
    pub time_sd: Option<f32>,
    /// Mean over the trials of each trial's mean |roll| (rad).
    pub roll_mean: f32,
    /// Its standard deviation.
    pub roll_sd: f32,
    /// Mean over the trials of each trial's mean |pitch| (rad).
    pub pitch_mean: f32,
    /// Its standard deviation.
    pub pitch_sd: f32,
    /// The largest |roll| of any trial (rad).
    pub roll_max: f32,
    /// The largest |pitch| of any trial (rad).
    pub pitch_max: f32,
    /// The mean over the trials of each one's one-second prediction error, lateral (m), roll
    /// and pitch (rad) (`None` for a controller that predicts nothing).
    pub prediction_error: Option<[f32; 3]>,
}

/// The per-controller rows of `results`, in the order the controllers first appear; trials
/// that could not start are counted apart and left out of every rate and mean.
pub fn summarise(results: &[TrialResult]) -> Vec<Summary> {
    let mut kinds: Vec<ControllerKind> = Vec::new();
    for r in results {
        if !kinds.contains(&r.controller) {
            kinds.push(r.controller);
        }
    }
    let outcomes = |kind: ControllerKind| -> HashMap<(&str, usize), bool> {
        results
            .iter()
            .filter(|r| r.controller == kind && r.event != Event::InvalidStart)
            .map(|r| ((r.terrain.as_str(), r.pair), r.success))
            .collect()
    };
    let reference = kinds
        .contains(&ControllerKind::Fkd)
        .then(|| outcomes(ControllerKind::Fkd));
    kinds
        .into_iter()
        .map(|kind| {
            let mine = results.iter().filter(|r| r.controller == kind);
            let (invalid, rows): (Vec<&TrialResult>, Vec<&TrialResult>) =
                mine.partition(|r| r.event == Event::InvalidStart);
            let times: Vec<f32> = rows.iter().filter(|r| r.success).map(|r| r.time).collect();
            let driven: Vec<&&TrialResult> =
                rows.iter().filter(|r| r.event != Event::NoPath).collect();
            let (roll_mean, roll_sd) =
                mean_sd(&driven.iter().map(|r| r.roll_mean).collect::<Vec<_>>());
            let (pitch_mean, pitch_sd) =
                mean_sd(&driven.iter().map(|r| r.pitch_mean).collect::<Vec<_>>());
            let (tm, ts) = mean_sd(&times);
            let count = |e: Event| rows.iter().filter(|r| r.event == e).count();
            let (mcnemar_p, paired) = match &reference {
                Some(fkd) if kind != ControllerKind::Fkd => {
                    let mine = outcomes(kind);
                    let (mut b, mut c, mut n) = (0, 0, 0);
                    for (key, &s) in &mine {
                        if let Some(&f) = fkd.get(key) {
                            n += 1;
                            b += usize::from(f && !s);
                            c += usize::from(!f && s);
                        }
                    }
                    (Some(mcnemar_exact(b, c)), n)
                }
                _ => (None, 0),
            };
            let max = |f: fn(&TrialResult) -> f32| rows.iter().map(|r| f(r)).fold(0.0, f32::max);
            let errors: Vec<[f32; 3]> = rows
                .iter()
                .filter_map(|r| r.prediction_error.map(|e| [e.y, e.roll, e.pitch]))
                .collect();
            let prediction_error = (!errors.is_empty()).then(|| {
                std::array::from_fn(|i| {
                    errors.iter().map(|e| e[i]).sum::<f32>() / errors.len() as f32
                })
            });
            Summary {
                controller: kind.to_string(),
                trials: rows.len(),
                invalid: invalid.len(),
                success: times.len(),
                success_ci: wilson(times.len(), rows.len()),
                mcnemar_p,
                paired,
                rollover: count(Event::Rollover),
                stuck: count(Event::Stuck),
                off_map: count(Event::OffMap),
                timeout: count(Event::Timeout),
                no_path: count(Event::NoPath),
                time_mean: (!times.is_empty()).then_some(tm),
                time_sd: (!times.is_empty()).then_some(ts),
                roll_mean,
                roll_sd,
                pitch_mean,
                pitch_sd,
                roll_max: max(|r| r.roll_max),
                pitch_max: max(|r| r.pitch_max),
                prediction_error,
            }
        })
        .collect()
}

/// The Wilson score 95 % interval of `k` successes in `n` trials (`None` for `n = 0`).
pub fn wilson(k: usize, n: usize) -> Option<[f64; 2]> {
    if n == 0 {
        return None;
    }
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let z2 = Z95 * Z95;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = Z95 / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    Some([(centre - half).max(0.0), (centre + half).min(1.0)])
}

/// The exact two-sided McNemar p-value of `b` pairs won by one side only and `c` by the other:
/// twice the binomial(b + c, ½) tail at min(b, c), at most 1 (1 when no pair is discordant).
pub fn mcnemar_exact(b: usize, c: usize) -> f64 {
    let n = b + c;
    let lo = b.min(c);
    // C(n, i)·2⁻ⁿ summed in logs, so that large n neither overflows nor underflows.
    let ln_half_n = n as f64 * 0.5f64.ln();
    let mut ln_choose = 0.0; // ln C(n, 0)
    let mut tail = 0.0;
    for i in 0..=lo {
        if i > 0 {
            ln_choose += ((n - i + 1) as f64).ln() - (i as f64).ln();
        }
        tail += (ln_choose + ln_half_n).exp();
    }
    (2.0 * tail).min(1.0)
}

/// Mean and sample standard deviation (0 for fewer than two values; NaN mean for none).
fn mean_sd(v: &[f32]) -> (f32, f32) {
    let n = v.len() as f32;
    let mean = v.iter().sum::<f32>() / n;
    let sd = if v.len() < 2 {
        0.0
    } else {
        (v.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / (n - 1.0)).sqrt()
    };
    (mean, sd)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(controller: ControllerKind, success: bool, time: f32, roll: f32) -> TrialResult {
        TrialResult {
            terrain: "t".into(),
            pair: 0,
            controller,
            event: if success { Event::Goal } else { Event::Stuck },
            success,
            time,
            roll_mean: roll,
            pitch_mean: 0.1,
            roll_max: roll,
            pitch_max: 0.1,
            steps: 3,
            prediction_error: None,
            reason: None,
            driven: Vec::new(),
        }
    }

    #[test]
    fn the_summary_counts_successes_and_times_only_successful_trials() {
        let rows = [
            result(ControllerKind::Fkd, true, 10.0, 0.1),
            result(ControllerKind::Pursuit, false, 60.0, 0.5),
            result(ControllerKind::Fkd, true, 12.0, 0.3),
            result(ControllerKind::Fkd, false, 60.0, 0.2),
        ];
        let s = summarise(&rows);
        assert_eq!(s.len(), 2);
        assert_eq!(
            (s[0].controller.as_str(), s[0].trials, s[0].success),
            ("fkd", 3, 2)
        );
        assert_eq!(s[0].time_mean, Some(11.0));
        assert!((s[0].time_sd.unwrap() - 2f32.sqrt()).abs() < 1e-6);
        assert!((s[0].roll_mean - 0.2).abs() < 1e-6);
        assert_eq!((s[1].success, s[1].time_mean), (0, None));
    }

    #[test]
    fn wilson_intervals_match_the_closed_form() {
        // 8 of 10: (0.4902, 0.9433); 0 of 10: (0, 0.2775); 10 of 10: (0.7225, 1).
        for (k, n, want) in [
            (8, 10, [0.490_16, 0.943_32]),
            (0, 10, [0.0, 0.277_53]),
            (10, 10, [0.722_47, 1.0]),
        ] {
            let got = wilson(k, n).unwrap();
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 2e-5, "{k}/{n}: {got:?} against {want:?}");
            }
        }
        assert_eq!(wilson(0, 0), None);
    }

    #[test]
    fn mcnemar_is_the_exact_binomial_tail() {
        // b = 1, c = 9: 2·(1 + 10)/1024.
        assert!((mcnemar_exact(1, 9) - 22.0 / 1024.0).abs() < 1e-12);
        assert!((mcnemar_exact(9, 1) - 22.0 / 1024.0).abs() < 1e-12);
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        assert_eq!(mcnemar_exact(3, 3), 1.0);
        // 0 against 40: 2·2⁻⁴⁰, far below any threshold, and finite for large counts.
        assert!((mcnemar_exact(0, 40) - 2f64.powi(-39)).abs() < 1e-20);
        let big = mcnemar_exact(400, 600);
        assert!(big > 0.0 && big < 1e-9, "{big}");
    }

    #[test]
    fn the_paired_test_counts_pairs_where_only_one_side_succeeds() {
        let at = |kind, pair, success| TrialResult {
            pair,
            ..result(kind, success, 10.0, 0.1)
        };
        let mut rows = Vec::new();
        // fkd wins 9 pairs that mppi-kinematic loses, loses one it wins, both win 2.
        for pair in 0..12 {
            let (f, k) = match pair {
                0..9 => (true, false),
                9 => (false, true),
                _ => (true, true),
            };
            rows.push(at(ControllerKind::Fkd, pair, f));
            rows.push(at(ControllerKind::MppiKinematic, pair, k));
        }
        // A pair only one side ran is not paired.
        rows.push(at(ControllerKind::MppiKinematic, 50, true));
        let s = summarise(&rows);
        assert_eq!(s[0].mcnemar_p, None);
        assert_eq!((s[1].paired, s[1].trials), (12, 13));
        assert!((s[1].mcnemar_p.unwrap() - 22.0 / 1024.0).abs() < 1e-12);
        assert_eq!((s[1].stuck, s[1].rollover), (9, 0));
    }
}
