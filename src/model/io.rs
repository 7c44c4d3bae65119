//! Model inputs and outputs: the history and futures of a batch of candidates (validated against
//! the configuration: sizes and finite values), the task they imply, and the predictions.

use std::collections::HashMap;
use std::path::Path;

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::model::config::ModelConfig;
use crate::model::tensors::{Tensor, TensorFile};
use crate::named::Named;

/// Which prediction the caller wants; it follows from which futures are given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Task {
    /// Forward kinodynamics: future actions given, poses predicted.
    Fkd,
    /// Inverse kinodynamics: future poses given, actions predicted.
    Ikd,
    /// Behaviour cloning: neither given, both predicted.
    Bc,
    /// Both futures given.
    All,
}

impl Task {
    /// The task implied by which futures are present.
    pub fn from_presence(actions: bool, poses: bool) -> Task {
        match (actions, poses) {
            (true, false) => Task::Fkd,
            (false, true) => Task::Ikd,
            (false, false) => Task::Bc,
            (true, true) => Task::All,
        }
    }

    /// Whether this task feeds the future actions.
    pub fn uses_actions(self) -> bool {
        matches!(self, Task::Fkd | Task::All)
    }

    /// Whether this task feeds the future poses.
    pub fn uses_poses(self) -> bool {
        matches!(self, Task::Ikd | Task::All)
    }
}

impl Named for Task {
    const WHAT: &'static str = "task";
    /// All four tasks.
    const ALL: &'static [Task] = &[Task::Fkd, Task::Ikd, Task::Bc, Task::All];
    /// Lower-case name (`fkd`, `ikd`, `bc`, `all`), as in the golden files and the CLI.
    fn name(self) -> &'static str {
        match self {
            Task::Fkd => "fkd",
            Task::Ikd => "ikd",
            Task::Bc => "bc",
            Task::All => "all",
        }
    }
}

crate::named!(Task);

/// The past of a batch of candidates, flattened row-major.
#[derive(Debug, Clone, Copy)]
pub struct History<'a> {
    /// Candidates.
    pub batch: usize,
    /// `[B, T, S, S]` terrain patches (normalised as in SPEC §6).
    pub patches: &'a [f32],
    /// `[B, T, 2]` past actions.
    pub actions: &'a [f32],
    /// `[B, T, 6]` past pose deltas (normalised).
    pub poses: &'a [f32],
}

/// What is known of the future of a batch; a missing part is replaced by its mask token.
#[derive(Debug, Clone, Copy, Default)]
pub struct Futures<'a> {
    /// `[B, P, 2]` future actions (FKD), or `None`.
    pub actions: Option<&'a [f32]>,
    /// `[B, P, 6]` future pose deltas (IKD), or `None`.
    pub poses: Option<&'a [f32]>,
}

impl Futures<'_> {
    /// The task these futures imply.
    pub fn task(&self) -> Task {
        Task::from_presence(self.actions.is_some(), self.poses.is_some())
    }
}

/// Predictions for a batch, in model units (SPEC §6).
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Candidates.
    pub batch: usize,
    /// `[B, P, 6]` predicted pose deltas.
    pub poses: Vec<f32>,
    /// `[B, P, 2]` predicted actions.
    pub actions: Vec<f32>,
}

/// Checks a flat input: its length is `batch` times the per-candidate shape, and every value
/// is finite (the error names the tensor and the first bad multi-index).
pub fn check_input(name: &str, data: &[f32], batch: usize, per: &[usize]) -> Result<()> {
    let each: usize = per.iter().product();
    if data.len() != batch * each {
        let mut shape = vec![batch];
        shape.extend_from_slice(per);
        return Err(Error::input(
            name,
            format!(
                "holds {} values, expected {} for shape {shape:?}",
                data.len(),
                batch * each
            ),
        ));
    }
    check_finite(name, data, &[&[batch], per].concat())
}

/// The multi-index in `shape` and value of the first NaN or infinity in `data`, if any.
pub fn first_non_finite(data: &[f32], shape: &[usize]) -> Option<(Vec<usize>, f32)> {
    let flat = data.iter().position(|v| !v.is_finite())?;
    let mut index = vec![0; shape.len()];
    let mut rest = flat;
    for (i, &dim) in shape.iter().enumerate().rev() {
        index[i] = rest % dim.max(1);
        rest /= dim.max(1);
    }
    Some((index, data[flat]))
}

/// Errors on the first NaN or infinity, naming its multi-index in `shape`.
pub fn check_finite(name: &str, data: &[f32], shape: &[usize]) -> Result<()> {
    match first_non_finite(data, shape) {
        Some((index, value)) => Err(Error::NonFinite {
            name: name.to_string(),
            index,
            value,
        }),
        None => Ok(()),
    }
}

