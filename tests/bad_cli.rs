//! Bad command lines get a clear error naming the argument and a failing exit code, before any
//! work is done: an output that is one of the inputs, float options that are NaN, infinite or
//! meaningless, a start pose off the map or with an absurd yaw, runs that would not fit in
//! memory or would not end, and terrain files that are huge or not files at all.
#![cfg(feature = "cli")]

mod common;

use std::process::Command;

use common::{TempDir, bin, fails, fixture};

/// `vertiformer plan --backend cpu ARGS` in `d`.
fn plan(d: &std::path::Path, args: &[&str]) -> Command {
    let mut c = bin();
    c.args(["plan", "--backend", "cpu"])
        .args(args)
        .current_dir(d);
    c
}

#[test]
fn infer_refuses_to_overwrite_its_inputs_or_weights() {
    let d = TempDir::new("bad_cli-infer_same_file");
    let inputs = d.join("inputs.safetensors");
    let weights = d.join("weights.safetensors");
    common::write_golden_inputs(&inputs);
    std::fs::copy(fixture("official_small_weights.safetensors"), &weights).unwrap();
    let (inputs_before, weights_before) = (
        std::fs::read(&inputs).unwrap(),
        std::fs::read(&weights).unwrap(),
    );
    let infer = |output: &std::path::Path| {
        let mut c = bin();
        c.args(["infer", "--backend", "cpu", "--inputs"])
            .arg(&inputs)
            .arg("--weights")
            .arg(&weights)
            .arg("--output")
            .arg(output);
        c
    };
    let e = fails(&mut infer(&inputs));
    assert!(
        e.contains("--output") && e.contains("--inputs") && e.contains("same file"),
        "{e}"
    );
    // Another spelling of the same file is the same file.
    std::fs::create_dir(d.join("sub")).unwrap();
    let e = fails(&mut infer(&d.join("sub/../weights.safetensors")));
    assert!(e.contains("--weights") && e.contains("same file"), "{e}");
    #[cfg(unix)]
    {
        let link = d.join("link.safetensors");
        std::os::unix::fs::symlink(&weights, &link).unwrap();
        let e = fails(&mut infer(&link));
        assert!(e.contains("--weights"), "{e}");
    }
    assert_eq!(std::fs::read(&inputs).unwrap(), inputs_before);
    assert_eq!(std::fs::read(&weights).unwrap(), weights_before);

    // A new output is written whole, with no temporary file left beside it.
    let out = d.join("pred.safetensors");
    let ok = infer(&out).output().unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    vertiformer::model::TensorFile::read(&out).unwrap();
    let names: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.contains(".tmp-")), "{names:?}");
}

#[test]
fn plan_refuses_to_draw_over_its_terrain_or_weights() {
    let d = TempDir::new("bad_cli-plan_same_file");
    let map = d.join("map.png");
    image::GrayImage::from_fn(40, 30, |x, y| image::Luma([(x * 3 + y) as u8]))
        .save(&map)
        .unwrap();
    let before = std::fs::read(&map).unwrap();
    let e = fails(&mut plan(
        &d,
        &[
            "--terrain",
            "map.png",
            "--start",
            "0.1,0.1,0",
            "--goal",
            "0.5,0.4",
            "--out",
            "./map.png",
        ],
    ));
    assert!(
        e.contains("--out") && e.contains("--terrain") && e.contains("same file"),
        "{e}"
    );
    assert_eq!(std::fs::read(&map).unwrap(), before);

    // A world JSON and the heightmap its `heightmap` field names are inputs too.
    let world = common::repo("terrain/verti_bench");
    for f in ["world7.json", "7.bmp"] {
        std::fs::copy(world.join(f), d.join(f)).unwrap();
    }
    let e = fails(&mut plan(
        &d,
        &["--terrain", "world7.json", "--out", "7.bmp"],
    ));
    assert!(e.contains("--out") && e.contains("7.bmp"), "{e}");

    let w = d.join("w.safetensors");
    std::fs::copy(fixture("official_small_weights.safetensors"), &w).unwrap();
    let e = fails(&mut plan(
        &d,
        &["--weights", "w.safetensors", "--out", "w.safetensors"],
    ));
    assert!(e.contains("--out") && e.contains("--weights"), "{e}");
}

