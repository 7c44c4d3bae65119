//! The rule for outputs, from the command line: an output never replaces a device, a FIFO or
//! a link to one (`init --output`, `infer --output`, `plan --out`), never one of the run's inputs
//! (`eval --merge` into its own `--out`, `collect` into its `maps:` folder or over an old
//! dataset), and is checked before any work (a missing folder fails at once); and what
//! `eval` counts: a terrain or controller listed twice is an error, `--merge` refuses trials
//! whose numbers no trial can have, skips blank lines and reads many trials in linear time.
#![cfg(feature = "cli")]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Instant;

use common::{TempDir, bin, fails, fixture};

/// Runs `cmd`, which must succeed.
fn succeeds(cmd: &mut Command) -> Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Special files in `d` an output must not replace: a FIFO, a link to it, and (where this
/// process may make one) a character device with /dev/null's numbers.
fn special_files(d: &Path) -> Vec<(PathBuf, &'static str)> {
    let fifo = d.join("fifo");
    let made = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success(), "mkfifo");
    let link = d.join("link-to-fifo");
    std::os::unix::fs::symlink(&fifo, &link).unwrap();
    let mut files = vec![(fifo, "a pipe"), (link, "a pipe")];
    let null = d.join("null");
    let mknod = Command::new("mknod")
        .arg(&null)
        .args(["c", "1", "3"])
        .output();
    if mknod.is_ok_and(|o| o.status.success()) {
        files.push((null, "a character device"));
    } else {
        eprintln!("mknod not permitted here: the character-device case is left out");
    }
    files
}

/// What a special file is now (it must still be what it was).
fn file_type(p: &Path) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    let t = std::fs::metadata(p).unwrap().file_type();
    if t.is_fifo() {
        "a pipe"
    } else if t.is_char_device() {
        "a character device"
    } else {
        "something else"
    }
}

#[test]
fn outputs_never_replace_devices_fifos_or_links_to_them() {
    let d = TempDir::new("bad_cli_outputs-special");
    let inputs = d.join("inputs.safetensors");
    common::write_golden_inputs(&inputs);
    let weights = fixture("official_small_weights.safetensors");
    for (path, kind) in special_files(&d) {
        let mut init = bin();
        init.args(["init", "--preset", "small", "--output"])
            .arg(&path);
        let mut infer = bin();
        infer
            .args(["infer", "--backend", "cpu", "--weights"])
            .arg(&weights)
            .arg("--inputs")
            .arg(&inputs)
            .arg("--output")
            .arg(&path);
        let mut plan = bin();
        plan.args([
            "plan",
            "--backend",
            "cpu",
            "--samples",
            "8",
            "--cycles",
            "1",
        ])
        .arg("--out")
        .arg(&path);
        for (name, cmd, option) in [
            ("init", &mut init, "--output"),
            ("infer", &mut infer, "--output"),
            ("plan", &mut plan, "--out"),
        ] {
            let e = fails(cmd);
            assert!(
                e.contains(option) && e.contains(kind),
                "{name} {path:?}: {e}"
            );
            assert_eq!(file_type(&path), kind, "{name} replaced {path:?}");
        }
    }
}

#[test]
fn an_output_in_a_missing_folder_fails_before_any_work() {
    let d = TempDir::new("bad_cli_outputs-missing");
    let out = d.join("no/such/dir/p.png");
    // K = 1000 over 180 cycles would take minutes: `fails` allows 20 s.
    let e = fails(bin().args(["plan", "--backend", "cpu", "--out"]).arg(&out));
    assert!(e.contains("--out") && e.contains("does not exist"), "{e}");
}

/// One `eval --json` trial line on world7 with pursuit (cheap), as `--merge` reads it.
fn one_trial(d: &Path) -> String {
    let out = succeeds(bin().current_dir(d).args([
        "eval",
        "--terrain",
        "world7",
        "--controllers",
        "pursuit",
        "--trials",
        "1",
        "--json",
    ]));
    let stdout = String::from_utf8(out.stdout).unwrap();
    stdout.lines().next().unwrap().to_string()
}

#[test]
fn merge_never_writes_over_its_own_inputs() {
    let d = TempDir::new("bad_cli_outputs-merge_self");
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    let line = one_trial(&d);
    for name in ["summary.json", "summary.md"] {
        let input = out.join(name);
        std::fs::write(&input, format!("{line}\n")).unwrap();
        let link = d.join(format!("link-{name}"));
        std::os::unix::fs::symlink(&input, &link).unwrap();
        for given in [&input, &link] {
            let e = fails(
                bin()
                    .args(["eval", "--merge"])
                    .arg(given)
                    .arg("--out")
                    .arg(&out),
            );
            assert!(e.contains("--out") && e.contains("--merge"), "{e}");
            assert_eq!(
                std::fs::read_to_string(&input).unwrap(),
                format!("{line}\n")
            );
        }
        std::fs::remove_file(&input).unwrap();
    }
}

