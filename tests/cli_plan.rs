//! `vertiformer plan` end to end: with no arguments it drives the bundled trained model to the
//! goal of the built-in world and draws it; `--json` gives one parseable object per cycle; every
//! mode runs; bad terrain arguments are clear errors.
#![cfg(feature = "cli")]

mod common;

use std::process::Output;

use common::{TempDir, bin};

fn ok(out: Output) -> (String, String) {
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "failed: {stdout}\n{stderr}");
    (stdout, stderr)
}

#[test]
fn plan_with_no_arguments_reaches_the_goal_and_draws_it() {
    // The defaults but the backend (the CPU path) and --json, to read the cycles back.
    let dir = TempDir::new("cli_plan-default");
    let (stdout, stderr) = ok(bin()
        .args(["plan", "--backend", "cpu", "--json"])
        .current_dir(&dir)
        .output()
        .unwrap());
    assert!(stderr.contains("vertiformer-small"), "{stderr}");
    assert!(stderr.contains("world7"), "{stderr}");
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let last = lines.last().unwrap();
    // 180 cycles (60 s) at most; the crawler needs about 8 s at 0.5 m/s for the 4 m.
    assert_eq!(last["event"], "goal", "{last}");
    assert!(lines.len() <= 60, "{} cycles", lines.len());
    let img = image::open(dir.join("plan.png")).unwrap().to_rgb8();
    assert_eq!(img.width(), 900);
    // The start marker (green) is drawn somewhere.
    assert!(
        img.pixels().any(|p| p.0 == [40, 220, 60]),
        "no start marker"
    );
}

#[test]
fn json_gives_one_object_per_cycle_in_every_mode() {
    let dir = TempDir::new("cli_plan-json");
    for mode in ["fkd", "ikd", "bc"] {
        let out = dir.join(format!("{mode}.png"));
        let (stdout, _) = ok(bin()
            .args([
                "plan",
                "--json",
                "--terrain",
                "rocks:2",
                "--samples",
                "64",
                "--cycles",
                "2",
            ])
            .args(["--mode", mode, "--backend", "cpu"])
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap());
        let lines: Vec<serde_json::Value> = stdout
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
            .collect();
        assert!(!lines.is_empty() && lines.len() <= 2, "{mode}: {stdout}");
        for (i, v) in lines.iter().enumerate() {
            assert_eq!(v["cycle"], i, "{mode}");
            assert_eq!(v["backend"], "cpu");
            assert_eq!(v["mode"], mode);
            assert_eq!(v["control"].as_array().unwrap().len(), 2);
            assert!(v["best_cost"].as_f64().unwrap().is_finite());
            assert!(v["cycle_ms"].as_f64().unwrap() > 0.0);
            // FKD reports where its MPPI cycle's time went, and the phases fit in the cycle.
            if mode == "fkd" {
                let b = &v["breakdown"];
                let phases: f64 = [
                    "sample_ms",
                    "encode_ms",
                    "decode_ms",
                    "patches_ms",
                    "other_ms",
                    "cost_ms",
                    "update_ms",
                ]
                .iter()
                .map(|k| b[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}")))
                .sum();
                assert!(
                    phases > 0.0 && phases <= v["mppi_ms"].as_f64().unwrap() * 1.01,
                    "{v}"
                );
            } else {
                assert!(v["breakdown"].is_null(), "{mode}: {v}");
            }
            // It drives in the simulator by default; the run of 2 cycles ends in an event.
            assert_eq!(v["dynamics"], "sim", "{mode}");
            let last = i + 1 == lines.len();
            assert_eq!(v["event"].is_null(), !last, "{mode}: {v}");
        }
        let event = lines.last().unwrap()["event"].as_str().unwrap().to_string();
        assert!(
            ["goal", "rollover", "stuck", "off_map", "timeout"].contains(&event.as_str()),
            "{event}"
        );
        assert!(out.exists(), "{mode}: no picture");
    }
}

#[test]
fn the_model_dynamics_keep_the_loop_on_the_models_own_prediction() {
    let dir = TempDir::new("cli_plan-model-dynamics");
    let (stdout, stderr) = ok(bin()
        .args([
            "plan",
            "--json",
            "--dynamics",
            "model",
            "--samples",
            "32",
            "--cycles",
            "2",
            "--backend",
            "cpu",
        ])
        .current_dir(&dir)
        .output()
        .unwrap());
    assert!(stderr.contains("the model's own prediction"), "{stderr}");
    for l in stdout.lines() {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        assert_eq!(v["dynamics"], "model");
        assert!(v["event"].is_null());
    }
}

#[test]
fn a_simulated_start_the_crawler_cannot_stand_on_is_a_clear_error() {
    // The crawler's wheels would hang off the map 0.05 m from its corner.
    let dir = TempDir::new("cli_plan-bad-sim-start");
    let out = bin()
        .args([
            "plan",
            "--terrain",
            "world7",
            "--start",
            "-1.99,-1.99,0",
            "--goal",
            "0,0",
        ])
        .current_dir(&dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("--start") && stderr.contains("simulated crawler"),
        "{stderr}"
    );
}

#[test]
fn bad_terrain_arguments_are_clear_errors() {
    let dir = TempDir::new("cli_plan-bad");
    let fail = |args: &[&str]| {
        let out = bin()
            .arg("plan")
            .args(args)
            .current_dir(&dir)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let e = fail(&["--terrain", "world999"]);
    assert!(e.contains("world999"), "{e}");
    let e = fail(&["--terrain", "rocks:x"]);
    assert!(e.contains("seed"), "{e}");
    let e = fail(&["--goal", "99,0"]);
    assert!(
        e.contains("goal") && e.contains("(99, 0) is off the map"),
        "{e}"
    );
    let e = fail(&["--horizon", "17"]);
    assert!(e.contains("horizon"), "{e}");
}
