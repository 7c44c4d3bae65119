//! `vertiformer collect` and `vertiformer accuracy` end to end on a tiny case: the shards and
//! statistics parse and hold what the format says, the same seed gives the same files, and bad
//! arguments are clear errors.
#![cfg(feature = "cli")]

mod common;

use std::path::Path;

use vertiformer::collect::Dataset;
use vertiformer::world::PatchSpec;

use common::{TempDir, bin, repo};

fn collect(out: &Path, seed: &str) -> serde_json::Value {
    collect_with(out, seed, &[])
}

/// One simulated minute into `out` with `extra` arguments.
fn collect_with(out: &Path, seed: &str, extra: &[&str]) -> serde_json::Value {
    let maps = repo("terrain/verti_bench_maps");
    let run = bin()
        .args([
            "collect",
            "--minutes",
            "1",
            "--seed",
            seed,
            "--patch-size",
            "16",
        ])
        .args(extra)
        .args([
            "--terrain",
            &format!("maps:{},rocks,rocks:3", maps.display()),
        ])
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    serde_json::from_str(stdout.trim()).unwrap()
}

#[test]
fn a_minute_of_data_parses_and_repeats_with_its_seed() {
    let (a, b) = (TempDir::new("cli_collect-a"), TempDir::new("cli_collect-b"));
    let report = collect(&a, "5");
    collect(&b, "5");
    let r = &report["report"];
    assert!(r["simulated_s"].as_f64().unwrap() >= 60.0, "{r}");
    let set = Dataset::load(&a).unwrap();
    assert_eq!(
        set.patch,
        PatchSpec::look_ahead(16),
        "collect's default geometry"
    );
    assert_eq!(set.episodes.len() as u64, r["episodes"].as_u64().unwrap());
    for e in &set.episodes {
        // Poses and commands at 12 Hz, four samples per step (the default log stride).
        assert_eq!(e.stride, 4);
        assert_eq!(e.poses.len(), 4 * (e.len() - 1) + 1);
        assert_eq!(e.actions.len(), e.poses.len());
        assert!(
            e.info.terrain.starts_with("maps:") || e.info.terrain.starts_with("rocks:"),
            "{:?}",
            e.info
        );
    }
    // Same seed, same data, and the same files byte for byte.
    assert!(
        set == Dataset::load(&b).unwrap(),
        "the same seed gave other episodes"
    );
    for name in ["stats.json", "shard-00000.safetensors"] {
        assert!(
            std::fs::read(a.join(name)).unwrap() == std::fs::read(b.join(name)).unwrap(),
            "{name} differs between two runs with one seed"
        );
    }
    let stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.join("stats.json")).unwrap()).unwrap();
    assert_eq!(stats["pose_diff_max"].as_array().unwrap().len(), 6);
    // The shards carry the statistics the model will be normalised with.
    let shard =
        vertiformer::model::tensors::TensorFile::read(&a.join("shard-00000.safetensors")).unwrap();
    let meta: serde_json::Value =
        serde_json::from_str(&shard.metadata()["vertiformer.stats"]).unwrap();
    assert_eq!(meta, stats);
    // A second collection into the same folder is refused, not mixed in.
    let again = bin()
        .args(["collect", "--minutes", "0.1", "--out"])
        .arg(&a)
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already holds a dataset"));

    // The bundled model was trained on centred patches: accuracy refuses look-ahead ones,
    // naming the geometry, and reads data cut as the model's were.
    let refused = bin()
        .args(["accuracy", "--json", "--data"])
        .arg(&a)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&refused.stderr);
    assert!(
        !refused.status.success() && e.contains("vertiformer.patch") && e.contains("offset: 0.3"),
        "{e}"
    );
    let centred = TempDir::new("cli_collect-centred");
    collect_with(&centred, "5", &["--patch", "centred"]);
    assert_eq!(
        Dataset::load(&centred).unwrap().patch,
        PatchSpec::centred(16)
    );
    // accuracy reads it: one row per predictor with the fields the issue names.
    let acc = bin()
        .args(["accuracy", "--json", "--data"])
        .arg(&centred)
        .output()
        .unwrap();
    assert!(
        acc.status.success(),
        "{}",
        String::from_utf8_lossy(&acc.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&acc.stdout).unwrap();
    let rows = v["predictors"].as_array().unwrap();
    assert_eq!(rows.len(), 3);
    for r in rows {
        for field in [
            "fkd_error_rate",
            "fkd_error_rate_rpy",
            "fkd_xyz_error",
            "ikd_action_error",
        ] {
            assert!(r.get(field).is_some(), "{field} in {r}");
        }
        assert!(r["fkd_error_rate"].as_f64().unwrap() > 0.0, "{r}");
    }
}

