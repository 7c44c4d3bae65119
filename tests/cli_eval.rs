//! `vertiformer eval` end to end on a tiny sweep: one JSON object per trial and a summary, the
//! files of `--out` parse, shards partition the sweep, and bad arguments are clear errors.
#![cfg(feature = "cli")]

mod common;

use std::path::PathBuf;

use common::{TempDir, bin};

/// `vertiformer eval ARGS`, which must succeed: the JSON objects of its stdout, one a line.
fn json_lines(args: &[&str]) -> Vec<serde_json::Value> {
    let out = bin().arg("eval").args(args).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The trials' JSON lines and the summary line of a run.
fn run(extra: &[&str]) -> (Vec<serde_json::Value>, serde_json::Value) {
    let mut args = vec![
        "--terrain",
        "world7",
        "--controllers",
        "pursuit,mppi-kinematic",
    ];
    args.extend([
        "--trials",
        "2",
        "--samples",
        "32",
        "--time-limit",
        "12",
        "--json",
    ]);
    args.extend(extra);
    let mut lines = json_lines(&args);
    let summary = lines.pop().unwrap();
    (lines, summary)
}

#[test]
fn a_tiny_sweep_gives_a_line_per_trial_a_summary_and_its_files() {
    let dir = TempDir::new("cli_eval-tiny");
    let (trials, summary) = run(&["--out", dir.to_str().unwrap()]);
    assert_eq!(trials.len(), 4, "2 pairs × 2 controllers");
    for t in &trials {
        let event = t["event"].as_str().unwrap();
        assert!(
            ["goal", "rollover", "stuck", "off_map", "timeout"].contains(&event),
            "{t}"
        );
        assert_eq!(t["success"], event == "goal");
        assert!(t["time"].as_f64().unwrap() > 0.0 && t["time"].as_f64().unwrap() <= 12.1);
        assert!(t["roll_mean"].as_f64().unwrap() >= 0.0);
    }
    let rows = summary["summary"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for r in rows {
        assert_eq!(r["trials"], 2);
        for field in [
            "controller",
            "success",
            "time_mean",
            "time_sd",
            "roll_mean",
            "pitch_mean",
        ] {
            assert!(r.get(field).is_some(), "{field} in {r}");
        }
    }
    let file: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(file["summary"], summary["summary"]);
    let md = std::fs::read_to_string(dir.join("summary.md")).unwrap();
    assert!(
        md.contains("| pursuit |") && md.contains("| mppi-kinematic |"),
        "{md}"
    );
    assert!(dir.join("world7-0-pursuit.png").exists());
}

#[test]
fn shards_partition_the_sweep() {
    let (all, full) = run(&[]);
    let (a, _) = run(&["--shard", "0/2"]);
    let (b, _) = run(&["--shard", "1/2"]);
    assert_eq!(a.len() + b.len(), all.len());
    let key = |v: &serde_json::Value| format!("{}-{}-{}", v["terrain"], v["pair"], v["controller"]);
    let mut merged: Vec<String> = a.iter().chain(&b).map(key).collect();
    let mut want: Vec<String> = all.iter().map(key).collect();
    merged.sort();
    want.sort();
    assert_eq!(merged, want);

    // --merge reads the shards' lines back and gives the whole sweep's table.
    let dir = TempDir::new("cli_eval-merge");
    let files: Vec<PathBuf> = [(&a, "a.jsonl"), (&b, "b.jsonl")]
        .iter()
        .map(|(lines, name)| {
            let path = dir.join(name);
            let text: Vec<String> = lines.iter().map(|v| v.to_string()).collect();
            std::fs::write(&path, text.join("\n") + "\n").unwrap();
            path
        })
        .collect();
    let list = format!("{},{}", files[0].display(), files[1].display());
    let out = bin()
        .args(["eval", "--json", "--merge", &list])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The files as repeated options: the same table.
    let repeated = bin()
        .args(["eval", "--json", "--merge"])
        .arg(&files[0])
        .arg("--merge")
        .arg(&files[1])
        .output()
        .unwrap();
    assert_eq!(
        String::from_utf8_lossy(&repeated.stdout),
        String::from_utf8_lossy(&out.stdout),
        "{}",
        String::from_utf8_lossy(&repeated.stderr)
    );
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let row = |v: &serde_json::Value, c: &str| {
        v["summary"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["controller"] == c)
            .unwrap()
            .clone()
    };
    for c in ["pursuit", "mppi-kinematic"] {
        let (m, w) = (row(&got, c), row(&full, c));
        assert_eq!(
            (&m["trials"], &m["success"]),
            (&w["trials"], &w["success"]),
            "{c}"
        );
        // The same f32 values summed in another order: a few ulp.
        for f in ["roll_mean", "pitch_mean"] {
            let (x, y) = (m[f].as_f64().unwrap(), w[f].as_f64().unwrap());
            assert!(
                (x - y).abs() <= 1e-6 * y.abs().max(1e-3),
                "{c} {f}: {x} vs {y}"
            );
        }
    }
    // A trial listed twice is refused, naming the file and line.
    let twice = format!("{},{}", files[0].display(), files[0].display());
    let out = bin().args(["eval", "--merge", &twice]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("listed twice"),
        "{stderr}"
    );
}

/// `--terrain` and `--controllers` take a comma list, repeats of the option, or both: the same
/// sweep in the same order.
#[test]
fn list_options_take_commas_or_repeats() {
    let sweep = |lists: &[&str]| {
        let out = bin()
            .args([
                "eval",
                "--trials",
                "1",
                "--time-limit",
                "3",
                "--samples",
                "32",
            ])
            .arg("--json")
            .args(lists)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "{lists:?}: {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        stdout
    };
    let commas = sweep(&[
        "--terrain",
        "world7,rocks:1",
        "--controllers",
        "pursuit,mppi-kinematic",
    ]);
    let repeats = sweep(&[
        "--terrain",
        "world7",
        "--terrain",
        "rocks:1",
        "--controllers",
        "pursuit",
        "--controllers",
        "mppi-kinematic",
    ]);
    let mixed = sweep(&[
        "--terrain",
        "world7",
        "--terrain",
        "rocks:1",
        "--controllers",
        "pursuit,mppi-kinematic",
    ]);
    assert_eq!(
        commas.lines().count(),
        5,
        "2 terrains × 2 controllers: {commas}"
    );
    assert_eq!(repeats, commas);
    assert_eq!(mixed, commas);
}

#[test]
fn bad_arguments_are_clear_errors() {
    for (args, says) in [
        (vec!["--controllers", "mppi"], "pursuit"),
        (vec!["--scale", "0"], "--scale"),
        (vec!["--terrain", "/no/such/world9.json"], "world9.json"),
        (vec!["--shard", "2/2"], "--shard"),
        (vec!["--trials", "0"], "--trials"),
        (vec!["--max-step", "0"], "--max-step"),
        (vec!["--max-slope", "nan"], "--max-slope"),
    ] {
        let out = bin().arg("eval").args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
}

/// A world whose start lies inside a rock face: a 0.5 m ridge between the crawler's axles. The
/// sweep runs and its table lists the pair with the reason.
#[test]
fn a_start_inside_a_rock_face_is_listed_with_its_reason() {
    let dir = TempDir::new("cli_eval-rock-face");
    // 129 × 129 cells of 1 m at full scale (4.03 m at 1/32): ground at gray 0, a ridge of
    // gray 255 (0.5 m scaled) across columns 23 to 25, around the start at x = −40 m (column
    // 24.5), between the wheels' footprints (columns 17 to 21 and 28 to 32).
    let img = image::GrayImage::from_fn(129, 129, |c, _| {
        image::Luma([if (23..=25).contains(&c) { 255 } else { 0 }])
    });
    img.save(dir.join("1.bmp")).unwrap();
    let world = serde_json::json!({
        "world": 1,
        "difficulty": "low",
        "heightmap": "1.bmp",
        "terrain": { "length": 64.5, "width": 64.5, "min_height": 0.0, "max_height": 16.0 },
        "positions": [{ "start": [-40.0, 0.0, 0.0], "goal": [40.0, 0.0, 0.0] }],
    });
    let json = dir.join("world1.json");
    std::fs::write(&json, world.to_string()).unwrap();
    let out = bin()
        .args([
            "eval",
            "--controllers",
            "pursuit",
            "--terrain",
            json.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("| pursuit | 0/0 |"), "{stdout}");
    assert!(
        stdout.contains("could not start")
            && stdout.contains("start: (-1.25, 0) is inside a rock face"),
        "{stdout}"
    );
}

#[test]
fn a_pair_that_cannot_start_is_listed_left_out_of_the_rates_and_the_sweep_goes_on() {
    // At 1/10, world44's first start lies inside a rock face.
    let dir = TempDir::new("cli_eval-invalid");
    let lines = json_lines(&[
        "--terrain",
        "world44",
        "--scale",
        "0.1",
        "--controllers",
        "pursuit",
        "--trials",
        "2",
        "--time-limit",
        "3",
        "--json",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(lines.len(), 3, "two trials and the summary: {lines:?}");
    assert_eq!(lines[0]["event"], "invalid_start", "{}", lines[0]);
    let why = lines[0]["reason"].as_str().unwrap();
    assert!(why.contains("rock face"), "{why}");
    assert_ne!(lines[1]["event"], "invalid_start", "{}", lines[1]);
    assert!(lines[1].get("reason").is_none(), "{}", lines[1]);
    let row = &lines[2]["summary"][0];
    assert_eq!(
        (&row["trials"], &row["invalid"]),
        (&1.into(), &1.into()),
        "{row}"
    );
    let md = std::fs::read_to_string(dir.join("summary.md")).unwrap();
    assert!(md.contains("- world44 pair 0: start:"), "{md}");

    // --merge takes the lines back.
    let file = dir.join("shard.jsonl");
    let text: Vec<String> = lines.iter().map(|v| v.to_string()).collect();
    std::fs::write(&file, text.join("\n")).unwrap();
    let merged = json_lines(&["--json", "--merge", file.to_str().unwrap()]);
    assert_eq!(merged[0]["summary"][0]["invalid"], 1, "{merged:?}");
}

#[test]
fn the_benchmark_families_load_by_name_with_ten_pairs() {
    let lines = json_lines(&[
        "--terrain",
        "cross-slope:20:1,flat",
        "--controllers",
        "pursuit",
        "--trials",
        "10",
        "--time-limit",
        "1",
        "--json",
    ]);
    let of = |id: &str| lines.iter().filter(|v| v["terrain"] == id).count();
    assert_eq!(
        (of("cross-slope:20:1"), of("flat:0")),
        (10, 10),
        "{lines:?}"
    );
    let bad = bin()
        .args(["eval", "--terrain", "ramp:90", "--controllers", "pursuit"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && stderr.contains("ramp:90"),
        "{stderr}"
    );
}
