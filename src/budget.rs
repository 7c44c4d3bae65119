//! The memory budget: before a large allocation (a planner's `[K, N]` buffers, a forward's
//! activations for a batch, a decoded heightmap, a picture) the library estimates what it will
//! take and refuses, with an error naming the parameter and the bytes, when that exceeds the
//! budget, instead of letting the allocator abort the process.
//!
//! The budget is a fixed [`DEFAULT_MEMORY_BUDGET`] of 8 GiB unless the environment variable
//! [`MEMORY_BUDGET_ENV`] says otherwise. It is fixed rather than a share of the machine's memory
//! so that a configuration accepted on one machine is accepted on every other (tests, CI and the
//! robot agree); it is there to catch the typo (`--samples 10000000` for `1000`), not to size a
//! run to the machine, which the operating system does. 8 GiB is dozens of times what the
//! paper's planner (K = 1000, N = 18, D = 512) needs and fits a robot computer; raise it with the
//! variable on a large machine.

use crate::error::{Error, Result};
use crate::model::ModelConfig;

/// The budget when [`MEMORY_BUDGET_ENV`] is not set: 8 GiB.
pub const DEFAULT_MEMORY_BUDGET: u64 = 8 << 30;

/// Environment variable overriding the budget: a number of bytes, optionally with a binary
/// suffix `K`, `M`, `G` or `T` (`16G`, `512M`).
pub const MEMORY_BUDGET_ENV: &str = "VERTIFORMER_MEMORY_BUDGET";

/// The budget in bytes: [`MEMORY_BUDGET_ENV`] when set, else [`DEFAULT_MEMORY_BUDGET`]. A value
/// that is not a size is an error naming the variable.
pub fn memory_budget() -> Result<u64> {
    match std::env::var(MEMORY_BUDGET_ENV) {
        Ok(v) => parse_size(&v).ok_or_else(|| {
            Error::input(
                MEMORY_BUDGET_ENV,
                format!("`{v}` is not a size in bytes (e.g. 8589934592, 512M, 16G)"),
            )
        }),
        Err(_) => Ok(DEFAULT_MEMORY_BUDGET),
    }
}

fn parse_size(s: &str) -> Option<u64> {
    let s = s.trim();
    let (digits, shift) = match s.char_indices().last()? {
        (i, 'K' | 'k') => (&s[..i], 10),
        (i, 'M' | 'm') => (&s[..i], 20),
        (i, 'G' | 'g') => (&s[..i], 30),
        (i, 'T' | 't') => (&s[..i], 40),
        _ => (s, 0),
    };
    digits.trim().parse::<u64>().ok()?.checked_mul(1 << shift)
}

/// `bytes` as GiB or MiB for messages.
fn human(bytes: u64) -> String {
    if bytes >= 1 << 30 {
        format!("{:.1} GiB", bytes as f64 / (1u64 << 30) as f64)
    } else {
        format!("{:.1} MiB", bytes as f64 / (1u64 << 20) as f64)
    }
}

/// Errors unless `bytes` fits the budget; the error names `name` (the parameter or file at
/// fault) and says what (`what`) would take how many bytes.
pub fn check(name: &str, what: &str, bytes: u64) -> Result<()> {
    let budget = memory_budget()?;
    if bytes <= budget {
        return Ok(());
    }
    Err(Error::input(
        name,
        format!(
            "{what} would take {bytes} bytes ({}), over the memory budget of {budget} bytes \
             ({}); set {MEMORY_BUDGET_ENV} to allow more",
            human(bytes),
            human(budget)
        ),
    ))
}

/// The peak resident memory of this process so far (`VmHWM` of `/proc/self/status`, Linux),
/// or `None` where the system does not say: what the memory estimates are checked against.
pub fn peak_rss() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// `a · b · …` in u64, saturating (an estimate that overflows is over any budget).
pub(crate) fn product(factors: &[usize]) -> u64 {
    factors
        .iter()
        .fold(1u64, |acc, &f| acc.saturating_mul(f as u64))
}

/// Candidates whose activations are in flight at once, at most: the GPU's default maximum
/// batch per submission (`engine::DEFAULT_MAX_BATCH`); the CPU path's candidate blocks hold
/// fewer.
const IN_FLIGHT: usize = 1024;

/// An estimate of the bytes one forward of `batch` candidates holds at its peak: for every
/// candidate the inputs (`T` patches of `S×S`, actions, poses, futures), the context (encoder
/// output, decoder memory and every decoder layer's cross-attention keys and values) and the
/// outputs; and the activations of the candidates in flight (at most [`IN_FLIGHT`]: the
/// encoder's over `P + T` tokens — activations, Q/K/V, attention output, feed-forward — and
/// the decoder's over `P`), all f32. Both backends hold about that: the CPU path runs its
/// activations in candidate blocks, the GPU path in slices of its maximum batch. (Bundled
/// model, batch 20 000, AMD EPYC (avx2 avx512_bf16 avx512f): 314 MB peak resident for `bench`,
/// 18 MB of it at batch 1; this estimate 365 MB; the former one, every candidate's
/// activations at once, 1.18 GB.)
pub fn forward_bytes(cfg: &ModelConfig, batch: usize) -> u64 {
    let (d, ff, l) = (cfg.d_model, cfg.dim_feedforward, cfg.decoder_layers);
    let (t, p, s) = (cfg.history_len, cfg.pred_len, cfg.patch_size);
    let per_token = 6 * d + ff;
    let held = [t * s * s + 8 * t + 8 * p, 2 * p * d, 2 * l * p * d, 8 * p]
        .iter()
        .fold(0usize, |acc, &x| acc.saturating_add(x));
    let working = ((p + t) * per_token).saturating_add(p * per_token);
    product(&[batch, held, 4]).saturating_add(product(&[batch.min(IN_FLIGHT), working, 4]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_binary_suffixes() {
        assert_eq!(parse_size("1024"), Some(1024));
        assert_eq!(parse_size("512M"), Some(512 << 20));
        assert_eq!(parse_size(" 16g "), Some(16 << 30));
        assert_eq!(parse_size("1T"), Some(1 << 40));
        for bad in ["", "G", "-1", "1.5G", "lots", "99999999999T"] {
            assert_eq!(parse_size(bad), None, "{bad}");
        }
    }

    #[test]
    fn check_names_the_parameter_and_the_bytes() {
        check("samples", "the buffers", 1 << 20).unwrap();
        let e = check("samples", "the buffers", u64::MAX)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("samples") && e.contains(&u64::MAX.to_string()) && e.contains("budget"),
            "{e}"
        );
    }

    #[test]
    fn forward_estimate_grows_with_the_batch_and_saturates() {
        let cfg = crate::model::Preset::Paper.config();
        let one = forward_bytes(&cfg, 1);
        assert!(one > 100_000 && one < 10_000_000, "{one}");
        // Up to the candidates in flight, linear in the batch ...
        assert_eq!(forward_bytes(&cfg, 1000), 1000 * one);
        // ... then only the per-candidate part grows: the working set is capped.
        let (a, b) = (
            forward_bytes(&cfg, 2 * IN_FLIGHT),
            forward_bytes(&cfg, 4 * IN_FLIGHT),
        );
        let held = b - a; // 2·IN_FLIGHT candidates' held bytes
        assert!(held > 0 && held < (2 * IN_FLIGHT) as u64 * one, "{held}");
        assert_eq!(forward_bytes(&cfg, usize::MAX), u64::MAX);
    }
}
