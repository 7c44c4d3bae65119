//! The binary runs anywhere: a copy of it in a fresh folder outside the checkout, run from
//! another folder outside it with an environment holding no `CARGO_*` variable, passes `plan`,
//! `eval --trials 1` and `collect --minutes 1` on their defaults (the bundled model, the
//! built-in world, the compiled-in training maps), as after `cargo install` with the checkout
//! moved away. Kept small: a few cycles, one trial per controller, one simulated minute.
#![cfg(feature = "cli")]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;

use common::{BIN, TempDir};

/// Held while a test writes its copy of the binary and while one starts a process: a child
/// forked while another thread's copy is still open for writing holds that file open until it
/// execs, and executing the copy then fails with "Text file busy" (ETXTBSY), which a loaded
/// machine (CI's two cores) hits now and then.
static FORK_LOCK: Mutex<()> = Mutex::new(());

/// A copy of the binary in `<tmp>/bin/` and an empty working folder `<tmp>/work/`.
struct Installed {
    /// Held for its drop (removing both folders).
    _dir: TempDir,
    exe: PathBuf,
    work: PathBuf,
}

impl Installed {
    fn new(label: &str) -> Installed {
        let dir = TempDir::new(&format!("installed_binary-{label}"));
        let checkout = Path::new(env!("CARGO_MANIFEST_DIR"));
        assert!(
            !dir.starts_with(checkout) && !checkout.starts_with(dir.path()),
            "{} must lie outside the checkout {}",
            dir.display(),
            checkout.display()
        );
        let (bin, work) = (dir.join("bin"), dir.join("work"));
        std::fs::create_dir(&bin).unwrap();
        std::fs::create_dir(&work).unwrap();
        let exe = bin.join("vertiformer");
        {
            let _forks = FORK_LOCK.lock().unwrap_or_else(|e| e.into_inner());
            std::fs::copy(BIN, &exe).unwrap();
        }
        Installed {
            _dir: dir,
            exe,
            work,
        }
    }

    /// Runs the copy with `args` in the working folder, with only `HOME` (the working folder)
    /// and `PATH` set; asserts it succeeds and that its output names no path of the checkout.
    /// Returns its stdout.
    fn run(&self, args: &[&str]) -> String {
        let child = {
            let _forks = FORK_LOCK.lock().unwrap_or_else(|e| e.into_inner());
            Command::new(&self.exe)
                .args(args)
                .current_dir(&self.work)
                .env_clear()
                .env("HOME", &self.work)
                .env("PATH", "/usr/bin:/bin")
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        };
        let out = child.wait_with_output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{args:?} failed:\n{stdout}\n{stderr}");
        let checkout = env!("CARGO_MANIFEST_DIR");
        assert!(
            !stdout.contains(checkout) && !stderr.contains(checkout),
            "{args:?} names the checkout:\n{stdout}\n{stderr}"
        );
        stdout
    }

    /// The files of `sub` in the working folder, sorted; asserts none of them names the
    /// checkout (as `collect`'s metadata did when its default maps were a path of the build).
    fn files(&self, sub: &str) -> Vec<String> {
        let checkout = env!("CARGO_MANIFEST_DIR").as_bytes();
        let mut names = Vec::new();
        for e in std::fs::read_dir(self.work.join(sub)).unwrap() {
            let path = e.unwrap().path();
            if path.is_file() {
                let bytes = std::fs::read(&path).unwrap();
                assert!(
                    !bytes.windows(checkout.len()).any(|w| w == checkout),
                    "{} names the checkout",
                    path.display()
                );
            }
            names.push(path.file_name().unwrap().to_string_lossy().into_owned());
        }
        names.sort();
        names
    }
}

#[test]
fn plan_runs_from_anywhere() {
    let i = Installed::new("plan");
    let stdout = i.run(&[
        "plan",
        "--backend",
        "cpu",
        "--samples",
        "32",
        "--cycles",
        "2",
        "--json",
    ]);
    assert_eq!(stdout.lines().count(), 2, "{stdout}");
    for line in stdout.lines() {
        let _: serde_json::Value = serde_json::from_str(line).unwrap();
    }
    let files = i.files(".");
    assert!(files.iter().any(|f| f == "plan.png"), "{files:?}");
}

#[test]
fn eval_runs_from_anywhere() {
    let i = Installed::new("eval");
    // A cheap controller, then a model controller at few samples, on the built-in world.
    for (controller, out) in [("pursuit", "pursuit"), ("fkd", "fkd")] {
        let stdout = i.run(&[
            "eval",
            "--trials",
            "1",
            "--terrain",
            "world7",
            "--controllers",
            controller,
            "--samples",
            "32",
            "--backend",
            "cpu",
            "--time-limit",
            "3",
            "--json",
            "--out",
            out,
        ]);
        assert_eq!(
            stdout.lines().count(),
            2,
            "a trial and the summary: {stdout}"
        );
        let files = i.files(out);
        for want in [
            "summary.json".to_string(),
            "summary.md".to_string(),
            format!("world7-0-{controller}.png"),
        ] {
            assert!(files.contains(&want), "{want} not in {files:?}");
        }
    }
}

#[test]
fn collect_runs_from_anywhere() {
    let i = Installed::new("collect");
    let stdout = i.run(&["collect", "--minutes", "1", "--out", "data"]);
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert!(
        report["report"]["simulated_s"].as_f64().unwrap() >= 60.0,
        "{report}"
    );
    let files = i.files("data");
    for want in ["report.json", "shard-00000.safetensors", "stats.json"] {
        assert!(files.iter().any(|f| f == want), "{want} not in {files:?}");
    }
}