#[test]
fn every_float_option_refuses_nan_infinity_and_meaningless_values() {
    let d = TempDir::new("bad_cli-floats");
    for (option, value) in [
        ("--goal-tolerance", "nan"),
        ("--goal-tolerance", "0"),
        ("--scale", "inf"),
        ("--scale", "0"),
        ("--resolution", "-0.02"),
        ("--resolution", "NaN"),
        ("--max-step", "nan"),
        ("--max-slope", "-inf"),
        ("--start", "0,0,nan"),
        ("--start", "inf,0,0"),
        ("--goal", "0,1e39"),
        ("--pose-scale", "1,1,1,1,1,nan"),
        ("--pose-scale", "1,1,0,1,1,1"),
    ] {
        let e = fails(&mut plan(&d, &[option, value]));
        assert!(e.contains(option), "{option} {value}: {e}");
    }
}

#[test]
fn start_and_goal_are_checked_up_front() {
    let d = TempDir::new("bad_cli-start_goal");
    let e = fails(&mut plan(&d, &["--start", "0.2,0.2,1e30"]));
    assert!(e.contains("--start") && e.contains("yaw"), "{e}");
    assert!(!e.contains("NaN"), "{e}");
    let e = fails(&mut plan(&d, &["--start", "0.2,0.2,90"]));
    assert!(e.contains("--start") && e.contains("radians"), "{e}");
    let e = fails(&mut plan(&d, &["--start", "9,0.2,0"]));
    assert!(
        e.contains("`--start`") && e.contains("(9, 0.2) is off the map (x "),
        "{e}"
    );
    let e = fails(&mut plan(&d, &["--goal", "0,-9"]));
    assert!(
        e.contains("`--goal`") && e.contains("(0, -9) is off the map (x "),
        "{e}"
    );
    assert!(!d.join("plan.png").exists());
}

#[test]
fn runs_that_would_not_fit_in_memory_are_refused_naming_the_argument_and_bytes() {
    let d = TempDir::new("bad_cli-memory");
    let bytes = |e: &str| e.contains("bytes") && e.contains("memory budget");
    let e = fails(&mut plan(&d, &["--samples", "10000000"]));
    assert!(e.contains("samples") && bytes(&e), "{e}");
    let e = fails(&mut plan(&d, &["--width", "100000"]));
    assert!(e.contains("width") && e.contains("100000"), "{e}");
    let e = fails(plan(&d, &["--width", "9000"]).env("VERTIFORMER_MEMORY_BUDGET", "64M"));
    assert!(e.contains("width") && bytes(&e), "{e}");
    let e = fails(bin().args(["bench", "--backend", "cpu", "--batch", "10000000"]));
    assert!(e.contains("--batch") && bytes(&e), "{e}");
    // A budget that is not a size is an error naming the variable.
    let e = fails(plan(&d, &[]).env("VERTIFORMER_MEMORY_BUDGET", "lots"));
    assert!(e.contains("VERTIFORMER_MEMORY_BUDGET"), "{e}");
    assert!(!d.join("plan.png").exists());
}

#[test]
fn horizons_and_cycle_counts_that_would_not_end_are_refused() {
    let d = TempDir::new("bad_cli-endless");
    let e = fails(&mut plan(&d, &["--horizon", "999999"]));
    assert!(e.contains("horizon") && e.contains("chained"), "{e}");
    let e = fails(&mut plan(&d, &["--cycles", "999999"]));
    assert!(e.contains("--cycles") && e.contains("3600"), "{e}");
}

/// The CRC-32 of PNG chunks (ISO 3309, bit by bit).
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 == 1 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A small PNG whose header claims `w × h` pixels (its data is one pixel's).
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    let mut png = Vec::new();
    image::GrayImage::new(1, 1)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    assert_eq!(&png[12..16], b"IHDR");
    png[16..20].copy_from_slice(&w.to_be_bytes());
    png[20..24].copy_from_slice(&h.to_be_bytes());
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    png
}

#[test]
fn huge_and_non_regular_terrain_files_are_refused_naming_the_file() {
    let d = TempDir::new("bad_cli-terrain_files");
    std::fs::write(d.join("big.png"), png_claiming(20000, 20000)).unwrap();
    let args = ["--start", "0.1,0.1,0", "--goal", "0.2,0.2", "--terrain"];
    let e = fails(plan(&d, &args).arg("big.png"));
    assert!(e.contains("big.png") && e.contains("20000×20000"), "{e}");
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink("/dev/zero", d.join("zero.npy")).unwrap();
        let e = fails(plan(&d, &args).arg("zero.npy"));
        assert!(
            e.contains("zero.npy") && e.contains("not a regular file"),
            "{e}"
        );
    }
}

