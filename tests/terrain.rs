//! Where elevation maps come from: each file loader round-trips a small map written here (under
//! Cargo's target tmp dir), each bad file is an error naming the file and field, Verti-Bench
//! worlds follow Verti-Bench's pixel convention, and rock testbeds are seeded and bounded.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use safetensors::Dtype;
use safetensors::tensor::TensorView;
use vertiformer::world::terrain::load::{ORIGIN_KEY, RESOLUTION_KEY};
use vertiformer::world::terrain::verti_bench::BUILTIN_WORLDS;
use vertiformer::world::terrain::{
    DEFAULT_SCALE, DEFAULT_WORLD, Difficulty, ElevationMap, Fill, MapOptions, RockTestbed, World,
    load_map, save_safetensors,
};

use common::TempDir;

/// A `.npy` file as NumPy writes it: magic, version, little-endian header length, the header
/// dict padded with spaces to a 64-byte boundary and ended by a newline, then the data.
fn npy(version: u8, header: &str, data: &[u8]) -> Vec<u8> {
    let prefix = if version == 1 { 10 } else { 12 };
    let pad = 64 - (prefix + header.len() + 1) % 64;
    let text = format!("{header}{}\n", " ".repeat(pad % 64));
    let mut out = b"\x93NUMPY".to_vec();
    out.extend([version, 0]);
    if version == 1 {
        out.extend((text.len() as u16).to_le_bytes());
    } else {
        out.extend((text.len() as u32).to_le_bytes());
    }
    out.extend(text.as_bytes());
    out.extend(data);
    out
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn header(descr: &str, fortran: bool, shape: &str) -> String {
    let f = if fortran { "True" } else { "False" };
    format!("{{'descr': '{descr}', 'fortran_order': {f}, 'shape': {shape}, }}")
}

/// 3×4 heights with one unknown cell.
fn values() -> Vec<f32> {
    let mut v: Vec<f32> = (0..12).map(|i| 0.05 * i as f32 - 0.1).collect();
    v[5] = f32::NAN;
    v
}

fn same(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

#[test]
fn npy_round_trips_f32_and_f64_with_scale_offset_and_placement() {
    let d = TempDir::new("terrain-npy_round_trip");
    let v = values();
    let opts = MapOptions {
        resolution: 0.1,
        origin: [1.0, -2.0],
        fill: Fill::Value(-1.0),
        height_scale: 2.0,
        height_offset: 0.5,
    };
    let want: Vec<f32> = v
        .iter()
        .map(|&x| (0.5 + 2.0 * f64::from(x)) as f32)
        .collect();

    let p32 = d.join("h32.npy");
    std::fs::write(
        &p32,
        npy(1, &header("<f4", false, "(3, 4)"), &f32_bytes(&v)),
    )
    .unwrap();
    let m = load_map(&p32, &opts).unwrap();
    assert_eq!((m.rows(), m.cols()), (3, 4));
    assert_eq!(
        (m.resolution(), m.origin(), m.fill()),
        (0.1, [1.0, -2.0], Fill::Value(-1.0))
    );
    assert!(same(m.heights(), &want));

    // Format version 2 (4-byte header length), float64, upper-case extension.
    let p64 = d.join("h64.NPY");
    let v64: Vec<u8> = v.iter().flat_map(|&x| f64::from(x).to_le_bytes()).collect();
    std::fs::write(&p64, npy(2, &header("<f8", false, "(3, 4)"), &v64)).unwrap();
    let m64 = load_map(&p64, &opts).unwrap();
    assert!(same(m64.heights(), &want));
    // Row-major: row 1, column 2 is value 6 = 0.2 m, scaled 0.9 m; its centre is (1.2, −1.9).
    assert!((m64.height_at(1.2, -1.9, 0.0) - 0.9).abs() < 1e-6);
}

#[test]
fn bad_npy_files_are_errors_naming_file_and_field() {
    let d = TempDir::new("terrain-npy_bad");
    let good = f32_bytes(&[0.0; 6]);
    let full = npy(1, &header("<f4", false, "(2, 3)"), &good);
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("magic.npy", b"\x93NUMPZ\x01\x00".to_vec(), "bad magic"),
        (
            "short_data.npy",
            full[..full.len() - 1].to_vec(),
            "truncated",
        ),
        ("short_header.npy", full[..40].to_vec(), "header"),
        ("long.npy", [full.clone(), vec![0]].concat(), "trailing"),
        (
            "int.npy",
            npy(1, &header("<i4", false, "(2, 3)"), &good),
            "`descr`",
        ),
        (
            "big_endian.npy",
            npy(1, &header(">f4", false, "(2, 3)"), &good),
            "`descr`",
        ),
        (
            "ndim.npy",
            npy(1, &header("<f4", false, "(1, 2, 3)"), &good),
            "`shape`",
        ),
        (
            "fortran.npy",
            npy(1, &header("<f4", true, "(2, 3)"), &good),
            "`fortran_order`",
        ),
        (
            "version.npy",
            [&full[..6], &[9u8][..], &full[7..]].concat(),
            "version 9",
        ),
        (
            "inf.npy",
            npy(
                1,
                &header("<f4", false, "(2, 2)"),
                &f32_bytes(&[0.0, 1.0, f32::INFINITY, 0.0]),
            ),
            "[1, 0]",
        ),
    ];
    for (name, bytes, field) in cases {
        let p = d.join(name);
        std::fs::write(&p, bytes).unwrap();
        let e = load_map(&p, &MapOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains(name) && e.contains(field), "{name}: {e}");
    }
    let missing = d.join("absent.npy");
    let e = load_map(&missing, &MapOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("absent.npy"), "{e}");
}

#[test]
fn png16_and_png8_load_flipped_with_scale_and_offset() {
    let d = TempDir::new("terrain-png");
    // 3 rows × 4 columns; image row 0 is the top (+y) edge.
    let raw16: Vec<u16> = (0..12).map(|i| i * 5000).collect();
    let img = ImageBuffer::<Luma<u16>, Vec<u16>>::from_raw(4, 3, raw16.clone()).unwrap();
    let p16 = d.join("h16.png");
    img.save(&p16).unwrap();
    let opts = MapOptions {
        resolution: 0.5,
        origin: [0.0, 0.0],
        height_scale: 0.6,
        height_offset: -0.1,
        ..MapOptions::default()
    };
    let m = load_map(&p16, &opts).unwrap();
    assert_eq!((m.rows(), m.cols()), (3, 4));
    for r in 0..3 {
        for c in 0..4 {
            let v = f64::from(raw16[(2 - r) * 4 + c]);
            let want = -0.1 + 0.6 * v / 65535.0;
            // Scale and offset are f32 options: a few ulps of a 0.5 m height.
            let got = f64::from(m.heights()[r * 4 + c]);
            assert!(
                (got - want).abs() < 1e-6,
                "cell ({r}, {c}): {got} vs {want}"
            );
        }
    }
    // The image's top-left pixel (value 0) is the map's highest-y, lowest-x corner.
    assert_eq!(m.height_at(0.0, 1.0, 0.0), -0.1);
    assert!((m.height_at(1.5, 0.0, 0.0) - (-0.1 + 0.6 * 55000.0 / 65535.0) as f32).abs() < 1e-6);

    let raw8: Vec<u8> = (0..12).map(|i| i * 20).collect();
    let p8 = d.join("h8.png");
    GrayImage::from_raw(4, 3, raw8.clone())
        .unwrap()
        .save(&p8)
        .unwrap();
    let m8 = load_map(&p8, &MapOptions::default()).unwrap();
    assert_eq!(m8.heights()[0], (f64::from(raw8[8]) / 255.0) as f32);
    assert_eq!(m8.heights()[11], (f64::from(raw8[3]) / 255.0) as f32);
}

#[test]
fn bad_images_are_errors_naming_the_file() {
    let d = TempDir::new("terrain-png_bad");
    let colour = d.join("colour.png");
    RgbImage::from_raw(2, 2, vec![9, 9, 9, 1, 2, 3, 0, 0, 0, 5, 5, 5])
        .unwrap()
        .save(&colour)
        .unwrap();
    let e = load_map(&colour, &MapOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("colour.png") && e.contains("pixel 1"), "{e}");
    let junk = d.join("junk.png");
    std::fs::write(&junk, b"not a png at all").unwrap();
    let e = load_map(&junk, &MapOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("junk.png") && e.contains("decode"), "{e}");
    let tiny = d.join("tiny.png");
    GrayImage::from_raw(1, 3, vec![0, 1, 2])
        .unwrap()
        .save(&tiny)
        .unwrap();
    let e = load_map(&tiny, &MapOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("tiny.png") && e.contains("2×2"), "{e}");
    let unknown = d.join("map.tif");
    let e = load_map(&unknown, &MapOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("map.tif") && e.contains(".npy"), "{e}");
}

#[test]
fn safetensors_round_trips_through_the_writer() {
    let d = TempDir::new("terrain-safetensors_round_trip");
    let map = ElevationMap::new(0.05, [-1.25, 3.0], 3, 4, values(), Fill::Min).unwrap();
    let p = d.join("map.safetensors");
    save_safetensors(&map, &p).unwrap();
    // Metadata in the file wins over the options' resolution and origin; the fill comes from
    // the options.
    let back = load_map(
        &p,
        &MapOptions {
            fill: Fill::Min,
            ..MapOptions::default()
        },
    )
    .unwrap();
    assert_eq!(back.resolution(), 0.05);
    assert_eq!(back.origin(), [-1.25, 3.0]);
    assert!(same(back.heights(), map.heights()));
    assert_eq!(back.fill(), Fill::Min);
}

/// A safetensors file with one tensor and metadata, written with the safetensors crate.
fn st_file(
    path: &Path,
    name: &str,
    dtype: Dtype,
    shape: &[usize],
    data: &[u8],
    meta: &[(&str, &str)],
) {
    let view = TensorView::new(dtype, shape.to_vec(), data).unwrap();
    let meta: HashMap<String, String> = meta
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let bytes = safetensors::serialize([(name, view)], Some(meta)).unwrap();
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn safetensors_reads_f64_and_f16_and_defaults_without_metadata() {
    let d = TempDir::new("terrain-safetensors_dtypes");
    let v = [0.0f64, 0.25, 0.5, 0.75];
    let p = d.join("f64.safetensors");
    let raw: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    st_file(
        &p,
        "heights",
        Dtype::F64,
        &[2, 2],
        &raw,
        &[(RESOLUTION_KEY, "0.1")],
    );
    let opts = MapOptions {
        origin: [7.0, 8.0],
        ..MapOptions::default()
    };
    let m = load_map(&p, &opts).unwrap();
    assert_eq!((m.resolution(), m.origin()), (0.1, [7.0, 8.0]));
    assert_eq!(m.heights(), [0.0, 0.25, 0.5, 0.75]);

    let p = d.join("f16.safetensors");
    let raw: Vec<u8> = v
        .iter()
        .flat_map(|&x| half::f16::from_f64(x).to_le_bytes())
        .collect();
    st_file(
        &p,
        "heights",
        Dtype::F16,
        &[1, 4],
        &raw,
        &[(ORIGIN_KEY, "[1.5, -2]")],
    );
    let m = load_map(&p, &opts).unwrap_err();
    // 1×4 is too small a map: the error names the file.
    assert!(m.to_string().contains("f16.safetensors"), "{m}");
    st_file(
        &p,
        "heights",
        Dtype::F16,
        &[2, 2],
        &raw,
        &[(ORIGIN_KEY, "[1.5, -2]")],
    );
    let m = load_map(&p, &opts).unwrap();
    assert_eq!((m.resolution(), m.origin()), (0.02, [1.5, -2.0]));
    assert_eq!(m.heights(), [0.0, 0.25, 0.5, 0.75]);
}

#[test]
fn bad_safetensors_files_are_errors_naming_file_and_field() {
    let d = TempDir::new("terrain-safetensors_bad");
    let raw = f32_bytes(&[0.0; 8]);
    // (file, tensor name, dtype, shape, metadata, what the error must name)
    type Case<'a> = (
        &'a str,
        &'a str,
        Dtype,
        &'a [usize],
        &'a [(&'a str, &'a str)],
        &'a str,
    );
    let cases: [Case; 6] = [
        (
            "name.safetensors",
            "height",
            Dtype::F32,
            &[2, 4],
            &[],
            "`heights`",
        ),
        (
            "ndim.safetensors",
            "heights",
            Dtype::F32,
            &[2, 2, 2],
            &[],
            "[2, 2, 2]",
        ),
        (
            "int.safetensors",
            "heights",
            Dtype::I32,
            &[2, 4],
            &[],
            "I32",
        ),
        (
            "res.safetensors",
            "heights",
            Dtype::F32,
            &[2, 4],
            &[(RESOLUTION_KEY, "\"fine\"")],
            RESOLUTION_KEY,
        ),
        (
            "neg.safetensors",
            "heights",
            Dtype::F32,
            &[2, 4],
            &[(RESOLUTION_KEY, "-1")],
            "resolution",
        ),
        (
            "origin.safetensors",
            "heights",
            Dtype::F32,
            &[2, 4],
            &[(ORIGIN_KEY, "[1]")],
            ORIGIN_KEY,
        ),
    ];
    for (file, tensor, dtype, shape, meta, field) in cases {
        let p = d.join(file);
        st_file(&p, tensor, dtype, shape, &raw, meta);
        let e = load_map(&p, &MapOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains(file) && e.contains(field), "{file}: {e}");
    }
    let p = d.join("truncated.safetensors");
    st_file(&p, "heights", Dtype::F32, &[2, 4], &raw, &[]);
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() - 3]).unwrap();
    let e = load_map(&p, &MapOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("truncated.safetensors"), "{e}");
}

