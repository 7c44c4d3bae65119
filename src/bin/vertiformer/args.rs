//! Value parsers shared by every subcommand's options: each float option goes through one of
//! them, so NaN, infinity and (where it means nothing) zero or negative values are refused by
//! clap with an error naming the option, before anything runs.

use clap::builder::{PossibleValuesParser, TypedValueParser};
use vertiformer::Named;
use vertiformer::planner::MppiParams;
use vertiformer::planner::global::Traversability;
use vertiformer::world::PatchSpec;

/// The MPPI options `plan` and `eval` share.
#[derive(clap::Args)]
pub struct MppiTuning {
    /// MPPI temperature λ, relative to the candidates' median excess cost (0: the best one).
    #[arg(long, default_value_t = MppiParams::default().lambda, value_parser = non_negative)]
    lambda: f32,
    /// Lowest commanded speed MPPI samples (m/s; negative allows reversing).
    #[arg(long, default_value_t = MppiParams::default().u_min[0], allow_hyphen_values = true, value_parser = min_speed)]
    min_speed: f32,
}

impl MppiTuning {
    /// `params` with this temperature and speed floor.
    pub fn apply(&self, params: MppiParams) -> MppiParams {
        MppiParams {
            lambda: self.lambda,
            u_min: [self.min_speed, params.u_min[1]],
            ..params
        }
    }
}

/// A speed floor below MPPI's top speed (`u_max[0]`, 1 m/s).
fn min_speed(s: &str) -> Result<f32, String> {
    let v = finite(s)?;
    let top = MppiParams::default().u_max[0];
    if v < top {
        Ok(v)
    } else {
        Err(format!("{v} m/s is not below the top speed of {top} m/s"))
    }
}

/// The global planner's limits (the A* path of IKD, BC and pure pursuit) `plan` and `eval`
/// share.
#[derive(clap::Args)]
pub struct GlobalLimits {
    /// IKD/BC/pursuit global planner: highest traversable step under the footprint (m).
    #[arg(long, default_value_t = Traversability::default().max_step, value_parser = positive, allow_hyphen_values = true)]
    max_step: f32,
    /// IKD/BC/pursuit global planner: steepest traversable slope (rad).
    #[arg(long, default_value_t = Traversability::default().max_slope, value_parser = positive, allow_hyphen_values = true)]
    max_slope: f32,
}

impl GlobalLimits {
    /// The default traversability model with these limits.
    pub fn traversability(&self) -> Traversability {
        Traversability {
            max_step: self.max_step,
            max_slope: self.max_slope,
            ..Traversability::default()
        }
    }
}

/// One float, parsed and required finite.
pub fn finite(s: &str) -> Result<f32, String> {
    let v: f32 = s
        .trim()
        .parse()
        .map_err(|e| format!("`{s}` is not a number: {e}"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{v} is not a finite number"))
    }
}

/// A finite float > 0 (a scale, a resolution, a tolerance, a step, a slope).
pub fn positive(s: &str) -> Result<f32, String> {
    let v = finite(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("{v} is not positive"))
    }
}

/// The tallest rock a testbed may have (m): ten times the crawler's length; taller is a typo.
pub const MAX_ROCK_HEIGHT: f32 = 10.0;

/// A rock height: positive and at most [`MAX_ROCK_HEIGHT`].
pub fn rock_height(s: &str) -> Result<f32, String> {
    let v = positive(s)?;
    if v <= MAX_ROCK_HEIGHT {
        Ok(v)
    } else {
        Err(format!("{v} m is taller than {MAX_ROCK_HEIGHT} m"))
    }
}

/// A finite float ≥ 0 (a temperature).
pub fn non_negative(s: &str) -> Result<f32, String> {
    let v = finite(s)?;
    if v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("{v} is negative"))
    }
}

/// `N` comma-separated finite floats (`x,y,yaw`).
pub fn floats<const N: usize>(s: &str) -> Result<[f32; N], String> {
    let v: Vec<f32> = s.split(',').map(finite).collect::<Result<_, _>>()?;
    v.try_into()
        .map_err(|v: Vec<f32>| format!("{} numbers given, expected {N}", v.len()))
}

/// `N` comma-separated finite, non-zero floats (per-component scales).
pub fn nonzero_floats<const N: usize>(s: &str) -> Result<[f32; N], String> {
    let v = floats::<N>(s)?;
    match v.iter().position(|x| *x == 0.0) {
        Some(i) => Err(format!("component {i} is 0: scales must be non-zero")),
        None => Ok(v),
    }
}

/// A patch geometry (`collect --patch`, [`PatchSpec::parse`]); the size is set apart
/// (`--patch-size`), 1 here.
pub fn patch_geometry(s: &str) -> Result<PatchSpec, String> {
    PatchSpec::parse(s, 1).map_err(|e| e.to_string())
}

/// The parser of an option that names a value of a library enum (`--backend`, `--mode`, ...):
/// the help lists the enum's names and a wrong one is refused, naming the option and the names,
/// through the enum's own `FromStr`.
pub fn named<T: Named + Send + Sync>() -> impl TypedValueParser<Value = T> {
    PossibleValuesParser::new(T::names()).try_map(|s| s.parse::<T>())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_refuse_nan_infinity_and_bad_counts() {
        assert_eq!(finite("-1.5"), Ok(-1.5));
        assert_eq!(positive("0.02"), Ok(0.02));
        for bad in ["nan", "NaN", "inf", "-inf", "1e39", "x", ""] {
            assert!(finite(bad).is_err(), "{bad}");
        }
        for bad in ["0", "-0.1", "nan"] {
            assert!(positive(bad).is_err(), "{bad}");
        }
        assert_eq!(floats::<3>("1, 2,3"), Ok([1.0, 2.0, 3.0]));
        assert!(floats::<3>("1,2").unwrap_err().contains("expected 3"));
        assert!(floats::<2>("1,nan").unwrap_err().contains("finite"));
        assert!(
            nonzero_floats::<2>("1,0")
                .unwrap_err()
                .contains("component 1")
        );
    }
}
