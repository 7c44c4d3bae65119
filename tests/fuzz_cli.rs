//! Seeded fuzzing of the command line: argument vectors over every subcommand, each a cheap
//! run that works with one to three options replaced by hostile values (NaN, infinities,
//! values that overflow, negative counts, empty strings, missing files, directories, devices,
//! FIFOs, an input given as the output). The oracle, per run: no panic, no signal, no hang (a
//! 60 s limit, where every generated run is cheap or refused), no non-finite number in the
//! output of a run that exits 0, and no input changed (the files are hashed before and after,
//! the FIFO is still a FIFO). 500 cases in CI; `VERTIFORMER_FUZZ_SEED` and
//! `VERTIFORMER_FUZZ_CASES` widen a run by hand.
#![cfg(all(feature = "cli", unix))]

mod common;

use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use common::{BIN, TempDir, fixture};
use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// What an option takes, and so which hostile values it is given.
#[derive(Clone, Copy)]
enum Kind {
    /// A float.
    Float,
    /// A count or size (valid large values are refused or cheap for these options).
    Count,
    /// A seed (any u64 is valid).
    Seed,
    /// A file the run reads.
    Input,
    /// A file or folder the run writes.
    Output,
    /// A `--terrain` entry.
    Terrain,
    /// A name of a library enum.
    Name,
}

/// The files a run may be pointed at, made once per test.
struct Files {
    dir: TempDir,
    weights: PathBuf,
    inputs: PathBuf,
    data: PathBuf,
    text: PathBuf,
    empty: PathBuf,
    fifo: PathBuf,
}

impl Files {
    fn new() -> Files {
        let dir = TempDir::new("fuzz_cli");
        let weights = dir.join("weights.safetensors");
        std::fs::copy(fixture("official_small_weights.safetensors"), &weights).unwrap();
        let inputs = dir.join("inputs.safetensors");
        common::write_golden_inputs(&inputs);
        let data = dir.join("data");
        let made = Command::new(BIN)
            // Cut as the bundled model's patches were, so that `accuracy` reads them.
            .args([
                "collect",
                "--terrain",
                "rocks",
                "--minutes",
                "0.3",
                "--patch",
                "centred",
            ])
            .arg("--out")
            .arg(&data)
            .output()
            .unwrap();
        assert!(
            made.status.success(),
            "{}",
            String::from_utf8_lossy(&made.stderr)
        );
        let text = dir.join("notes.txt");
        std::fs::write(&text, "not a model\n").unwrap();
        let empty = dir.join("empty.npy");
        std::fs::write(&empty, b"").unwrap();
        let fifo = dir.join("fifo");
        assert!(
            Command::new("mkfifo")
                .arg(&fifo)
                .status()
                .unwrap()
                .success()
        );
        Files {
            dir,
            weights,
            inputs,
            data,
            text,
            empty,
            fifo,
        }
    }

    /// Every input file, to hash before and after a run.
    fn inputs(&self) -> Vec<&Path> {
        vec![&self.weights, &self.inputs, &self.text, &self.empty]
    }

    /// A hash of every input file and every file of the dataset.
    fn fingerprint(&self) -> u64 {
        let mut h = DefaultHasher::new();
        for p in self.inputs() {
            std::fs::read(p).unwrap().hash(&mut h);
        }
        let mut shards: Vec<_> = std::fs::read_dir(&self.data)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        shards.sort();
        for p in shards {
            std::fs::read(&p).unwrap().hash(&mut h);
        }
        h.finish()
    }

    fn hostile(&self, rng: &mut ChaCha8Rng, kind: Kind, case: usize, own: &[&Path]) -> String {
        let path = |p: &Path| p.display().to_string();
        let s = |v: &[&str], rng: &mut ChaCha8Rng| v.choose(rng).unwrap().to_string();
        let own = own.to_vec();
        match kind {
            Kind::Float => s(
                &[
                    "nan", "NaN", "inf", "-inf", "1e39", "1e30", "-1e30", "0", "-0", "-1", "1e-45",
                    "", "x", "1,2", "0x10", "3.4e38",
                ],
                rng,
            ),
            Kind::Count => s(
                &[
                    "-1",
                    "0",
                    "18446744073709551616",
                    "18446744073709551615",
                    "4294967296",
                    "1e3",
                    "",
                    "x",
                    " 3",
                    "99999999999",
                ],
                rng,
            ),
            Kind::Seed => s(
                &[
                    "-1",
                    "18446744073709551616",
                    "x",
                    "",
                    "18446744073709551615",
                ],
                rng,
            ),
            Kind::Input => match rng.random_range(0..7) {
                0 => path(&self.dir.join("missing.safetensors")),
                1 => path(&self.dir),
                2 => "/dev/zero".into(),
                3 => path(&self.fifo),
                4 => path(&self.empty),
                5 => path(&self.text),
                _ => path(&self.inputs),
            },
            // An output may replace a regular file that is not one of its run's inputs, so
            // the shared inputs are offered only to the runs that read them (`own`).
            Kind::Output => match rng.random_range(0..5) {
                0 | 1 if !own.is_empty() => path(own.choose(rng).unwrap()),
                2 => path(&self.fifo),
                3 => path(&self.dir),
                4 => path(&self.dir.join("no/such/dir/out")),
                _ => path(&self.dir.join(format!("out-{case}"))),
            },
            Kind::Terrain => {
                let v = [
                    "rocks:-1".to_string(),
                    "rocks:x".into(),
                    "world999".into(),
                    "missing.npy".into(),
                    path(&self.text),
                    path(&self.empty),
                    path(&self.fifo),
                    "".into(),
                    "rocks:1,rocks:1".into(),
                    format!("maps:{}", self.dir.display()),
                    "/dev/zero".into(),
                ];
                v.choose(rng).unwrap().clone()
            }
            Kind::Name => s(&["", "FKD", "x", "gpu", "all", "auto", "nan"], rng),
        }
    }
}

