//! The geometry of the terrain patches a checkpoint was trained on (SPEC §6): how many cells, how
//! long and wide a rectangle, where along the heading it sits, which way its rows and columns run,
//! and the height clip. It travels with a checkpoint as the `vertiformer.patch` metadata
//! ([`PATCH_KEY`]) and with a dataset, so that the planner, `collect` and the trainer cut what the
//! model saw. A checkpoint without it gets the reference's crop ([`PatchSpec::reference`]).
//!
//! The cutters (`world::patch` on the CPU, `shaders/patch.wgsl` on the GPU) place sample `(i, j)`
//! of an `S×S` patch (stored at `i·S + j`) at forward offset `a` and lateral offset `b` (+ to the
//! left of the body) given by [`PatchSpec::sample_offsets`]; both build every offset from the same
//! two numbers per axis ([`AxisGrid`]), so they agree to the bit.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::model::config::strict;

/// Metadata key of the patch geometry.
pub const PATCH_KEY: &str = "vertiformer.patch";

/// What [`PatchSpec::parse`] takes, for its errors.
const PATCH_FORMS: &str = "not a preset (look-ahead, centred, reference) nor LENGTH,WIDTH,OFFSET";

/// Which index runs along the heading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PatchAxes {
    /// Rows run from the front edge (row 0) to the back, columns from the left edge (column 0)
    /// to the right: this project's layout.
    RowsForward,
    /// Columns run from the front edge (column 0) to the back, rows from the right edge (row 0)
    /// to the left: the reference deployment's crop (`Grid.py` of acard5meg/VERTIFORMER_ikd,
    /// SPEC §6 gives the derivation).
    ColumnsForward,
}

/// Size, extent, placement and clip of a patch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchSpec {
    /// Samples per side (`S`, the model's `patch_size`).
    pub size: usize,
    /// Extent along the heading, metres.
    pub length: f32,
    /// Extent across the heading, metres.
    pub width: f32,
    /// Where the rectangle's centre is along the heading, metres ahead of the pose (negative:
    /// behind).
    pub offset: f32,
    /// Height difference (m) that maps to ±1; larger ones are clipped.
    pub clip: f32,
    /// Which index runs along the heading.
    pub axes: PatchAxes,
}

/// The offsets of one axis of a patch: sample `k` lies at `half − (k + 0.5)·step`, both numbers
/// rounded to f32 once here, which the GPU kernel receives as they are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisGrid {
    /// The offset of the edge before sample 0.
    pub half: f32,
    /// The signed spacing of the samples.
    pub step: f32,
}

impl AxisGrid {
    /// Offset of sample `k`: `half − (k + 0.5)·step`, in the kernel's order of operations.
    pub fn at(&self, k: usize) -> f32 {
        self.half - (k as f32 + 0.5) * self.step
    }
}

/// The `vertiformer.patch` object: every field optional, absent ones the reference's.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct PatchMetadata {
    cells: Option<usize>,
    length: Option<f32>,
    width: Option<f32>,
    offset: Option<f32>,
    clip: Option<f32>,
    axes: Option<PatchAxes>,
}