#[test]
fn collect_sizes_that_overflow_or_never_end_are_refused_at_once() {
    let d = TempDir::new("bad_cli-collect_sizes");
    let out = d.join("data");
    let cases = [
        (["--patch-size", "18446744073709551615"], "--patch-size"),
        (["--patch-size", "4294967296"], "--patch-size"),
        (["--minutes", "1e18"], "--minutes"),
        (["--minutes", "1e17"], "--minutes"),
    ];
    for (args, option) in cases {
        let e = fails(
            bin()
                .args(["collect", "--terrain", "rocks"])
                .args(args)
                .arg("--out")
                .arg(&out),
        );
        assert!(e.contains(option), "{args:?}: {e}");
        assert!(!e.contains("panicked"), "{args:?}: {e}");
    }
    // A patch size within the cap whose data would not fit: refused by the budget, naming both
    // options, before anything is simulated.
    let e = fails(
        bin()
            .args(["collect", "--terrain", "rocks", "--patch-size", "1000"])
            .args(["--minutes", "0.2", "--out"])
            .arg(&out)
            .env("VERTIFORMER_MEMORY_BUDGET", "1G"),
    );
    assert!(e.contains("--patch-size") && e.contains("budget"), "{e}");
}

#[test]
fn absurd_finite_values_are_refused_naming_what_the_user_gave() {
    let d = TempDir::new("bad_cli-absurd");
    // A world whose numbers are finite but far beyond any terrain, beside a valid heightmap.
    let world = |name: &str, terrain: serde_json::Value, start: [f64; 3]| {
        std::fs::copy(common::repo("terrain/verti_bench/7.bmp"), d.join("7.bmp")).unwrap();
        let json = serde_json::json!({
            "world": 7, "difficulty": "low", "heightmap": "7.bmp", "terrain": terrain,
            "positions": [{"start": start, "goal": [1.0, 1.0, 0.0]}],
        });
        let p = d.join(name);
        std::fs::write(&p, json.to_string()).unwrap();
        p.display().to_string()
    };
    let terrain = |max_height: f64| serde_json::json!({"length": 32.0, "width": 32.0, "min_height": 0.0, "max_height": max_height});
    let high = world("high.json", terrain(1e308), [0.0, 0.0, 0.0]);
    let far = world("far.json", terrain(3.0), [1e308, 0.0, 0.0]);
    // Bitmaps the decoder would take: an RLE flag on raw data, a pixel offset of 0.
    let bmp = std::fs::read(common::repo("terrain/verti_bench/7.bmp")).unwrap();
    let mut rle = bmp.clone();
    rle[30..34].copy_from_slice(&1u32.to_le_bytes());
    std::fs::write(d.join("rle.bmp"), rle).unwrap();
    let mut offset = bmp;
    offset[10..14].copy_from_slice(&0u32.to_le_bytes());
    std::fs::write(d.join("offset.bmp"), offset).unwrap();
    // Heightmap files with finite but absurd numbers: a height of 3.4e38, an origin of 1e30.
    let map_file = |name: &str, heights: Vec<f32>, origin: &str| {
        use vertiformer::model::tensors::{Tensor, write};
        use vertiformer::world::terrain::load::{HEIGHTS_TENSOR, ORIGIN_KEY};
        let meta = std::collections::HashMap::from([(ORIGIN_KEY.to_string(), origin.to_string())]);
        let t = vec![(HEIGHTS_TENSOR.to_string(), Tensor::new(vec![4, 4], heights))];
        write(&d.join(name), &t, Some(meta)).unwrap();
    };
    let mut tall = vec![0.0; 16];
    tall[5] = 3.4e38;
    map_file("tall.safetensors", tall, "[0, 0]");
    map_file("far.safetensors", vec![0.0; 16], "[1e30, 0]");
    map_file("flat.safetensors", vec![0.0; 16], "[0, 0]");
    fn on_file(f: &'static str) -> Vec<&'static str> {
        vec!["--terrain", f, "--start", "0.5,0.5,0", "--goal", "1,1"]
    }
    let cases: Vec<(Vec<&str>, &[&str])> = vec![
        (vec!["--rock-height", "1e30"], &["--rock-height"]),
        (vec!["--width", "0"], &["width"]),
        (vec!["--scale", "1e30"], &["scale"]),
        (vec!["--scale", "1e-45"], &["scale"]),
        (
            [on_file("flat.safetensors"), vec!["--resolution", "1e-45"]].concat(),
            &["flat.safetensors", "resolution"],
        ),
        (vec!["--cycles", "0"], &["--cycles"]),
        (vec!["--min-speed", "5"], &["--min-speed"]),
        (vec!["--samples", "-1"], &["--samples"]),
        (vec!["--horizon", "-18"], &["--horizon"]),
        (
            vec!["--terrain", high.as_str()],
            &["high.json", "terrain.max_height"],
        ),
        (
            vec!["--terrain", far.as_str()],
            &["far.json", "positions[0].start"],
        ),
        (on_file("rle.bmp"), &["rle.bmp", "compression"]),
        (
            on_file("tall.safetensors"),
            &["tall.safetensors", "heights"],
        ),
        (on_file("far.safetensors"), &["far.safetensors", "origin"]),
        (
            [on_file("flat.safetensors"), vec!["--resolution", "1e30"]].concat(),
            &["flat.safetensors", "resolution"],
        ),
        (on_file("offset.bmp"), &["offset.bmp", "offset"]),
    ];
    for (args, named) in cases {
        let e = fails(&mut plan(&d, &args));
        for n in named {
            assert!(e.contains(n), "{args:?}: {n} not in {e}");
        }
        assert!(!e.contains("poses") && !e.contains("NaN"), "{args:?}: {e}");
    }
}

#[test]
fn collect_names_a_missing_file_as_missing_not_as_a_test_world() {
    let d = TempDir::new("bad_cli-collect_missing");
    let e = fails(
        bin()
            .args([
                "collect",
                "--terrain",
                "missing.npy",
                "--minutes",
                "0.1",
                "--out",
            ])
            .arg(d.join("data")),
    );
    assert!(e.contains("missing.npy") && e.contains("no file"), "{e}");
    assert!(!e.contains("test world"), "{e}");
    // A test world is refused by name and by content, and allowed with the flag.
    let e = fails(
        bin()
            .args([
                "collect",
                "--terrain",
                "world7",
                "--minutes",
                "0.1",
                "--out",
            ])
            .arg(d.join("data")),
    );
    assert!(e.contains("--allow-test-worlds"), "{e}");
    // A cruise range that is no range.
    let e = fails(
        bin()
            .args(["collect", "--cruise", "1,0.5", "--minutes", "0.1", "--out"])
            .arg(d.join("data")),
    );
    assert!(e.contains("--cruise") && e.contains("1..0.5"), "{e}");
    // So are the benchmark's families and a world at another scale.
    for terrain in ["cross-slope:30:1", "world7@1/16"] {
        let e = fails(
            bin()
                .args(["collect", "--terrain", terrain, "--minutes", "0.1", "--out"])
                .arg(d.join("data")),
        );
        assert!(
            e.contains("--allow-test-worlds") && e.contains(terrain),
            "{e}"
        );
    }
    let renamed = d.join("renamed.bmp");
    std::fs::copy(common::repo("terrain/verti_bench/13.bmp"), &renamed).unwrap();
    let e = fails(
        bin()
            .args(["collect", "--minutes", "0.1", "--terrain"])
            .arg(&renamed)
            .arg("--out")
            .arg(d.join("data")),
    );
    assert!(e.contains("world13"), "{e}");
}

#[test]
fn a_precision_the_backend_lacks_is_refused_naming_the_flag() {
    // f16 is a GPU precision and bf16 a CPU one: each asked of the other backend is an error
    // naming --precision and the backend it needs, not a silently different model.
    let refused = |backend: &str, precision: &str, needs: &str| {
        let args = ["bench", "--backend", backend, "--precision", precision];
        let stderr = fails(bin().args(args).args(["--batch", "2"]));
        assert!(
            stderr.contains("--precision") && stderr.contains(needs),
            "{stderr}"
        );
    };
    refused("cpu", "f16", "GPU");
    #[cfg(feature = "gpu")]
    refused("gpu", "bf16", "CPU");
}
