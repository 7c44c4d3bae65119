//! Seeded mutation fuzzing of the checkpoint and input parsers, bounded so that it runs in CI:
//! mutated headers, offsets, shapes, dtypes, names and lengths never panic, and whatever still
//! loads is the file's own model (same structure and values), never a silently different one.
//! `VERTIFORMER_FUZZ_SEED` and `VERTIFORMER_FUZZ_CASES` widen a run by hand.

mod common;

use std::panic::{AssertUnwindSafe, catch_unwind};

use common::fixture;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Map, Value, json};
use vertiformer::model::tensors::{self, Tensor};
use vertiformer::model::weights::LoadOptions;
use vertiformer::model::{InputSet, TensorFile, Weights};

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A file as its header object and data section.
#[derive(Clone)]
struct Parts {
    header: Map<String, Value>,
    data: Vec<u8>,
}

impl Parts {
    fn of(bytes: &[u8]) -> Parts {
        let (header, data) = common::header_parts(bytes);
        Parts { header, data }
    }

    fn bytes(&self) -> Vec<u8> {
        common::header_join(&self.header, &self.data)
    }

    fn names(&self) -> Vec<String> {
        self.header
            .keys()
            .filter(|k| *k != "__metadata__")
            .cloned()
            .collect()
    }
}

/// One random mutation of a file: its bytes, what was done (for the failure message) and the
/// tensor it dropped cleanly, if it did (a smaller but well-formed file).
struct Mutant {
    bytes: Vec<u8>,
    what: String,
    dropped: Option<String>,
}

fn mutate(rng: &mut ChaCha8Rng, original: &[u8]) -> Mutant {
    let (bytes, what) = mutate_bytes(rng, original);
    let dropped = what
        .strip_suffix("` dropped")
        .and_then(|w| w.strip_prefix('`'))
        .map(str::to_string);
    Mutant {
        bytes,
        what,
        dropped,
    }
}

fn mutate_bytes(rng: &mut ChaCha8Rng, original: &[u8]) -> (Vec<u8>, String) {
    let parts = Parts::of(original);
    let names = parts.names();
    let name = names[rng.random_range(0..names.len())].clone();
    let mut p = parts.clone();
    let what = match rng.random_range(0..10) {
        0 => {
            // A random byte of the header (names, numbers, metadata, syntax).
            let mut bytes = original.to_vec();
            let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
            let i = 8 + rng.random_range(0..n);
            let v = rng.random::<u8>();
            bytes[i] = v;
            return (bytes, format!("header byte {i} set to {v:#04x}"));
        }
        1 => {
            let shape = p.header[&name]["shape"].as_array().unwrap().clone();
            let mut shape: Vec<u64> = shape.iter().map(|d| d.as_u64().unwrap()).collect();
            match rng.random_range(0..4) {
                0 if !shape.is_empty() => {
                    let i = rng.random_range(0..shape.len());
                    shape[i] = shape[i].saturating_add_signed(rng.random_range(-2i64..=2));
                }
                1 => shape.reverse(),
                2 => shape.push(1),
                _ => {
                    shape.pop();
                }
            }
            p.header[&name]["shape"] = json!(shape);
            format!("shape of `{name}` set to {shape:?}")
        }
        2 => {
            let dtypes = ["F16", "BF16", "F64", "I32", "U8", "F31", "BOOL", "F32"];
            let d = dtypes[rng.random_range(0..dtypes.len())];
            p.header[&name]["dtype"] = json!(d);
            format!("dtype of `{name}` set to {d}")
        }
        3 => {
            let o = p.header[&name]["data_offsets"].as_array().unwrap().clone();
            let (mut s, mut e) = (o[0].as_u64().unwrap(), o[1].as_u64().unwrap());
            let delta = match rng.random_range(0..3) {
                0 => rng.random_range(1..8),
                1 => rng.random_range(8..100_000),
                _ => u64::MAX / 2,
            };
            if rng.random::<bool>() {
                s = s.wrapping_add(delta);
            } else {
                e = e.wrapping_sub(delta.min(e));
            }
            p.header[&name]["data_offsets"] = json!([s, e]);
            format!("data_offsets of `{name}` set to [{s}, {e}]")
        }
        4 => {
            // One character of a name changed.
            let mut chars: Vec<char> = name.chars().collect();
            let i = rng.random_range(0..chars.len());
            chars[i] = ['0', '1', '9', 'x', '.', '_'][rng.random_range(0..6)];
            let new: String = chars.into_iter().collect();
            let v = p.header.remove(&name).unwrap();
            p.header.insert(new.clone(), v);
            format!("`{name}` renamed `{new}`")
        }
        5 => {
            // A tensor dropped cleanly: its bytes go and the others move up.
            let o = p.header[&name]["data_offsets"].as_array().unwrap().clone();
            let (s, e) = (o[0].as_u64().unwrap(), o[1].as_u64().unwrap());
            p.header.remove(&name);
            p.data.drain(s as usize..e as usize);
            for (k, v) in p.header.iter_mut() {
                if k == "__metadata__" {
                    continue;
                }
                let o = v["data_offsets"].as_array().unwrap().clone();
                let (a, b) = (o[0].as_u64().unwrap(), o[1].as_u64().unwrap());
                if a >= e {
                    v["data_offsets"] = json!([a - (e - s), b - (e - s)]);
                }
            }
            format!("`{name}` dropped")
        }
        6 => {
            // Its entry duplicated under another name: an overlap.
            let v = p.header[&name].clone();
            p.header.insert(format!("{name}.copy"), v);
            format!("`{name}` duplicated")
        }
        7 => {
            let mut bytes = original.to_vec();
            let n: u64 = match rng.random_range(0..3) {
                0 => rng.random_range(0..16),
                1 => {
                    u64::from_le_bytes(bytes[..8].try_into().unwrap())
                        ^ (1 << rng.random_range(0..40))
                }
                _ => rng.random(),
            };
            bytes[..8].copy_from_slice(&n.to_le_bytes());
            return (bytes, format!("header length set to {n}"));
        }
        8 => {
            let cut = rng.random_range(0..original.len());
            return (
                original[..cut].to_vec(),
                format!("truncated to {cut} bytes"),
            );
        }
        _ => {
            // Data bytes appended (a padded file) or a tensor's entry emptied.
            if rng.random::<bool>() {
                p.data.extend([0u8; 4]);
                "4 bytes appended".to_string()
            } else {
                p.header[&name] = json!({});
                format!("entry of `{name}` emptied")
            }
        }
    };
    (p.bytes(), what)
}

