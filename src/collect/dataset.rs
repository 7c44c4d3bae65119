//! Driving data on disk: episodes at 3 Hz in safetensors shards, the statistics the model is
//! normalised with (SPEC §6), and the training windows cut from an episode (the layout
//! `weights/train.py` reads; its docstring and this module describe the same format).
//!
//! A folder holds `shard-NNNNN.safetensors` files and `stats.json`. Each shard holds episodes
//! as `<name>.poses [N, 6]` (absolute x, y, z, roll, pitch, yaw), `<name>.actions [N, 2]`
//! (action `k` is the command applied from pose `k` to pose `k + 1`; the last is the one the
//! policy chose at the final pose) and `<name>.patches [N, S, S]` (cut at pose `k` with the
//! planner's [`PatchSpec`](crate::world::PatchSpec), in `[-1, 1]`), and the metadata
//! [`EPISODES_KEY`] (a JSON list of [`EpisodeInfo`]), `vertiformer.stats` (the statistics
//! over the whole folder, also in `stats.json`) and `vertiformer.patch` (the patches' geometry,
//! which the trainer copies into the checkpoint; a shard without it was written before the key
//! existed, by a `collect` that always cut [`PatchSpec::centred`] patches).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::model::config::{STATS_KEY, Stats};
use crate::model::patch::PATCH_KEY;
use crate::model::sampling::{SAMPLING_KEY, Sampling};
use crate::model::tensors::{self, TensorFile, TensorRef};
use crate::sim::Event;
use crate::world::{DeltaFrame, PatchSpec, Pose};

/// Metadata key of a shard's episode list.
pub const EPISODES_KEY: &str = "vertiformer.episodes";
/// Episodes per shard.
pub(crate) const EPISODES_PER_SHARD: usize = 32;
/// The quantile of |pose delta| that sets `pose_diff_max`: a robust maximum, so that the few
/// steps of a rollover do not set the scale of every other step.
const POSE_SCALE_QUANTILE: f64 = 0.999;

/// What an episode was driven on and how it ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeInfo {
    /// Its tensors' name prefix within the shard.
    pub name: String,
    /// The terrain's identifier (`maps:17.bmp`, `rocks:SEED`, a file name): episodes with the
    /// same identifier share their terrain, which is what a train/validation split keeps apart.
    pub terrain: String,
    /// The seed the episode's start, policy (and generated terrain) were drawn from.
    pub seed: u64,
    /// The terrain's extent across (m).
    pub extent: f32,
    /// The terrain's relief: highest minus lowest height (m).
    pub relief: f32,
    /// What ended it ([`Event::Timeout`]: its planned duration ran out).
    pub event: Event,
}

/// One episode of `N` model steps: a log of `stride·(N − 1) + 1` poses and commands (`stride`
/// samples per 1/3 s step) and a patch at every step (log sample `stride·k`).
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Where and how.
    pub info: EpisodeInfo,
    /// Log samples per model step.
    pub stride: usize,
    /// Absolute poses at every log sample.
    pub poses: Vec<Pose>,
    /// Command `i` drives pose `i` to pose `i + 1`.
    pub actions: Vec<[f32; 2]>,
    /// `N × S × S` patch values, step-major.
    pub patches: Vec<f32>,
}

impl Episode {
    /// Model steps.
    pub fn len(&self) -> usize {
        self.poses.len().div_ceil(self.stride.max(1))
    }

    /// Whether it holds no pose.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Simulated seconds it spans (3 Hz steps).
    pub fn seconds(&self) -> f32 {
        self.len().saturating_sub(1) as f32 / crate::world::MODEL_HZ
    }

    /// The pose at step `k`.
    pub fn step_pose(&self, k: usize) -> &Pose {
        &self.poses[k * self.stride]
    }