#[test]
fn merge_refuses_numbers_no_trial_has_and_skips_blank_lines() {
    let d = TempDir::new("bad_cli_outputs-merge_values");
    let line = one_trial(&d);
    let trial: serde_json::Value = serde_json::from_str(&line).unwrap();
    let with = |field: &str, v: serde_json::Value| {
        let mut t = trial.clone();
        t[field] = v;
        t.to_string()
    };
    let success = trial["success"].as_bool().unwrap();
    let cases = [
        (with("time", serde_json::json!(3e38)), "time"),
        (with("time", serde_json::json!(-1.0)), "time"),
        (with("roll_mean", serde_json::json!(1e39)), "roll_mean"),
        (with("pitch_max", serde_json::json!(-0.1)), "pitch_max"),
        (with("success", serde_json::json!(!success)), "success"),
        (with("terrain", serde_json::json!("")), "terrain"),
    ];
    for (i, (bad, field)) in cases.iter().enumerate() {
        let f = d.join(format!("bad-{i}.jsonl"));
        std::fs::write(&f, format!("{bad}\n")).unwrap();
        let e = fails(bin().args(["eval", "--merge"]).arg(&f));
        assert!(
            e.contains(&format!("bad-{i}.jsonl:1")) && e.contains(field),
            "{field}: {e}"
        );
    }
    // Not UTF-8.
    let f = d.join("latin1.jsonl");
    let mut bytes = line.clone().into_bytes();
    bytes.extend(b"\n\xff\xfe\n");
    std::fs::write(&f, bytes).unwrap();
    let e = fails(bin().args(["eval", "--merge"]).arg(&f));
    assert!(e.contains("latin1.jsonl") && e.contains("UTF-8"), "{e}");
    // Blank lines (as `cat` of files with trailing newlines leaves) are skipped.
    let f = d.join("blank.jsonl");
    std::fs::write(&f, format!("\n{line}\n\n  \n")).unwrap();
    let out = succeeds(bin().args(["eval", "--json", "--merge"]).arg(&f));
    assert_eq!(String::from_utf8(out.stdout).unwrap().lines().count(), 1);
}

#[test]
fn merge_reads_many_trials_in_linear_time() {
    // 60 000 distinct trials (pairs of one terrain): the old pairwise check took 8.5 s.
    let d = TempDir::new("bad_cli_outputs-merge_many");
    let trial: serde_json::Value = serde_json::from_str(&one_trial(&d)).unwrap();
    let mut text = String::new();
    for pair in 0..60_000 {
        let mut t = trial.clone();
        t["pair"] = serde_json::json!(pair);
        text.push_str(&t.to_string());
        text.push('\n');
    }
    let f = d.join("many.jsonl");
    std::fs::write(&f, text).unwrap();
    let t0 = Instant::now();
    let out = succeeds(bin().args(["eval", "--json", "--merge"]).arg(&f));
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8(out.stdout).unwrap().trim()).unwrap();
    assert_eq!(summary["summary"][0]["trials"], 60_000);
    assert!(t0.elapsed().as_secs() < 5, "{:?}", t0.elapsed());
}

#[test]
fn a_terrain_or_controller_listed_twice_is_an_error() {
    for (option, value) in [
        ("--terrain", "rocks:1,rocks:1"),
        ("--controllers", "pursuit,pursuit"),
    ] {
        let e = fails(bin().args([
            "eval",
            "--trials",
            "1",
            "--controllers",
            "pursuit",
            "--terrain",
            "world7",
            option,
            value,
        ]));
        assert!(e.contains(option) && e.contains("listed twice"), "{e}");
    }
    // Repeating the option lists the value twice too.
    let e = fails(bin().args([
        "eval",
        "--controllers",
        "pursuit",
        "--terrain",
        "rocks:1",
        "--terrain",
        "rocks:1",
    ]));
    assert!(e.contains("--terrain") && e.contains("rocks:1"), "{e}");
}

#[test]
fn collect_never_writes_into_its_maps_or_over_an_old_dataset() {
    let d = TempDir::new("bad_cli_outputs-collect");
    let maps = d.join("maps");
    std::fs::create_dir(&maps).unwrap();
    std::fs::copy(
        common::repo("terrain/verti_bench_maps/1.bmp"),
        maps.join("1.bmp"),
    )
    .unwrap();
    let spec = format!("maps:{}", maps.display());
    let e = fails(
        bin()
            .args(["collect", "--minutes", "0.1", "--terrain", &spec, "--out"])
            .arg(&maps),
    );
    assert!(e.contains("--out") && e.contains("maps:"), "{e}");
    assert_eq!(std::fs::read_dir(&maps).unwrap().count(), 1);
    // A folder with only a report.json of an earlier run counts as a dataset, and the refusal
    // comes before the work (`fails` allows 20 s; 60 simulated minutes take far longer).
    let old = d.join("old");
    std::fs::create_dir(&old).unwrap();
    std::fs::write(old.join("report.json"), b"{}").unwrap();
    let e = fails(
        bin()
            .args(["collect", "--minutes", "60", "--terrain", "rocks", "--out"])
            .arg(&old),
    );
    assert!(
        e.contains("already holds a dataset") && e.contains("report.json"),
        "{e}"
    );
    assert_eq!(std::fs::read(old.join("report.json")).unwrap(), b"{}");
}