/// A cheap run of `command` that works, and its options with their kinds.
fn base(command: &str, f: &Files, case: usize) -> (Vec<String>, Vec<(&'static str, Kind)>) {
    let out = |name: &str| f.dir.join(format!("{name}-{case}")).display().to_string();
    let w = f.weights.display().to_string();
    let v = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    match command {
        "plan" => (
            [
                v(&[
                    "plan",
                    "--backend",
                    "cpu",
                    "--samples",
                    "16",
                    "--cycles",
                    "1",
                ]),
                v(&["--weights", &w, "--out", &out("plan.png")]),
            ]
            .concat(),
            vec![
                ("--samples", Kind::Count),
                ("--horizon", Kind::Count),
                ("--cycles", Kind::Count),
                ("--width", Kind::Count),
                ("--heads", Kind::Count),
                ("--seed", Kind::Seed),
                ("--scale", Kind::Float),
                ("--resolution", Kind::Float),
                ("--lambda", Kind::Float),
                ("--min-speed", Kind::Float),
                ("--rock-height", Kind::Float),
                ("--goal-tolerance", Kind::Float),
                ("--max-step", Kind::Float),
                ("--max-slope", Kind::Float),
                ("--start", Kind::Float),
                ("--goal", Kind::Float),
                ("--pose-scale", Kind::Float),
                ("--terrain", Kind::Terrain),
                ("--weights", Kind::Input),
                ("--out", Kind::Output),
                ("--mode", Kind::Name),
                ("--backend", Kind::Name),
                ("--residency", Kind::Name),
                ("--dynamics", Kind::Name),
            ],
        ),
        "eval" => (
            [
                v(&["eval", "--terrain", "world7", "--controllers", "pursuit"]),
                v(&[
                    "--trials",
                    "1",
                    "--time-limit",
                    "2",
                    "--samples",
                    "16",
                    "--json",
                ]),
            ]
            .concat(),
            vec![
                ("--trials", Kind::Count),
                ("--samples", Kind::Count),
                ("--seed", Kind::Seed),
                ("--scale", Kind::Float),
                ("--rock-height", Kind::Float),
                ("--time-limit", Kind::Float),
                ("--lambda", Kind::Float),
                ("--min-speed", Kind::Float),
                ("--terrain", Kind::Terrain),
                ("--controllers", Kind::Name),
                ("--backend", Kind::Name),
                ("--shard", Kind::Float),
                ("--merge", Kind::Input),
                ("--out", Kind::Output),
            ],
        ),
        "collect" => (
            v(&[
                "collect",
                "--terrain",
                "rocks",
                "--minutes",
                "0.05",
                "--out",
                &out("data"),
            ]),
            vec![
                ("--minutes", Kind::Float),
                ("--patch-size", Kind::Count),
                // Floats where a preset or LENGTH,WIDTH,OFFSET goes: `1,2`, `nan`, `x`, ...
                ("--patch", Kind::Float),
                ("--seed", Kind::Seed),
                ("--terrain", Kind::Terrain),
                ("--out", Kind::Output),
            ],
        ),
        "infer" => (
            [
                v(&["infer", "--backend", "cpu", "--weights", &w, "--inputs"]),
                vec![f.inputs.display().to_string()],
                v(&["--output", &out("pred.safetensors")]),
            ]
            .concat(),
            vec![
                ("--weights", Kind::Input),
                ("--inputs", Kind::Input),
                ("--output", Kind::Output),
                ("--task", Kind::Name),
                ("--backend", Kind::Name),
                ("--heads", Kind::Count),
            ],
        ),
        "init" => (
            v(&[
                "init",
                "--preset",
                "small",
                "--output",
                &out("init.safetensors"),
            ]),
            vec![
                ("--preset", Kind::Name),
                ("--seed", Kind::Seed),
                ("--output", Kind::Output),
            ],
        ),
        "bench" => (
            v(&[
                "bench",
                "--backend",
                "cpu",
                "--batch",
                "4",
                "--iters",
                "1",
                "--warmup",
                "0",
                "--weights",
                &w,
            ]),
            vec![
                ("--batch", Kind::Count),
                ("--heads", Kind::Count),
                ("--seed", Kind::Seed),
                ("--task", Kind::Name),
                ("--backend", Kind::Name),
                ("--weights", Kind::Input),
            ],
        ),
        "accuracy" => (
            [
                v(&["accuracy", "--backend", "cpu", "--data"]),
                vec![f.data.display().to_string()],
            ]
            .concat(),
            vec![
                ("--data", Kind::Input),
                ("--weights", Kind::Input),
                ("--backend", Kind::Name),
            ],
        ),
        _ => (
            v(&["info", "--weights", &w]),
            vec![
                ("--weights", Kind::Input),
                ("--heads", Kind::Count),
                ("--backend", Kind::Name),
            ],
        ),
    }
}

/// Sets `option` to `value` in `argv`: replaces its value where it is given, else appends it.
fn set(argv: &mut Vec<String>, option: &str, value: String) {
    match argv.iter().position(|a| a == option) {
        Some(i) if i + 1 < argv.len() && !argv[i + 1].starts_with("--") => argv[i + 1] = value,
        _ => {
            argv.push(option.to_string());
            argv.push(value);
        }
    }
}

/// Runs `argv` with a limit: whether it succeeded, or the failure the oracle finds.
fn check(argv: &[String], f: &Files) -> Result<bool, String> {
    let before = f.fingerprint();
    let code = run(argv, f)?;
    if f.fingerprint() != before {
        return Err("an input changed".into());
    }
    if !std::fs::symlink_metadata(&f.fifo).is_ok_and(|m| {
        use std::os::unix::fs::FileTypeExt;
        m.file_type().is_fifo()
    }) {
        return Err("the FIFO was replaced".into());
    }
    Ok(code == 0)
}

/// Runs `argv` with a 60 s limit; its exit code, or what was wrong with how it ended.
fn run(argv: &[String], f: &Files) -> Result<i32, String> {
    let mut child = Command::new(BIN)
        .args(argv)
        .current_dir(f.dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            return Err("hung: killed after 60 s".into());
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let out = child.wait_with_output().unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    let Some(code) = status.code() else {
        return Err(format!("killed by a signal: {status:?}\n{stderr}"));
    };
    if code == 101 || stderr.contains("panicked") {
        return Err(format!("panicked:\n{stderr}"));
    }
    if code == 0 {
        let non_finite = stdout
            .split(|c: char| !c.is_ascii_alphanumeric())
            .any(|w| matches!(w, "NaN" | "nan" | "inf" | "Infinity"));
        if non_finite {
            return Err(format!("exit 0 with a non-finite number:\n{stdout}"));
        }
    } else if stderr.trim().is_empty() {
        return Err(format!("exit {code} without a message"));
    }
    Ok(code)
}

#[test]
fn hostile_command_lines_never_panic_hang_or_change_an_input() {
    let seed = env_or("VERTIFORMER_FUZZ_SEED", 0x0c11_f022);
    let cases = env_or("VERTIFORMER_FUZZ_CASES", 500) as usize;
    let f = Files::new();
    let commands = [
        "plan", "eval", "collect", "infer", "init", "bench", "accuracy", "info",
    ];
    // Each base run works as it is: a refusal in the fuzzed runs is the hostile value's.
    for command in commands {
        let (argv, _) = base(command, &f, usize::MAX);
        assert_eq!(check(&argv, &f), Ok(true), "{argv:?}");
    }
    let argvs: Vec<Vec<String>> = (0..cases)
        .map(|case| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(case as u64);
            let command = commands.choose(&mut rng).unwrap();
            let (mut argv, options) = base(command, &f, case);
            for _ in 0..rng.random_range(1..=3) {
                let (option, kind) = *options.choose(&mut rng).unwrap();
                // The shared files this run reads (its base's): an output may replace any
                // other regular file.
                let own: Vec<&Path> = match *command {
                    "infer" => vec![&f.weights, &f.inputs],
                    "plan" => vec![&f.weights],
                    _ => Vec::new(),
                };
                let value = f.hostile(&mut rng, kind, case, &own);
                set(&mut argv, option, value);
            }
            argv
        })
        .collect();
    let (next, succeeded) = (AtomicUsize::new(0), AtomicUsize::new(0));
    let failures: Vec<String> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..2)
            .map(|_| {
                s.spawn(|| {
                    let mut found = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(argv) = argvs.get(i) else { break };
                        match check(argv, &f) {
                            Ok(true) => drop(succeeded.fetch_add(1, Ordering::Relaxed)),
                            Ok(false) => {}
                            Err(why) => found.push(format!("case {i}: {argv:?}: {why}")),
                        }
                    }
                    found
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().unwrap())
            .collect()
    });
    println!(
        "{} of {cases} runs succeeded, the rest were refused",
        succeeded.into_inner()
    );
    assert!(
        failures.is_empty(),
        "{} of {cases} runs failed the oracle (seed {seed:#x}):\n{}",
        failures.len(),
        failures.join("\n")
    );
}