#[test]
fn mutated_checkpoints_never_panic_nor_load_another_model() {
    let original = std::fs::read(fixture("official_small_weights.safetensors")).unwrap();
    let load = |bytes: Vec<u8>| {
        TensorFile::from_bytes(bytes, "fuzzed")
            .and_then(|f| Weights::from_file(&f, LoadOptions::default()))
    };
    let (want, _) = load(original.clone()).unwrap();
    let seed = env_or("VERTIFORMER_FUZZ_SEED", 0);
    let cases = env_or("VERTIFORMER_FUZZ_CASES", 600);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut loaded, mut refused) = (0, 0);
    for case in 0..cases {
        let Mutant { bytes, what, .. } = mutate(&mut rng, &original);
        let result = catch_unwind(AssertUnwindSafe(|| load(bytes)))
            .unwrap_or_else(|_| panic!("case {case} (seed {seed}): {what}: the loader panicked"));
        let Ok((mut got, report)) = result else {
            refused += 1;
            continue;
        };
        loaded += 1;
        // Metadata is data: a flipped byte may name another head count or other statistics.
        got.config.nhead = want.config.nhead;
        got.stats = want.stats.clone();
        // A computed positional table is the stated, warned exception.
        if report
            .derived
            .iter()
            .any(|d| d.starts_with("encoder.pos.pe"))
        {
            assert!(
                report
                    .warnings()
                    .iter()
                    .any(|w| w.contains("encoder.pos.pe")),
                "case {case}: {what}: table computed without a warning"
            );
            got.encoder.pos = want.encoder.pos.clone();
        }
        assert!(
            got == want,
            "case {case} (seed {seed}): {what}: loaded a model that differs from the file's"
        );
    }
    println!(
        "{cases} mutated checkpoints: {refused} refused with an error, {loaded} loaded the same model"
    );
    assert!(
        refused > cases / 2,
        "most mutations must be refused: {refused} of {cases}"
    );
}

#[test]
fn mutated_input_files_never_panic_nor_change_the_inputs() {
    let golden = TensorFile::read(&fixture("official_small_golden.safetensors")).unwrap();
    let tensors: Vec<(String, Tensor)> = InputSet::NAMES
        .iter()
        .map(|n| (n.to_string(), golden.f32(n).unwrap()))
        .collect();
    let original = tensors::to_bytes(&tensors, None).unwrap();
    let cfg = vertiformer::model::Preset::Small.config();
    let read = |bytes: Vec<u8>| {
        TensorFile::from_bytes(bytes, "fuzzed inputs")
            .and_then(|f| InputSet::from_file(&f))
            .and_then(|s| s.validate(&cfg).map(|_| s))
    };
    let want = read(original.clone()).unwrap();
    let seed = env_or("VERTIFORMER_FUZZ_SEED", 0) + 1;
    let cases = env_or("VERTIFORMER_FUZZ_CASES", 600) / 2;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut refused = 0;
    for case in 0..cases {
        let Mutant {
            bytes,
            what,
            dropped,
        } = mutate(&mut rng, &original);
        let result = catch_unwind(AssertUnwindSafe(|| read(bytes)))
            .unwrap_or_else(|_| panic!("case {case} (seed {seed}): {what}: the reader panicked"));
        match result {
            Err(_) => refused += 1,
            Ok(got) => {
                // A future dropped cleanly is a well-formed file of another task.
                let same = |name: &str, a: &Option<Tensor>, b: &Option<Tensor>| {
                    a == b || (dropped.as_deref() == Some(name) && a.is_none())
                };
                assert!(
                    got.patches == want.patches
                        && got.actions == want.actions
                        && got.poses == want.poses
                        && same("future_actions", &got.future_actions, &want.future_actions)
                        && same("future_poses", &got.future_poses, &want.future_poses),
                    "case {case} (seed {seed}): {what}: accepted inputs that differ from the file's"
                );
            }
        }
    }
    println!("{cases} mutated input files: {refused} refused with an error");
    assert!(
        refused > cases / 2,
        "most mutations must be refused: {refused} of {cases}"
    );
}