    /// Body-frame pose deltas between steps: `[k]` leads from step `k` to step `k + 1` (`N − 1`
    /// of them).
    pub fn deltas(&self) -> Vec<[f32; 6]> {
        (1..self.len())
            .map(|k| {
                self.step_pose(k - 1)
                    .delta_to(self.step_pose(k), DeltaFrame::Body)
            })
            .collect()
    }

    /// Each step's delta in and action out as `sampling` averages them (its stride must be
    /// the log's unless it takes snapshots): `[k]` is the delta into step `k` (zero at step 0)
    /// and the action leaving step `k`; `[-1]`'s action, into step 0, is the robot at rest.
    fn averaged(&self, average: usize) -> (Vec<[f32; 6]>, Vec<[f32; 2]>) {
        let sampling = Sampling {
            stride: self.stride,
            average,
        };
        let last = self.poses.len() as isize - 1;
        let at = |i: isize| &self.poses[i.clamp(0, last) as usize];
        let delta = |i: isize, j: isize| at(i).delta_to(at(j), DeltaFrame::Body);
        let command = |i: isize| {
            if i < 0 {
                [0.0; 2]
            } else {
                self.actions[(i as usize).min(self.actions.len() - 1)]
            }
        };
        let n = self.len();
        let deltas = (0..n).map(|k| sampling.delta_into(k, delta)).collect();
        let actions = (-1..n as isize)
            .map(|k| sampling.action_leaving(k, command))
            .collect();
        (deltas, actions)
    }
}

/// A set of episodes with a common patch geometry and log stride.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// How every patch was cut (its `size` is the side `S`).
    pub patch: PatchSpec,
    /// The episodes, in collection order.
    pub episodes: Vec<Episode>,
}

/// One training or evaluation sample in physical units: the history window whose newest pose is
/// `i` (the planner's convention: slot `j` holds the patch at pose `j`, the action into pose `j`
/// and the delta into pose `j`) and the `P` future actions (leaving poses `i..i+P`) and deltas
/// (into poses `i+1..=i+P`).
#[derive(Debug, Clone, PartialEq)]
pub struct Window {
    /// `T × S × S`.
    pub patches: Vec<f32>,
    /// `T` actions.
    pub actions: Vec<[f32; 2]>,
    /// `T` deltas.
    pub deltas: Vec<[f32; 6]>,
    /// `P` future actions.
    pub future_actions: Vec<[f32; 2]>,
    /// `P` future deltas.
    pub future_deltas: Vec<[f32; 6]>,
}

/// Errors when `dir` holds what `collect` writes (shards, `stats.json`, `report.json`): a
/// dataset is written into an empty or new folder, never mixed into or over an old one. A
/// folder that does not exist yet passes.
pub fn refuse_existing(dir: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    let old = entries.flatten().find(|f| {
        let name = f.file_name();
        let name = name.to_string_lossy();
        name.ends_with(".safetensors") || name == "stats.json" || name == "report.json"
    });
    match old {
        Some(old) => Err(Error::input(
            dir.display().to_string(),
            format!(
                "already holds a dataset ({}): choose an empty folder",
                old.file_name().to_string_lossy()
            ),
        )),
        None => Ok(()),
    }
}

/// An episode's tensor names, shapes and flattened poses and actions, for writing a shard.
struct Flat {
    names: [String; 3],
    shapes: ([usize; 2], [usize; 2], [usize; 3]),
    poses: Vec<f32>,
    actions: Vec<f32>,
}

impl Flat {
    fn of(e: &Episode, patch_size: usize) -> Flat {
        let (n, name) = (e.len(), &e.info.name);
        Flat {
            names: ["poses", "actions", "patches"].map(|t| format!("{name}.{t}")),
            shapes: (
                [e.poses.len(), 6],
                [e.actions.len(), 2],
                [n, patch_size, patch_size],
            ),
            poses: e.poses.iter().flat_map(|p| p.to_array()).collect(),
            actions: e.actions.iter().flatten().copied().collect(),
        }
    }