/// Writes a synthetic Verti-Bench world `world5` (6 columns × 4 rows, 1 m pixels before scaling,
/// every pixel a different gray) and returns the JSON's path and the top-down gray values.
fn synthetic_world(d: &Path, length: f64, width: f64) -> (PathBuf, Vec<u8>) {
    let gray: Vec<u8> = (0..24).map(|i| (i * 11) as u8).collect();
    GrayImage::from_raw(6, 4, gray.clone())
        .unwrap()
        .save(d.join("5.bmp"))
        .unwrap();
    let json = format!(
        r#"{{"world": 5, "difficulty": "mid",
            "terrain": {{"length": {length}, "width": {width}, "min_height": 1.0,
                        "max_height": 3.55, "is_flat": false}},
            "positions": [{{"start": [2.5, -1.5, 1.0], "goal": [-2.5, 1.5, 2.0]}}]}}"#
    );
    let p = d.join("world5.json");
    std::fs::write(&p, json).unwrap();
    (p, gray)
}

/// The Verti-Bench pixel `(row, col)` of world point `(x, y)` (unscaled), by the README formula.
fn pixel(x: f64, y: f64, length: f64, width: f64, rows: usize, cols: usize) -> (usize, usize) {
    let col = (x + length) * cols as f64 / (2.0 * length);
    let row = (-y + width) * rows as f64 / (2.0 * width);
    (row.floor() as usize, col.floor() as usize)
}