/// The compiled-in training maps (`maps`, the default) are the shipped folder's: with one seed
/// they collect the same data as `maps:DIR`; and `--terrain` may be repeated as well as
/// comma-separated.
#[test]
fn builtin_maps_and_repeated_terrains_collect_what_the_folder_does() {
    let (folder, builtin) = (
        TempDir::new("cli_collect-folder"),
        TempDir::new("cli_collect-builtin"),
    );
    collect(&folder, "7");
    let run = bin()
        .args([
            "collect",
            "--minutes",
            "1",
            "--seed",
            "7",
            "--patch-size",
            "16",
        ])
        .args(["--terrain", "maps", "--terrain", "rocks,rocks:3", "--out"])
        .arg(&builtin)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let (want, got) = (
        Dataset::load(&folder).unwrap(),
        Dataset::load(&builtin).unwrap(),
    );
    assert!(
        want.episodes
            .iter()
            .any(|e| e.info.terrain.starts_with("maps:")),
        "seed 7 draws no training map: pick another"
    );
    assert!(got == want, "the built-in maps collected other episodes");
}

#[test]
fn bad_arguments_are_clear_errors() {
    let out = TempDir::new("cli_collect-bad");
    let out = out.to_str().unwrap();
    for (args, says) in [
        (vec!["--terrain", "world7", "--out", out], "test world"),
        (
            vec!["--terrain", "maps:/no/such/dir", "--out", out],
            "/no/such/dir",
        ),
        (vec!["--terrain", "rocks:x", "--out", out], "rocks:x"),
        (vec!["--minutes", "0", "--out", out], "--minutes"),
        (vec!["--minutes", "nan", "--out", out], "--minutes"),
    ] {
        let run = bin().arg("collect").args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{args:?}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
    let run = bin()
        .args(["accuracy", "--data", "/no/such/data"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&run.stderr).contains("/no/such/data"));
}

/// The memory estimate `collect` checks against the budget is an upper bound of what the run
/// holds, and a tight one: within 1.5× of the peak resident memory the run reports (Linux's
/// VmHWM). 10 simulated minutes of 128×128 patches (66 kB a step, about 120 MB of data, 10 s
/// here) so that the data, not the binary, is most of the peak; two threads, as the estimate
/// counts the episodes of one parallel round.
#[cfg(target_os = "linux")]
#[test]
fn the_memory_estimate_bounds_the_measured_peak_within_one_and_a_half() {
    let dir = TempDir::new("cli_collect-peak");
    let run = bin()
        .args([
            "collect",
            "--terrain",
            "rocks",
            "--minutes",
            "10",
            "--seed",
            "1",
        ])
        .args(["--patch-size", "128", "--out"])
        .arg(dir.join("data"))
        .env("RAYON_NUM_THREADS", "2")
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let line: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&run.stdout).trim()).unwrap();
    let estimate = line["memory_estimate_bytes"].as_f64().unwrap();
    let peak = line["peak_rss_bytes"].as_f64().unwrap();
    println!(
        "estimate {:.0} MB, peak {:.0} MB",
        estimate / 1e6,
        peak / 1e6
    );
    assert!(
        peak <= estimate,
        "the peak {peak} is over the estimate {estimate}"
    );
    assert!(
        estimate <= 1.5 * peak,
        "the estimate {estimate} is over 1.5× the peak {peak}"
    );
}