impl History<'_> {
    /// Validates sizes against the configuration and values for finiteness.
    pub fn validate(&self, cfg: &ModelConfig) -> Result<()> {
        let (t, s) = (cfg.history_len, cfg.patch_size);
        if self.batch == 0 {
            return Err(Error::input("batch", "must hold at least one candidate"));
        }
        check_input("patches", self.patches, self.batch, &[t, s, s])?;
        check_input("actions", self.actions, self.batch, &[t, 2])?;
        check_input("poses", self.poses, self.batch, &[t, 6])
    }
}

impl Futures<'_> {
    /// Validates a decode of `batch` candidates against a context encoded for `ctx_batch`
    /// (1, shared by all, or `batch`), and these futures for it.
    pub fn validate_decode(&self, cfg: &ModelConfig, ctx_batch: usize, batch: usize) -> Result<()> {
        if ctx_batch != 1 && ctx_batch != batch {
            return Err(Error::input(
                "context",
                format!("encoded for {ctx_batch} candidates, cannot serve a decode of {batch}"),
            ));
        }
        if batch == 0 {
            return Err(Error::input("batch", "must hold at least one candidate"));
        }
        self.validate(cfg, batch)
    }

    /// Validates sizes against the configuration and values for finiteness.
    pub fn validate(&self, cfg: &ModelConfig, batch: usize) -> Result<()> {
        if let Some(a) = self.actions {
            check_input("future_actions", a, batch, &[cfg.pred_len, 2])?;
        }
        if let Some(p) = self.poses {
            check_input("future_poses", p, batch, &[cfg.pred_len, 6])?;
        }
        Ok(())
    }
}

/// Named per-candidate dimensions of an input tensor, for error messages.
type NamedDims = Vec<(&'static str, usize)>;

/// Input tensors as read from a file for `vertiformer infer` (owned, with shapes).
#[derive(Debug, Clone)]
pub struct InputSet {
    /// `[B, T, S, S]`.
    pub patches: Tensor,
    /// `[B, T, 2]`.
    pub actions: Tensor,
    /// `[B, T, 6]`.
    pub poses: Tensor,
    /// `[B, P, 2]`, optional.
    pub future_actions: Option<Tensor>,
    /// `[B, P, 6]`, optional.
    pub future_poses: Option<Tensor>,
}

impl InputSet {
    /// The tensor names an input file may hold.
    pub const NAMES: [&'static str; 5] = [
        "patches",
        "actions",
        "poses",
        "future_actions",
        "future_poses",
    ];

    /// Reads the input tensors from a safetensors file.
    pub fn read(path: &Path) -> Result<Self> {
        Self::from_file(&TensorFile::read(path)?)
    }

    /// Takes the input tensors from a parsed file. A tensor of any other name is an error (a
    /// typo such as `future_action` would otherwise silently change the task).
    pub fn from_file(f: &TensorFile) -> Result<Self> {
        if let Some(other) = f.names().find(|n| !Self::NAMES.contains(n)) {
            return Err(Error::input(
                other,
                format!(
                    "{}: not an input the engine knows (it accepts {})",
                    f.what(),
                    Self::NAMES.join(", ")
                ),
            ));
        }
        Self::take(f)
    }

    /// Takes the input tensors from a file that may hold others besides (a golden file with
    /// the reference's outputs next to its inputs); [`InputSet::from_file`] refuses those.
    pub fn take(f: &TensorFile) -> Result<Self> {
        let opt = |name: &str| f.contains(name).then(|| f.f32(name)).transpose();
        Ok(InputSet {
            patches: f.f32("patches")?,
            actions: f.f32("actions")?,
            poses: f.f32("poses")?,
            future_actions: opt("future_actions")?,
            future_poses: opt("future_poses")?,
        })
    }

    /// Checks every shape against the configuration and the other tensors, and every value
    /// for finiteness; returns the batch size.
    pub fn validate(&self, cfg: &ModelConfig) -> Result<usize> {
        let (t, p, s) = (cfg.history_len, cfg.pred_len, cfg.patch_size);
        let batch = *self
            .patches
            .shape
            .first()
            .ok_or_else(|| Error::input("patches", "is a scalar, expected [B, T, S, S]"))?;
        let mut all: Vec<(&str, &Tensor, NamedDims)> = vec![
            ("patches", &self.patches, vec![("T", t), ("S", s), ("S", s)]),
            (
                "actions",
                &self.actions,
                vec![("T", t), ("action width", 2)],
            ),
            ("poses", &self.poses, vec![("T", t), ("pose width", 6)]),
        ];
        if let Some(fa) = &self.future_actions {
            all.push(("future_actions", fa, vec![("P", p), ("action width", 2)]));
        }
        if let Some(fp) = &self.future_poses {
            all.push(("future_poses", fp, vec![("P", p), ("pose width", 6)]));
        }
        for (name, tensor, dims) in &all {
            let shape = &tensor.shape;
            let mut expected = vec![batch];
            expected.extend(dims.iter().map(|d| d.1));
            if shape.len() != expected.len() {
                let axes: Vec<&str> = dims.iter().map(|d| d.0).collect();
                return Err(Error::input(
                    *name,
                    format!(
                        "has rank {} (shape {shape:?}), expected rank {}: [B, {}] = {expected:?}",
                        shape.len(),
                        expected.len(),
                        axes.join(", ")
                    ),
                ));
            }
            if shape[0] != batch {
                return Err(Error::input(
                    *name,
                    format!("batch size {} disagrees with patches' {batch}", shape[0]),
                ));
            }
            for (i, (dim_name, want)) in dims.iter().enumerate() {
                if shape[i + 1] != *want {
                    return Err(Error::input(
                        *name,
                        format!(
                            "dimension {} ({dim_name}) is {}, the model needs {want} (shape {shape:?})",
                            i + 1,
                            shape[i + 1]
                        ),
                    ));
                }
            }
            check_finite(name, &tensor.data, shape)?;
        }
        if batch == 0 {
            return Err(Error::input("patches", "batch size is 0"));
        }
        Ok(batch)
    }

    /// The history part as a borrowed view (call [`InputSet::validate`] first).
    pub fn history(&self) -> History<'_> {
        History {
            batch: self.patches.shape.first().copied().unwrap_or(0),
            patches: &self.patches.data,
            actions: &self.actions.data,
            poses: &self.poses.data,
        }
    }

    /// The futures selected by `task` (an error when the task needs a tensor that is absent).
    pub fn futures(&self, task: Task) -> Result<Futures<'_>> {
        fn need<'t>(
            want: bool,
            t: &'t Option<Tensor>,
            name: &str,
            task: Task,
        ) -> Result<Option<&'t [f32]>> {
            match (want, t) {
                (false, _) => Ok(None),
                (true, Some(t)) => Ok(Some(&t.data)),
                (true, None) => Err(Error::MissingTensor {
                    name: format!("{name} (needed by task {})", task.name()),
                }),
            }
        }
        Ok(Futures {
            actions: need(
                task.uses_actions(),
                &self.future_actions,
                "future_actions",
                task,
            )?,
            poses: need(task.uses_poses(), &self.future_poses, "future_poses", task)?,
        })
    }

    /// The task implied by which futures are present.
    pub fn implied_task(&self) -> Task {
        Task::from_presence(self.future_actions.is_some(), self.future_poses.is_some())
    }
}