#[test]
fn verti_bench_pixels_sit_where_verti_bench_puts_them() {
    let d = TempDir::new("terrain-verti_bench_synthetic");
    let (p, gray) = synthetic_world(&d, 3.0, 2.0);
    let scale = 0.5f32;
    let w = World::load(&p, scale).unwrap();
    assert_eq!((w.name.as_str(), w.difficulty), ("world5", Difficulty::Mid));
    assert_eq!(w.pairs, vec![([1.25, -0.75, 0.5], [-1.25, 0.75, 1.0])]);
    assert_eq!(
        (w.map.rows(), w.map.cols(), w.map.resolution()),
        (4, 6, 0.5)
    );
    let s = f64::from(scale);
    for i in 0..4 {
        for j in 0..6 {
            // Centre of image pixel (i, j), unscaled; the formula must send it back to (i, j).
            let x = -3.0 + (j as f64 + 0.5);
            let y = 2.0 - (i as f64 + 0.5);
            assert_eq!(pixel(x, y, 3.0, 2.0, 4, 6), (i, j));
            let want = s * (1.0 + 2.55 * f64::from(gray[i * 6 + j]) / 255.0);
            let got = w.map.height_at((x * s) as f32, (y * s) as f32, 0.0);
            // f32 heights and positions: a few ulps of the 1.75 m top.
            assert!(
                (f64::from(got) - want).abs() < 1e-5,
                "pixel ({i}, {j}): {got} vs {want}"
            );
        }
    }
    // Image row 0 is the +y edge: the highest-y map row holds the image's first row.
    assert_eq!(
        w.map.heights()[3 * 6],
        (s * (1.0 + 2.55 * f64::from(gray[0]) / 255.0)) as f32
    );
}