    /// The episode's three tensors, the patches borrowed from `e`.
    fn refs<'a>(&'a self, e: &'a Episode) -> [TensorRef<'a>; 3] {
        [
            TensorRef {
                name: &self.names[0],
                shape: &self.shapes.0,
                data: &self.poses,
            },
            TensorRef {
                name: &self.names[1],
                shape: &self.shapes.1,
                data: &self.actions,
            },
            TensorRef {
                name: &self.names[2],
                shape: &self.shapes.2,
                data: &e.patches,
            },
        ]
    }
}

impl Dataset {
    /// The log its episodes hold: their stride, no averaging (what shards record under
    /// [`SAMPLING_KEY`]).
    pub fn log(&self) -> Sampling {
        Sampling {
            stride: self.episodes.first().map_or(1, |e| e.stride),
            average: 1,
        }
    }

    /// Model steps in all episodes.
    pub fn steps(&self) -> usize {
        self.episodes.iter().map(Episode::len).sum()
    }

    /// The normalisation statistics over every episode (SPEC §6): `pose_diff_max` is the
    /// 99.9th percentile of each |delta| component (a robust maximum), the action and patch
    /// means and standard deviations are over every value.
    pub fn stats(&self) -> Result<Stats> {
        let mut abs: [Vec<f32>; 6] = Default::default();
        let (mut a_sum, mut a_sq, mut n_a) = ([0f64; 2], [0f64; 2], 0usize);
        let (mut p_sum, mut p_sq) = (0f64, 0f64);
        for e in &self.episodes {
            for d in e.deltas() {
                for (c, v) in abs.iter_mut().zip(d) {
                    c.push(v.abs());
                }
            }
            for u in &e.actions {
                for c in 0..2 {
                    a_sum[c] += f64::from(u[c]);
                    a_sq[c] += f64::from(u[c]).powi(2);
                }
                n_a += 1;
            }
            for &p in &e.patches {
                p_sum += f64::from(p);
                p_sq += f64::from(p).powi(2);
            }
        }
        let n_p = self.steps() * self.patch.values();
        if abs[0].is_empty() || n_p == 0 {
            return Err(Error::input(
                "dataset",
                "no episode with two poses: nothing to take statistics of",
            ));
        }
        let quantile = |v: &mut Vec<f32>| {
            v.sort_by(f32::total_cmp);
            let i = ((v.len() - 1) as f64 * POSE_SCALE_QUANTILE).round() as usize;
            // A component that never moves (z on flat ground) keeps a unit-free floor.
            v[i].max(1e-4)
        };
        let sd = |sum: f64, sq: f64, n: usize| {
            let m = sum / n as f64;
            ((sq / n as f64 - m * m).max(0.0).sqrt() as f32).max(1e-4)
        };
        let pose_diff_max: [f32; 6] = std::array::from_fn(|c| quantile(&mut abs[c]));
        Ok(Stats {
            pose_diff_max: Some(pose_diff_max),
            action_mean: Some([0, 1].map(|c| (a_sum[c] / n_a as f64) as f32)),
            action_std: Some([0, 1].map(|c| sd(a_sum[c], a_sq[c], n_a))),
            patch_mean: Some((p_sum / n_p as f64) as f32),
            patch_std: Some(sd(p_sum, p_sq, n_p)),
        })
    }

