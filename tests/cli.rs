//! The `vertiformer` binary end to end: `infer` reproduces the reference goldens, `info`,
//! `init` and `bench` work, and a bad file gives a clear error and a failing exit code.
#![cfg(feature = "cli")]

mod common;

use std::process::Command;

use common::{TempDir, assert_close, bin, fixture};
use vertiformer::model::TensorFile;

/// The golden inputs alone, written into `dir`.
fn golden_inputs(dir: &TempDir) -> std::path::PathBuf {
    let path = dir.join("golden-inputs.safetensors");
    common::write_golden_inputs(&path);
    path
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "failed: {stdout}\n{stderr}");
    stdout
}

#[test]
fn infer_reproduces_the_goldens_for_every_task() {
    let dir = TempDir::new("cli-infer");
    let inputs = golden_inputs(&dir);
    let golden = TensorFile::read(&fixture("official_small_golden.safetensors")).unwrap();
    for task in ["fkd", "ikd", "bc", "all"] {
        let out = dir.join(format!("pred-{task}.safetensors"));
        run_ok(
            bin()
                .args(["infer", "--backend", "cpu", "--task", task])
                .arg("--weights")
                .arg(fixture("official_small_weights.safetensors"))
                .arg("--inputs")
                .arg(&inputs)
                .arg("--output")
                .arg(&out),
        );
        let pred = TensorFile::read(&out).unwrap();
        for name in ["pred_poses", "pred_actions"] {
            let got = pred.f32(name).unwrap();
            let (shape, want) = golden.f64(&format!("{task}.{name}")).unwrap();
            assert_eq!(got.shape, shape);
            // Same bound and reasoning as tests/parity_reference.rs.
            assert_close(&format!("cli {task} {name}"), &got.data, &want, 1e-5, 1e-4);
        }
    }
}

#[test]
#[cfg(feature = "gpu")]
fn infer_on_the_gpu_reproduces_the_goldens() {
    if common::gpu_or_skip("infer_on_the_gpu_reproduces_the_goldens").is_none() {
        return;
    }
    let dir = TempDir::new("cli-infer-gpu");
    let inputs = golden_inputs(&dir);
    let golden = TensorFile::read(&fixture("official_small_golden.safetensors")).unwrap();
    // Both kernel styles, forced as a user forces them: the shared one is a discrete GPU's.
    let runs = ["shared", "direct"]
        .into_iter()
        .flat_map(|style| ["fkd", "ikd", "bc", "all"].map(|task| (style, task)));
    for (style, task) in runs {
        let out = dir.join(format!("gpu-pred-{style}-{task}.safetensors"));
        let stdout = run_ok(
            bin()
                .env(vertiformer::gpu::STYLE_ENV, style)
                .args(["infer", "--backend", "gpu", "--task", task])
                .arg("--weights")
                .arg(fixture("official_small_weights_tied.safetensors"))
                .arg("--inputs")
                .arg(&inputs)
                .arg("--output")
                .arg(&out),
        );
        assert!(stdout.contains(" on gpu ("), "{stdout}");
        assert!(stdout.contains(&format!("{style} kernels")), "{stdout}");
        let pred = TensorFile::read(&out).unwrap();
        for name in ["pred_poses", "pred_actions"] {
            let got = pred.f32(name).unwrap();
            let (_, want) = golden.f64(&format!("{task}.{name}")).unwrap();
            // Same bound and reasoning as tests/parity_reference.rs: f32 against float64.
            assert_close(
                &format!("cli gpu {style} {task} {name}"),
                &got.data,
                &want,
                1e-5,
                1e-4,
            );
        }
    }
}