#[test]
fn bad_verti_bench_worlds_are_errors_naming_file_and_field() {
    let d = TempDir::new("terrain-verti_bench_bad");
    let (p, _) = synthetic_world(&d, 3.0, 3.0);
    let e = World::load(&p, 1.0).unwrap_err().to_string();
    assert!(e.contains("world5.json") && e.contains("square"), "{e}");

    std::fs::write(&p, r#"{"terrain": {"length": 1, "width": 1, "min_height": 0, "max_height": 1}, "positions": []}"#).unwrap();
    let e = World::load(&p, 1.0).unwrap_err().to_string();
    assert!(e.contains("world5.json") && e.contains("difficulty"), "{e}");

    let (p, _) = synthetic_world(&d, 3.0, 2.0);
    std::fs::remove_file(d.join("5.bmp")).unwrap();
    let e = World::load(&p, 1.0).unwrap_err().to_string();
    assert!(e.contains("5.bmp"), "{e}");

    let (p, _) = synthetic_world(&d, 3.0, 2.0);
    let e = World::load(&p, -1.0).unwrap_err().to_string();
    assert!(e.contains("scale"), "{e}");
}

fn shipped(file: &str) -> PathBuf {
    common::repo("terrain/verti_bench").join(file)
}

#[test]
fn shipped_worlds_match_their_bmp_and_hold_their_start_goal_pairs() {
    for name in BUILTIN_WORLDS {
        let n = name.strip_prefix("world").unwrap();
        let w = World::load(&shipped(&format!("{name}.json")), DEFAULT_SCALE).unwrap();
        assert_eq!(w, World::builtin(name, DEFAULT_SCALE).unwrap(), "{name}");
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(shipped(&format!("{name}.json"))).unwrap())
                .unwrap();
        let t = &json["terrain"];
        let (length, width) = (t["length"].as_f64().unwrap(), t["width"].as_f64().unwrap());
        let (lo, hi) = (
            t["min_height"].as_f64().unwrap(),
            t["max_height"].as_f64().unwrap(),
        );
        // Decoded independently of the loader, top row first as the image library gives it.
        let img = image::open(shipped(&format!("{n}.bmp")))
            .unwrap()
            .to_luma8();
        let (rows, cols) = (img.height() as usize, img.width() as usize);
        let s = f64::from(DEFAULT_SCALE);
        // World points (unscaled) spread over the map, each away from pixel boundaries.
        for &(x, y) in &[
            (0.0, 0.0),
            (-64.0, 64.0),
            (63.0, -20.0),
            (-10.0, -64.0),
            (31.0, 47.0),
        ] {
            let (i, j) = pixel(x, y, length, width, rows, cols);
            let g = f64::from(img.get_pixel(j as u32, i as u32).0[0]);
            let want = s * (lo + (hi - lo) * g / 255.0);
            let got = w.map.height_at((x * s) as f32, (y * s) as f32, 0.0);
            assert!(
                (f64::from(got) - want).abs() < 1e-5,
                "{name} ({x}, {y}): {got} vs {want}"
            );
        }
        for (start, goal) in &w.pairs {
            for p in [start, goal] {
                assert!(w.map.contains(p[0], p[1]), "{name}: {p:?} off the map");
            }
        }
    }
    let w = World::builtin(DEFAULT_WORLD, DEFAULT_SCALE).unwrap();
    assert_eq!(w.difficulty, Difficulty::Mid);
    // The first pair crosses the map along x: +1.875 m to −1.875 m at 1/32.
    assert!((w.pairs[0].0[0] - 1.875).abs() < 1e-6 && (w.pairs[0].1[0] + 1.875).abs() < 1e-6);
}