impl PatchSpec {
    /// The reference's extent along the heading (m).
    pub const LENGTH: f32 = 0.8;
    /// The reference's extent across the heading (m).
    pub const WIDTH: f32 = 0.32;
    /// The reference's clip (m).
    pub const CLIP: f32 = 0.5;
    /// The fields `vertiformer.patch` may hold.
    pub const FIELDS: &'static [&'static str] =
        &["cells", "length", "width", "offset", "clip", "axes"];

    /// The reference deployment's crop: 0.8 m along the heading by 0.32 m across, its centre
    /// 0.4 m behind the pose (it covers the 0.8 m the robot has just driven over), columns
    /// along the heading; the geometry of a checkpoint without `vertiformer.patch`.
    pub fn reference(size: usize) -> PatchSpec {
        PatchSpec {
            size,
            length: Self::LENGTH,
            width: Self::WIDTH,
            offset: -0.5 * Self::LENGTH,
            clip: Self::CLIP,
            axes: PatchAxes::ColumnsForward,
        }
    }

    /// The reference's extent centred on the pose, rows along the heading: what this project's
    /// first models were trained on.
    pub fn centred(size: usize) -> PatchSpec {
        PatchSpec {
            offset: 0.0,
            axes: PatchAxes::RowsForward,
            ..Self::reference(size)
        }
    }

    /// A patch that covers the wheels and the next second: 1.2 m along the heading from 0.3 m
    /// behind the pose to 0.9 m ahead (where the front axle is two steps of a chunk on at
    /// 1 m/s), 0.5 m across (the crawler's 0.38 m track and its wheels), rows along the
    /// heading; what `collect` cuts by default.
    pub fn look_ahead(size: usize) -> PatchSpec {
        PatchSpec {
            length: 1.2,
            width: 0.5,
            offset: 0.3,
            ..Self::centred(size)
        }
    }

    /// A geometry by name at `size` cells a side: `look-ahead`, `centred`, `reference` (the
    /// presets above) or `LENGTH,WIDTH,OFFSET` in metres (rows along the heading, the centre
    /// `OFFSET` ahead of the pose); errors name `patch`.
    pub fn parse(s: &str, size: usize) -> Result<PatchSpec> {
        let spec = match s {
            "look-ahead" => Self::look_ahead(size),
            "centred" => Self::centred(size),
            "reference" => Self::reference(size),
            _ => {
                let v: Vec<f32> = s
                    .split(',')
                    .map(|x| x.trim().parse::<f32>())
                    .collect::<std::result::Result<_, _>>()
                    .map_err(|_| Error::input("patch", format!("`{s}` is {PATCH_FORMS}")))?;
                let [length, width, offset] = v[..] else {
                    return Err(Error::input(
                        "patch",
                        format!("`{s}` holds {} numbers: {PATCH_FORMS}", v.len()),
                    ));
                };
                PatchSpec {
                    length,
                    width,
                    offset,
                    ..Self::centred(size)
                }
            }
        };
        spec.validate()?;
        Ok(spec)
    }

    /// Values per patch (`S²`).
    pub fn values(&self) -> usize {
        self.size * self.size
    }

    /// The forward axis: sample `k` along the heading at `(L/2 + offset) − (k + 0.5)·L/S`.
    pub fn forward(&self) -> AxisGrid {
        AxisGrid {
            half: 0.5 * self.length + self.offset,
            step: self.length / self.size as f32,
        }
    }

    /// The lateral axis (+ to the left): from the left edge (`W/2 − (k + 0.5)·W/S`) where rows
    /// run forward, from the right edge (the same negated) where columns do.
    pub fn lateral(&self) -> AxisGrid {
        let (half, step) = (0.5 * self.width, self.width / self.size as f32);
        match self.axes {
            PatchAxes::RowsForward => AxisGrid { half, step },
            PatchAxes::ColumnsForward => AxisGrid {
                half: -half,
                step: -step,
            },
        }
    }

    /// `(forward, lateral)` offsets (m) of sample `(i, j)` (row `i`, column `j`).
    pub fn sample_offsets(&self, i: usize, j: usize) -> (f32, f32) {
        let (f, l) = (self.forward(), self.lateral());
        match self.axes {
            PatchAxes::RowsForward => (f.at(i), l.at(j)),
            PatchAxes::ColumnsForward => (f.at(j), l.at(i)),
        }
    }

    /// Checks that the size is at least 1, the extents and clip positive and finite and the
    /// offset finite and within 10 m; the error names the field.
    pub fn validate(&self) -> Result<()> {
        if self.size == 0 {
            return Err(Error::input("patch.size", "must be at least 1"));
        }
        for (name, v) in [
            ("patch.length", self.length),
            ("patch.width", self.width),
            ("patch.clip", self.clip),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 100.0) {
                return Err(Error::input(
                    name,
                    format!("{v} is not positive, finite and at most 100 m"),
                ));
            }
        }
        if !self.offset.is_finite() || self.offset.abs() > 10.0 {
            return Err(Error::input(
                "patch.offset",
                format!("{} m is not finite and within ±10 m", self.offset),
            ));
        }
        Ok(())
    }

    /// Parses `vertiformer.patch` for a model of `size` cells a side: an unknown field is an
    /// error naming it and the closest known one, a `cells` other than `size` or an invalid
    /// value an error naming the field; absent fields are the reference's.
    pub fn from_metadata(json: &str, size: usize) -> Result<PatchSpec> {
        let m: PatchMetadata = strict(PATCH_KEY, json, Self::FIELDS)?;
        if let Some(cells) = m.cells.filter(|&c| c != size) {
            return Err(Error::config(
                format!("{PATCH_KEY}.cells"),
                format!("{cells} contradicts the model's patch size {size} (img_encoder's input)"),
            ));
        }
        let r = Self::reference(size);
        let spec = PatchSpec {
            size,
            length: m.length.unwrap_or(r.length),
            width: m.width.unwrap_or(r.width),
            offset: m.offset.unwrap_or(r.offset),
            clip: m.clip.unwrap_or(r.clip),
            axes: m.axes.unwrap_or(r.axes),
        };
        spec.validate()
            .map_err(|e| Error::config(PATCH_KEY, e.to_string()))?;
        Ok(spec)
    }

    /// The `vertiformer.patch` JSON with every field.
    pub fn to_metadata(&self) -> String {
        serde_json::to_string(&PatchMetadata {
            cells: Some(self.size),
            length: Some(self.length),
            width: Some(self.width),
            offset: Some(self.offset),
            clip: Some(self.clip),
            axes: Some(self.axes),
        })
        .expect("plain fields serialise")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_centred_layout_puts_row_0_in_front_and_column_0_on_the_left() {
        let spec = PatchSpec::centred(4);
        // L/S = 0.2: rows at 0.3, 0.1, −0.1, −0.3; W/S = 0.08: columns at 0.12, 0.04, ...
        for (k, (fwd, lat)) in [(0.3, 0.12), (0.1, 0.04), (-0.1, -0.04), (-0.3, -0.12)]
            .into_iter()
            .enumerate()
        {
            let (a, _) = spec.sample_offsets(k, 0);
            let (_, b) = spec.sample_offsets(0, k);
            assert!((a - fwd).abs() < 1e-7 && (b - lat).abs() < 1e-7, "{k}");
        }
    }

    #[test]
    fn the_reference_crop_lies_behind_with_columns_forward_and_row_0_on_the_right() {
        let spec = PatchSpec::reference(4);
        // Centre 0.4 m behind: columns at −0.1, −0.3, −0.5, −0.7; rows from the right edge.
        for (k, (fwd, lat)) in [(-0.1, -0.12), (-0.3, -0.04), (-0.5, 0.04), (-0.7, 0.12)]
            .into_iter()
            .enumerate()
        {
            let (a, _) = spec.sample_offsets(0, k);
            let (_, b) = spec.sample_offsets(k, 0);
            assert!(
                (a - fwd).abs() < 1e-6 && (b - lat).abs() < 1e-7,
                "{k}: {a} {b}"
            );
        }
        // The lateral grid of the columns-forward layout is the rows-forward one negated,
        // which is exact: the two layouts' samples differ by a transposition and a flip only.
        let c = PatchSpec::centred(4);
        for k in 0..4 {
            assert_eq!(spec.lateral().at(k), -c.lateral().at(k));
        }
    }

    #[test]
    fn metadata_round_trips_and_absent_fields_are_the_references() {
        let spec = PatchSpec::look_ahead(16);
        assert_eq!(
            PatchSpec::from_metadata(&spec.to_metadata(), 16).unwrap(),
            spec
        );
        assert_eq!(
            PatchSpec::from_metadata("{}", 8).unwrap(),
            PatchSpec::reference(8)
        );
        let half = PatchSpec::from_metadata(r#"{"axes": "rows_forward"}"#, 8).unwrap();
        assert_eq!(half.axes, PatchAxes::RowsForward);
        assert_eq!(half.offset, -0.4);
    }

    #[test]
    fn bad_metadata_is_an_error_naming_the_field() {
        for (json, want) in [
            (r#"{"lenght": 1.0}"#, "vertiformer.patch.lenght"),
            (r#"{"cells": 8}"#, "vertiformer.patch.cells"),
            (r#"{"width": -1.0}"#, "patch.width"),
            (r#"{"offset": 1e9}"#, "patch.offset"),
            (r#"{"axes": "diagonal"}"#, "vertiformer.patch"),
            ("[1]", "vertiformer.patch"),
        ] {
            let e = PatchSpec::from_metadata(json, 16).unwrap_err().to_string();
            assert!(e.contains(want), "{json}: {e}");
        }
    }

    #[test]
    fn names_and_triples_parse_and_bad_ones_are_named() {
        assert_eq!(
            PatchSpec::parse("centred", 8).unwrap(),
            PatchSpec::centred(8)
        );
        assert_eq!(
            PatchSpec::parse("1.2, 0.5, 0.3", 16).unwrap(),
            PatchSpec::look_ahead(16)
        );
        for (bad, want) in [
            ("ahead", "patch"),
            ("1,2", "2 numbers"),
            ("nan,1,0", "patch.length"),
            ("1,1,20", "patch.offset"),
        ] {
            let e = PatchSpec::parse(bad, 16).unwrap_err().to_string();
            assert!(e.contains(want), "{bad}: {e}");
        }
    }

    #[test]
    fn bad_specs_are_errors_naming_the_field() {
        let spec = PatchSpec::centred(4);
        for (s, name) in [
            (PatchSpec::centred(0), "patch.size"),
            (
                PatchSpec {
                    length: f32::NAN,
                    ..spec
                },
                "patch.length",
            ),
            (
                PatchSpec {
                    width: -1.0,
                    ..spec
                },
                "patch.width",
            ),
            (PatchSpec { clip: 0.0, ..spec }, "patch.clip"),
            (
                PatchSpec {
                    offset: f32::INFINITY,
                    ..spec
                },
                "patch.offset",
            ),
        ] {
            let e = s.validate().unwrap_err().to_string();
            assert!(e.contains(name), "{e}");
        }
    }
}