#[test]
#[cfg(feature = "gpu")]
fn the_gpu_style_is_reported_and_a_bad_one_refused() {
    if common::gpu_or_skip("the_gpu_style_is_reported_and_a_bad_one_refused").is_none() {
        return;
    }
    let bench = |style: &str| {
        bin()
            .env(vertiformer::gpu::STYLE_ENV, style)
            .args([
                "bench",
                "--backend",
                "gpu",
                "--batch",
                "2",
                "--iters",
                "1",
                "--json",
            ])
            .output()
            .unwrap()
    };
    let out = bench("shared");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["gpu_style"], "shared", "{json}");
    // One more forward, every dispatch timed: the count, and device time by kernel class
    // (lavapipe writes timestamps).
    assert!(json["dispatches"].as_u64().unwrap() > 10, "{json}");
    let by = json["breakdown"].as_object().expect("a breakdown");
    for class in ["gemm", "attention", "norm"] {
        assert!(by[class].as_f64().unwrap() > 0.0, "{json}");
    }
    assert!(stderr.contains("shared kernels"), "{stderr}");
    // One GEMM alone, several per submission.
    let stdout = run_ok(
        bin()
            .args(["bench", "--backend", "gpu", "--gemm", "64,40,24"])
            .args(["--per-submit", "3", "--iters", "2", "--json"]),
    );
    let json: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(
        (json["m"].as_u64(), json["n"].as_u64(), json["k"].as_u64()),
        (Some(64), Some(40), Some(24))
    );
    assert_eq!(json["per_submit"], 3);
    assert!(json["gflop_per_s"].as_f64().unwrap() > 0.0, "{json}");
    // f16 weights where the adapter has shader-f16 (CI's lavapipe has).
    let info = run_ok(bin().args(["info", "--backend", "gpu"]));
    if info.contains("shader_f16") {
        let stdout = run_ok(bin().args([
            "bench",
            "--backend",
            "gpu",
            "--precision",
            "f16",
            "--batch",
            "2",
            "--iters",
            "1",
            "--json",
        ]));
        let json: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(json["precision"], "f16", "{json}");
    }
    let out = bench("tiled");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains(vertiformer::gpu::STYLE_ENV) && stderr.contains("tiled"),
        "{stderr}"
    );
}

#[test]
fn infer_without_task_follows_the_futures_present() {
    let dir = TempDir::new("cli-infer-implied");
    // The golden file holds both futures: the implied task is `all`.
    let out = dir.join("pred-implied.safetensors");
    let stdout = run_ok(
        bin()
            .args(["infer", "--backend", "cpu", "--inputs"])
            .arg(golden_inputs(&dir))
            .arg("--weights")
            .arg(fixture("official_small_weights_tied.safetensors"))
            .arg("--output")
            .arg(&out),
    );
    assert!(stdout.starts_with("all:"), "{stdout}");
    let golden = TensorFile::read(&fixture("official_small_golden.safetensors")).unwrap();
    let got = TensorFile::read(&out).unwrap().f32("pred_poses").unwrap();
    assert_close(
        "fixture all",
        &got.data,
        &golden.f64("all.pred_poses").unwrap().1,
        1e-5,
        1e-4,
    );
}

#[test]
fn info_reports_configuration_and_tensor_use() {
    let stdout = run_ok(
        bin()
            .arg("info")
            .arg("--weights")
            .arg(fixture("official_small_weights_tied.safetensors")),
    );
    assert!(stdout.contains("d_model          64"), "{stdout}");
    assert!(stdout.contains("nhead            4 (metadata)"), "{stdout}");
    assert!(
        stdout.contains("patch_encoder.weight (tied: taken from patch_decoder.weight)"),
        "{stdout}"
    );
    assert!(stdout.contains("encoder.img_decoder.0.weight"), "{stdout}");
}

#[test]
fn init_writes_a_loadable_checkpoint_and_bench_prints_json() {
    let dir = TempDir::new("cli-init");
    let w = dir.join("small-init.safetensors");
    let stdout = run_ok(
        bin()
            .args(["init", "--preset", "small", "--seed", "3", "--output"])
            .arg(&w),
    );
    assert!(stdout.contains("not a trained model"), "{stdout}");
    let info = run_ok(bin().arg("info").arg("--weights").arg(&w));
    assert!(info.contains("unknown tensors (ignored) (0)"), "{info}");
    let json = run_ok(
        bin()
            .args([
                "bench",
                "--batch",
                "5",
                "--iters",
                "3",
                "--backend",
                "cpu",
                "--json",
                "--weights",
            ])
            .arg(&w),
    );
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    for key in [
        "backend",
        "adapter",
        "batch",
        "task",
        "median_ms",
        "min_ms",
        "max_ms",
        "gflop_per_s",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {json}");
    }
    assert_eq!(v["batch"], 5);
    assert!(v["median_ms"].as_f64().unwrap() > 0.0);
}

#[test]
fn bad_checkpoint_fails_with_a_clear_message() {
    let dir = TempDir::new("cli-truncated");
    let bad = dir.join("truncated.safetensors");
    let bytes = std::fs::read(fixture("official_small_weights.safetensors")).unwrap();
    std::fs::write(&bad, &bytes[..1000]).unwrap();
    let out = bin()
        .args(["info", "--weights"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("truncated.safetensors") && stderr.contains("not a valid safetensors"),
        "{stderr}"
    );
}

/// `vertiformer info | head -1`: the reader goes away, and the program ends quietly with the
/// broken-pipe status instead of a panic.
#[cfg(unix)]
#[test]
fn a_closed_stdout_ends_quietly() {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = bin()
        .args(["info", "--weights"])
        .arg(fixture("official_small_weights.safetensors"))
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(141), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}