#[test]
fn rock_testbeds_are_seeded_bounded_and_flat_at_the_ends() {
    let t = RockTestbed::default();
    let start = Instant::now();
    let a = t.generate().unwrap();
    let took = start.elapsed();
    // The default is about 25 k cells and 43 shapes: a few ms; 100 ms leaves room for a busy CI.
    assert!(took.as_millis() < 100, "generate took {took:?}");
    assert_eq!(a, t.generate().unwrap());
    let b = RockTestbed::with_seed(1).generate().unwrap();
    assert_ne!(a.heights(), b.heights());

    assert_eq!((a.cols(), a.rows(), a.resolution()), (201, 126, 0.02));
    let [x0, y0, x1, y1] = a.bounds();
    for (got, want) in [(x0, -2.0), (y0, -1.25), (x1, 2.0), (y1, 1.25)] {
        assert!((got - want).abs() < 1e-5, "bounds {:?}", a.bounds());
    }
    for seed in 0..8 {
        let m = RockTestbed::with_seed(seed).generate().unwrap();
        let (lo, hi) = m.height_range();
        assert!(lo >= 0.0 && hi <= 0.6, "seed {seed}: [{lo}, {hi}]");
        // Rocks are there, and tall ones among them.
        assert!(hi > 0.2, "seed {seed}: top {hi}");
        let raised = m.heights().iter().filter(|&&h| h > 0.01).count();
        assert!(
            raised > m.heights().len() / 10,
            "seed {seed}: {raised} raised cells"
        );
        // The start and goal strips (0.5 m at each x end) are flat ground.
        for r in 0..m.rows() {
            for c in 0..m.cols() {
                let x = m.origin()[0] + c as f32 * m.resolution();
                if x.abs() > 1.5 + 1e-4 {
                    assert_eq!(
                        m.heights()[r * m.cols() + c],
                        0.0,
                        "seed {seed}: cell ({r}, {c})"
                    );
                }
            }
        }
        let (s, g) = RockTestbed::with_seed(seed).start_goal();
        assert_eq!(
            (m.height_at(s[0], s[1], 1.0), m.height_at(g[0], g[1], 1.0)),
            (0.0, 0.0)
        );
    }
}