    /// Every window of history `t` and horizon `p` of episode `e` (those with `t` steps of
    /// past and `p` of future inside the episode), each step's delta and action averaged as
    /// `sampling` says ([`Sampling`]). Errors when `sampling` averages a log of another
    /// stride than the episode's.
    pub fn windows(
        &self,
        e: &Episode,
        t: usize,
        p: usize,
        sampling: Sampling,
    ) -> Result<Vec<Window>> {
        if !sampling.is_snapshot() && sampling.stride != e.stride {
            return Err(Error::input(
                "--data",
                format!(
                    "logged at {} samples per step; the model averages a log of {} ({} {}): \
                     collect it with --log-stride {}",
                    e.stride,
                    sampling.stride,
                    crate::model::sampling::SAMPLING_KEY,
                    sampling.to_metadata(),
                    sampling.stride
                ),
            ));
        }
        let s2 = self.patch.values();
        let (d, a) = e.averaged(sampling.average);
        // `a[k + 1]` leaves step k; `d[k]` enters it.
        let n = e.len();
        Ok((t..n.saturating_sub(p))
            .map(|i| {
                let hist = i + 1 - t..=i;
                Window {
                    patches: e.patches[(i + 1 - t) * s2..(i + 1) * s2].to_vec(),
                    actions: hist.clone().map(|j| a[j]).collect(),
                    deltas: hist.map(|j| d[j]).collect(),
                    future_actions: a[i + 1..i + 1 + p].to_vec(),
                    future_deltas: d[i + 1..i + 1 + p].to_vec(),
                }
            })
            .collect())
    }