impl Prediction {
    /// Errors on the first non-finite prediction ([`Error::NonFiniteOutput`]), naming the output
    /// and its index; `inputs` (name, values) are what the forward read, and the error says
    /// which held the largest magnitude, since finite inputs far outside the model's units are
    /// what overflows.
    pub fn check_finite(&self, pred_len: usize, inputs: &[(&str, &[f32])]) -> Result<()> {
        for (name, data, width) in [
            ("pred_poses", &self.poses, 6),
            ("pred_actions", &self.actions, 2),
        ] {
            if let Some((index, value)) = first_non_finite(data, &[self.batch, pred_len, width]) {
                let largest = inputs
                    .iter()
                    .filter_map(|(n, v)| {
                        v.iter()
                            .map(|x| x.abs())
                            .max_by(f32::total_cmp)
                            .map(|m| (*n, m))
                    })
                    .max_by(|a, b| a.1.total_cmp(&b.1));
                let cause = match largest {
                    Some((n, m)) => format!(
                        "weights and inputs are finite, so the arithmetic overflowed f32; the \
                         largest input magnitude is {m:e} in `{n}` (the model expects values \
                         of order 1, SPEC §6)"
                    ),
                    None => {
                        "weights and inputs are finite, so the arithmetic overflowed f32".into()
                    }
                };
                return Err(Error::NonFiniteOutput {
                    name: name.into(),
                    index,
                    value,
                    cause,
                });
            }
        }
        Ok(())
    }

    /// The output tensors of `vertiformer infer`: `pred_poses [B,P,6]`, `pred_actions [B,P,2]`.
    pub fn tensors(&self, pred_len: usize) -> Vec<(String, Tensor)> {
        vec![
            (
                "pred_poses".into(),
                Tensor::new(vec![self.batch, pred_len, 6], self.poses.clone()),
            ),
            (
                "pred_actions".into(),
                Tensor::new(vec![self.batch, pred_len, 2], self.actions.clone()),
            ),
        ]
    }

    /// Metadata written beside the outputs.
    pub fn metadata(task: Task, backend: Backend) -> HashMap<String, String> {
        HashMap::from([
            ("vertiformer.task".to_string(), task.name().to_string()),
            (
                "vertiformer.backend".to_string(),
                backend.name().to_string(),
            ),
        ])
    }
}