#[test]
fn bad_rock_testbeds_are_errors_naming_the_field() {
    let cases = [
        (
            RockTestbed {
                resolution: 0.0,
                ..RockTestbed::default()
            },
            "resolution",
        ),
        (
            RockTestbed {
                resolution: 1e-5,
                ..RockTestbed::default()
            },
            "resolution",
        ),
        (
            RockTestbed {
                rock_height: [0.3, 0.1],
                ..RockTestbed::default()
            },
            "rock_height",
        ),
        (
            RockTestbed {
                plank_width: [f32::NAN, 0.1],
                ..RockTestbed::default()
            },
            "plank_width",
        ),
        (
            RockTestbed {
                clear_margin: 2.0,
                ..RockTestbed::default()
            },
            "clear_margin",
        ),
        (
            RockTestbed {
                width: -1.0,
                ..RockTestbed::default()
            },
            "width",
        ),
    ];
    for (t, field) in cases {
        let e = t.generate().unwrap_err().to_string();
        assert!(e.contains(field), "{field}: {e}");
    }
}

/// Writes `world5.json` (6×4 cells of 1 m, as [`synthetic_world`]) whose `heightmap` field is
/// `field`, and returns its path.
fn world_with_heightmap(d: &Path, field: &str) -> PathBuf {
    let json = serde_json::json!({
        "world": 5, "difficulty": "low", "heightmap": field,
        "terrain": {"length": 3.0, "width": 2.0, "min_height": 0.0, "max_height": 2.55},
        "positions": [{"start": [2.5, -1.5, 1.0], "goal": [-2.5, 1.5, 2.0]}],
    });
    let p = d.join("world5.json");
    std::fs::write(&p, json.to_string()).unwrap();
    p
}

#[test]
fn the_heightmap_field_of_a_world_is_honoured() {
    let d = TempDir::new("terrain-verti_bench_heightmap_field");
    // `5.bmp` beside the JSON is all zeros; the field names another image, in a subfolder.
    GrayImage::new(6, 4).save(d.join("5.bmp")).unwrap();
    std::fs::create_dir(d.join("maps")).unwrap();
    GrayImage::from_pixel(6, 4, Luma([200]))
        .save(d.join("maps/five.bmp"))
        .unwrap();
    let p = world_with_heightmap(&d, "maps/five.bmp");
    let w = World::load(&p, 1.0).unwrap();
    let want = (2.55 * 200.0 / 255.0) as f32;
    assert!(
        w.map.heights().iter().all(|&h| (h - want).abs() < 1e-5),
        "{:?}",
        w.map.heights()
    );
    assert_eq!(World::heightmap_path(&p).unwrap(), d.join("maps/five.bmp"));
    // `..` that stays inside the folder, and a PNG, are fine too.
    GrayImage::from_pixel(6, 4, Luma([255]))
        .save(d.join("five.png"))
        .unwrap();
    let p = world_with_heightmap(&d, "maps/../five.png");
    let w = World::load(&p, 1.0).unwrap();
    assert!(w.map.heights().iter().all(|&h| (h - 2.55).abs() < 1e-5));
}