    /// Writes the set into `dir` (created if needed) as shards and `stats.json`; a folder that
    /// already holds a dataset is refused rather than mixed into ([`refuse_existing`]).
    pub fn write(&self, dir: &Path, extra_metadata: &[(&str, String)]) -> Result<Vec<PathBuf>> {
        let io = |source| Error::Io {
            path: dir.to_path_buf(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        refuse_existing(dir)?;
        let stats = serde_json::to_string(&self.stats()?).expect("serialisable");
        let s = self.patch.size;
        let mut written = Vec::new();
        for (k, chunk) in self.episodes.chunks(EPISODES_PER_SHARD).enumerate() {
            // Poses and actions are small and flattened; the patches are borrowed, so the
            // shard's bytes are the only copy of them.
            let flat: Vec<Flat> = chunk.iter().map(|e| Flat::of(e, s)).collect();
            let tensors: Vec<TensorRef<'_>> = flat
                .iter()
                .zip(chunk)
                .flat_map(|(f, e)| f.refs(e))
                .collect();
            let infos: Vec<&EpisodeInfo> = chunk.iter().map(|e| &e.info).collect();
            let mut meta = HashMap::from([
                (
                    EPISODES_KEY.to_string(),
                    serde_json::to_string(&infos).expect("serialisable"),
                ),
                (STATS_KEY.to_string(), stats.clone()),
                (PATCH_KEY.to_string(), self.patch.to_metadata()),
                (SAMPLING_KEY.to_string(), self.log().to_metadata()),
            ]);
            for (key, value) in extra_metadata {
                meta.insert(key.to_string(), value.clone());
            }
            let path = dir.join(format!("shard-{k:05}.safetensors"));
            let bytes = tensors::refs_to_bytes(&tensors, Some(meta))?;
            crate::files::write_atomic(&path, &bytes)?;
            written.push(path);
        }
        let path = dir.join("stats.json");
        crate::files::write_atomic(&path, stats.as_bytes())?;
        written.push(path);
        Ok(written)
    }

    /// Reads every `*.safetensors` shard of `dir` (in name order). Errors name the file and the
    /// tensor or field at fault: a missing episode list, a listed episode without its tensors,
    /// shapes that disagree, patch sizes or geometries that differ between episodes or shards,
    /// non-finite values.
    pub fn load(dir: &Path) -> Result<Dataset> {
        let io = |source| Error::Io {
            path: dir.to_path_buf(),
            source,
        };
        let mut shards: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(io)?
            .flatten()
            .map(|f| f.path())
            .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
            .collect();
        shards.sort();
        if shards.is_empty() {
            return Err(Error::input(
                dir.display().to_string(),
                "holds no .safetensors shard (what `vertiformer collect --out` writes)",
            ));
        }
        let (mut size, mut geometry) = (0, None::<(String, String)>);
        let mut strides = None::<(String, usize)>;
        let mut episodes = Vec::new();
        for path in shards {
            let file = TensorFile::read(&path)?;
            let what = file.what().to_string();
            let json = file.metadata().get(PATCH_KEY).cloned().unwrap_or_default();
            same_in_every_shard(&mut geometry, &what, json, |json, first, seen| {
                format!(
                    "its `{PATCH_KEY}` ({}) differs from {first}'s ({}): patches of two \
                     geometries cannot train one model",
                    shown(json),
                    shown(seen)
                )
            })?;
            let stride = match file.metadata().get(SAMPLING_KEY) {
                None => 1,
                Some(json) => {
                    Sampling::from_metadata(json)
                        .map_err(|e| Error::input(&what, e.to_string()))?
                        .stride
                }
            };
            same_in_every_shard(&mut strides, &what, stride, |stride, first, s| {
                format!(
                    "logged at {stride} samples per step, {first} at {s}: one dataset holds one \
                     log rate"
                )
            })?;
            let listed = file
                .metadata()
                .get(EPISODES_KEY)
                .ok_or_else(|| Error::input(&what, format!("has no `{EPISODES_KEY}` metadata")))?;
            let infos: Vec<EpisodeInfo> = serde_json::from_str(listed)
                .map_err(|e| Error::input(&what, format!("metadata `{EPISODES_KEY}`: {e}")))?;
            for info in infos {
                episodes.push(read_episode(&file, info, stride, &mut size)?);
            }
        }
        let (first, json) = geometry.expect("at least one shard");
        let patch = if json.is_empty() {
            PatchSpec::centred(size)
        } else {
            PatchSpec::from_metadata(&json, size)
                .map_err(|e| Error::input(&first, e.to_string()))?
        };
        Ok(Dataset { patch, episodes })
    }
}

/// Errors, naming shard `what`, when its `value` differs from the first shard's in `seen`
/// (`differ(value, first shard, its value)` says how); the first shard sets it.
fn same_in_every_shard<T: PartialEq>(
    seen: &mut Option<(String, T)>,
    what: &str,
    value: T,
    differ: impl FnOnce(&T, &str, &T) -> String,
) -> Result<()> {
    match seen {
        None => *seen = Some((what.to_string(), value)),
        Some((first, s)) if *s != value => {
            return Err(Error::input(what, differ(&value, first, s)));
        }
        Some(_) => {}
    }
    Ok(())
}

/// A shard's `vertiformer.patch` as an error shows it.
fn shown(json: &str) -> &str {
    if json.is_empty() { "absent" } else { json }
}

/// One listed episode of `file` logged at `stride` samples per step, checking its shapes against
/// each other and `patch_size` (set by the first episode read).
fn read_episode(
    file: &TensorFile,
    info: EpisodeInfo,
    stride: usize,
    patch_size: &mut usize,
) -> Result<Episode> {
    let what = file.what();
    let name = &info.name;
    let get = |suffix: &str| {
        let t = format!("{name}.{suffix}");
        let tensor = file
            .f32(&t)
            .map_err(|e| Error::input(what, format!("episode `{name}`: {e}")))?;
        if let Some(i) = tensor.data.iter().position(|v| !v.is_finite()) {
            return Err(Error::input(
                what,
                format!("tensor `{t}` holds {} at index {i}", tensor.data[i]),
            ));
        }
        Ok((t, tensor))
    };
    let (pn, poses) = get("poses")?;
    let (an, actions) = get("actions")?;
    let (tn, patches) = get("patches")?;
    let n = poses.shape.first().copied().unwrap_or(0);
    let bad = |t: &str, shape: &[usize], want: String| {
        Error::input(
            what,
            format!("tensor `{t}` has shape {shape:?}, expected {want}"),
        )
    };
    if poses.shape != [n, 6] || n == 0 || (n - 1) % stride != 0 {
        return Err(bad(
            &pn,
            &poses.shape,
            format!("[N, 6] with N = {stride}·(steps − 1) + 1 (its log's stride)"),
        ));
    }
    if actions.shape != [n, 2] {
        return Err(bad(&an, &actions.shape, format!("[{n}, 2]")));
    }
    let steps = (n - 1) / stride + 1;
    let s = match patches.shape.as_slice() {
        &[m, s, s2] if m == steps && s == s2 && s > 0 => s,
        other => return Err(bad(&tn, other, format!("[{steps}, S, S] (one per step)"))),
    };
    if *patch_size == 0 {
        *patch_size = s;
    } else if s != *patch_size {
        return Err(bad(
            &tn,
            &patches.shape,
            format!(
                "[{n}, {p}, {p}] (the first episode's patch size)",
                p = *patch_size
            ),
        ));
    }
    Ok(Episode {
        info,
        stride,
        poses: poses
            .data
            .chunks_exact(6)
            .map(|c| Pose::from_array(c.try_into().expect("6 values")))
            .collect(),
        actions: actions.data.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
        patches: patches.data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(name: &str, n: usize, s: usize) -> Episode {
        Episode {
            info: EpisodeInfo {
                name: name.into(),
                terrain: "t".into(),
                seed: 1,
                extent: 4.0,
                relief: 0.2,
                event: Event::Timeout,
            },
            stride: 1,
            poses: (0..n)
                .map(|k| Pose::planar(0.1 * k as f32, 0.0, 0.0, 0.05 * k as f32))
                .collect(),
            actions: (0..n).map(|k| [0.3, 0.1 * k as f32]).collect(),
            patches: (0..n * s * s).map(|i| (i % 7) as f32 / 7.0).collect(),
        }
    }

    #[test]
    fn a_written_set_loads_back_equal_and_a_second_write_is_refused() {
        let dir = std::env::temp_dir().join(format!("vf-dataset-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let set = Dataset {
            patch: PatchSpec {
                offset: 0.25,
                ..PatchSpec::centred(4)
            },
            episodes: (0..40)
                .map(|k| episode(&format!("ep{k:05}"), 12, 4))
                .collect(),
        };
        let files = set.write(&dir, &[]).unwrap();
        assert_eq!(files.len(), 3, "two shards and stats.json");
        assert_eq!(Dataset::load(&dir).unwrap(), set);
        let e = set.write(&dir, &[]).unwrap_err();
        assert!(e.to_string().contains("already holds a dataset"), "{e}");
        // A shard of another geometry beside them is refused, naming both shards.
        let other = dir.with_extension("other");
        let _ = std::fs::remove_dir_all(&other);
        let moved = Dataset {
            patch: PatchSpec::centred(4),
            ..set
        };
        moved.write(&other, &[]).unwrap();
        let stray = dir.join("shard-00009.safetensors");
        std::fs::copy(other.join("shard-00000.safetensors"), &stray).unwrap();
        let e = Dataset::load(&dir).unwrap_err().to_string();
        assert!(
            e.contains("shard-00009")
                && e.contains("shard-00000")
                && e.contains("vertiformer.patch"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
        std::fs::remove_dir_all(&other).unwrap();
    }

    #[test]
    fn windows_follow_the_planners_convention() {
        let set = Dataset {
            patch: PatchSpec::centred(2),
            episodes: vec![episode("a", 12, 2)],
        };
        let e = &set.episodes[0];
        let w = set.windows(e, 6, 3, Sampling::SNAPSHOT).unwrap();
        // Newest history pose i from 6 to 12 − 3 − 1 = 8.
        assert_eq!(w.len(), 3);
        let (first, d) = (&w[0], e.deltas());
        assert_eq!(first.actions[5], e.actions[5], "action into pose 6");
        assert_eq!(first.deltas[5], d[5], "delta into pose 6");
        assert_eq!(
            first.future_actions[0], e.actions[6],
            "action leaving pose 6"
        );
        assert_eq!(first.future_deltas[2], d[8], "delta into pose 9");
        assert_eq!(first.patches[..4], e.patches[4..8], "patch at pose 1 first");
    }

    /// `episode`'s steps logged at `stride` samples each: the poses between steps on the
    /// line between them, each command held over its step.
    fn logged(e: &Episode, stride: usize) -> Episode {
        let n = e.poses.len();
        let mut poses = Vec::new();
        let mut actions = Vec::new();
        for k in 0..n {
            for i in 0..if k + 1 == n { 1 } else { stride } {
                let (a, b) = (
                    e.poses[k].to_array(),
                    e.poses[(k + 1).min(n - 1)].to_array(),
                );
                let f = i as f32 / stride as f32;
                poses.push(Pose::from_array(std::array::from_fn(|c| {
                    a[c] + f * (b[c] - a[c])
                })));
                actions.push(e.actions[k]);
            }
        }
        Episode {
            stride,
            poses,
            actions,
            ..e.clone()
        }
    }

    #[test]
    fn snapshots_of_a_finer_log_are_the_steps_and_averages_blend_neighbours() {
        let coarse = episode("a", 14, 2);
        let fine = logged(&coarse, 4);
        assert_eq!(fine.len(), coarse.len());
        let set = Dataset {
            patch: PatchSpec::centred(2),
            episodes: vec![],
        };
        let snap = |e| set.windows(e, 6, 3, Sampling::SNAPSHOT).unwrap();
        let (a, b) = (snap(&coarse), snap(&fine));
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.actions, y.actions);
            assert_eq!(x.future_actions, y.future_actions);
            for (p, q) in x
                .deltas
                .iter()
                .chain(&x.future_deltas)
                .zip(y.deltas.iter().chain(&y.future_deltas))
            {
                for c in 0..6 {
                    assert!((p[c] - q[c]).abs() < 1e-5, "{p:?} {q:?}");
                }
            }
        }
        // Averaged over two steps' samples: held commands blend as the taps say, and a delta
        // is the mean of eight one-step deltas ending at the step.
        let avg = set.windows(&fine, 6, 3, Sampling::REFERENCE).unwrap();
        let w = &avg[0]; // newest history step 6
        let taps = Sampling::REFERENCE.action_taps();
        for (j, got) in w.future_actions.iter().enumerate() {
            let k = 6 + j;
            let want: Vec<f32> = (0..2)
                .map(|c| taps[0] * coarse.actions[k][c] + taps[1] * coarse.actions[k - 1][c])
                .collect();
            assert!((got[0] - want[0]).abs() < 1e-6 && (got[1] - want[1]).abs() < 1e-6);
        }
        let at = |i: usize| &fine.poses[i];
        let mean: Vec<f32> = (0..6)
            .map(|c| {
                (0..8)
                    .map(|m| at(28 - m - 4).delta_to(at(28 - m), DeltaFrame::Body)[c])
                    .sum::<f32>()
                    / 8.0
            })
            .collect();
        for (got, want) in w.future_deltas[0].iter().zip(&mean) {
            assert!((got - want).abs() < 1e-6, "delta into step 7");
        }
        // A model averaging another log is refused, naming the flag that fixes it.
        let e = set.windows(&coarse, 6, 3, Sampling::REFERENCE).unwrap_err();
        assert!(e.to_string().contains("--log-stride 4"), "{e}");
    }

    #[test]
    fn stats_describe_the_data() {
        let set = Dataset {
            patch: PatchSpec::centred(2),
            episodes: vec![episode("a", 50, 2)],
        };
        let s = set.stats().unwrap();
        let pdm = s.pose_diff_max.unwrap();
        assert!((pdm[0] - 0.1).abs() < 0.01, "{pdm:?}");
        assert!((pdm[5] - 0.05).abs() < 1e-4, "{pdm:?}");
        assert_eq!(pdm[2], 1e-4, "a component that never moves keeps the floor");
        assert!((s.action_mean.unwrap()[0] - 0.3).abs() < 1e-6);
        assert!(s.action_std.unwrap()[0] <= 1e-4 + 1e-6);
    }
}