#[test]
fn bad_heightmap_fields_are_errors_naming_the_json_and_the_field() {
    let d = TempDir::new("terrain-verti_bench_heightmap_bad");
    let sub = d.join("world");
    std::fs::create_dir(&sub).unwrap();
    // A valid image outside the JSON's folder, which must not be reached.
    GrayImage::new(6, 4).save(d.join("outside.bmp")).unwrap();
    std::fs::write(sub.join("corrupt.bmp"), b"BM this is not a bitmap").unwrap();
    // Links inside the folder that lead out of it: to a valid image, and to a system file.
    std::os::unix::fs::symlink(d.join("outside.bmp"), sub.join("link.bmp")).unwrap();
    std::os::unix::fs::symlink("/etc/passwd", sub.join("passwd.bmp")).unwrap();
    let outside = d.join("outside.bmp").display().to_string();
    for (field, why) in [
        ("missing.bmp", "missing.bmp"),
        ("../outside.bmp", "leaves the JSON's folder"),
        ("sub/../../outside.bmp", "leaves the JSON's folder"),
        (outside.as_str(), "absolute path"),
        ("corrupt.bmp", "not a valid PNG or BMP image"),
        ("heights.txt", "not a .bmp or .png"),
        (".", "names no file"),
        ("link.bmp", "through a link"),
        ("passwd.bmp", "through a link"),
    ] {
        let p = world_with_heightmap(&sub, field);
        let e = World::load(&p, 1.0).unwrap_err().to_string();
        assert!(
            e.contains("world5.json") && e.contains("`heightmap`") && e.contains(why),
            "{field}: {e}"
        );
    }
}

/// A small BMP whose header claims `w × h` pixels (its data is one pixel's).
fn bmp_claiming(w: i32, h: i32) -> Vec<u8> {
    let mut bmp = Vec::new();
    GrayImage::new(1, 1)
        .write_to(&mut std::io::Cursor::new(&mut bmp), image::ImageFormat::Bmp)
        .unwrap();
    bmp[18..22].copy_from_slice(&w.to_le_bytes());
    bmp[22..26].copy_from_slice(&h.to_le_bytes());
    bmp
}

#[test]
fn huge_maps_are_refused_from_their_header_naming_the_file() {
    let d = TempDir::new("terrain-huge_maps");
    let p = d.join("big.bmp");
    std::fs::write(&p, bmp_claiming(20000, 20000)).unwrap();
    let t0 = Instant::now();
    let e = load_map(&p, &MapOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("big.bmp") && e.contains("20000×20000"), "{e}");
    // As a world's heightmap.
    std::fs::rename(&p, d.join("huge.bmp")).unwrap();
    let e = World::load(&world_with_heightmap(&d, "huge.bmp"), 1.0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("huge.bmp") && e.contains("20000×20000"), "{e}");
    // A .npy header claiming 20000 × 20000 float64 values, with none behind it.
    let p = d.join("big.npy");
    std::fs::write(&p, npy(1, &header("<f8", false, "(20000, 20000)"), &[])).unwrap();
    let e = load_map(&p, &MapOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("big.npy") && e.contains("20000×20000"), "{e}");
    assert!(t0.elapsed().as_secs() < 5, "{:?}", t0.elapsed());
}

#[cfg(unix)]
#[test]
fn terrain_files_that_are_not_regular_files_are_refused() {
    let d = TempDir::new("terrain-not_regular");
    for name in ["zero.npy", "zero.png", "world5.json"] {
        let p = d.join(name);
        std::os::unix::fs::symlink("/dev/zero", &p).unwrap();
        let e = match name {
            "world5.json" => World::load(&p, 1.0).unwrap_err(),
            _ => load_map(&p, &MapOptions::default()).unwrap_err(),
        }
        .to_string();
        assert!(e.contains(name) && e.contains("not a regular file"), "{e}");
    }
    std::fs::remove_file(d.join("world5.json")).unwrap();
    // As a world's heightmap the link is refused before it is opened: it leads out of the
    // JSON's folder.
    let p = world_with_heightmap(&d, "zero.png");
    let e = World::load(&p, 1.0).unwrap_err().to_string();
    assert!(
        e.contains("`heightmap`") && e.contains("through a link"),
        "{e}"
    );
}
