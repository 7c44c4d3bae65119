//! Bad input gets a clear error, never a panic: one test per case. Checkpoints are built by
//! mutating the fixture's tensors and re-serialising them in memory.

mod common;

use std::collections::HashMap;
use std::sync::Arc;

use common::{fixture, header_join, header_parts};
use safetensors::Dtype;
use vertiformer::Error;
use vertiformer::cpu::CpuModel;
use vertiformer::model::weights::LoadOptions;
use vertiformer::model::{Futures, History, InputSet, TensorFile, Weights};

/// A checkpoint as raw parts that a test can edit.
struct Raw {
    tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
    metadata: HashMap<String, String>,
}

impl Raw {
    fn fixture(name: &str) -> Raw {
        let bytes = std::fs::read(fixture(name)).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let mut tensors: Vec<_> = st
            .iter()
            .map(|(n, v)| {
                (
                    n.to_string(),
                    v.dtype(),
                    v.shape().to_vec(),
                    v.data().to_vec(),
                )
            })
            .collect();
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        Raw {
            tensors,
            metadata: meta.metadata().clone().unwrap_or_default(),
        }
    }

    fn weights() -> Raw {
        Raw::fixture("official_small_weights.safetensors")
    }

    fn bytes(&self) -> Vec<u8> {
        let views = self.tensors.iter().map(|(n, d, s, b)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
            )
        });
        safetensors::serialize(views, Some(self.metadata.clone())).unwrap()
    }

    fn load(&self) -> vertiformer::Result<Weights> {
        self.load_with(LoadOptions::default())
    }

    fn load_with(&self, opts: LoadOptions) -> vertiformer::Result<Weights> {
        let file = TensorFile::from_bytes(self.bytes(), "test checkpoint")?;
        Weights::from_file(&file, opts).map(|(w, _)| w)
    }

    fn remove(&mut self, name: &str) {
        self.tensors.retain(|t| t.0 != name);
    }

    fn get_mut(&mut self, name: &str) -> &mut (String, Dtype, Vec<usize>, Vec<u8>) {
        self.tensors.iter_mut().find(|t| t.0 == name).unwrap()
    }
}

fn message(e: &Error) -> String {
    let m = e.to_string();
    println!("error message: {m}");
    m
}

#[test]
fn truncated_file_is_a_format_error() {
    let bytes = std::fs::read(fixture("official_small_weights.safetensors")).unwrap();
    for cut in [0, 5, 100, bytes.len() / 2, bytes.len() - 1] {
        let e = TensorFile::from_bytes(bytes[..cut].to_vec(), "cut.safetensors").unwrap_err();
        assert!(matches!(e, Error::Format { .. }), "cut at {cut}: {e:?}");
        assert!(message(&e).contains("cut.safetensors"));
    }
}

#[test]
fn corrupt_header_is_a_format_error() {
    let mut bytes = std::fs::read(fixture("official_small_weights.safetensors")).unwrap();
    bytes[8..16].copy_from_slice(b"not json");
    let e = TensorFile::from_bytes(bytes, "corrupt.safetensors").unwrap_err();
    assert!(matches!(e, Error::Format { .. }), "{e:?}");
    message(&e);
}

#[test]
fn oversized_header_length_is_a_format_error() {
    let mut bytes = std::fs::read(fixture("official_small_weights.safetensors")).unwrap();
    bytes[..8].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
    let e = TensorFile::from_bytes(bytes, "huge.safetensors").unwrap_err();
    assert!(matches!(e, Error::Format { .. }), "{e:?}");
    assert!(message(&e).contains("header"));
}

#[test]
fn missing_tensor_is_named() {
    let mut raw = Raw::weights();
    raw.remove("transformer_decoder.layers.1.norm2.bias");
    let e = raw.load().unwrap_err();
    assert!(
        matches!(&e, Error::MissingTensor { name } if name == "transformer_decoder.layers.1.norm2.bias"),
        "{e:?}"
    );
    message(&e);
}

#[test]
fn misshaped_tensor_names_expected_and_found_shapes() {
    let mut raw = Raw::weights();
    let t = raw.get_mut("encoder.transformer_encoder.layers.0.linear2.weight");
    t.2 = vec![128, 64]; // stored transposed
    let e = raw.load().unwrap_err();
    match &e {
        Error::Shape {
            name,
            expected,
            found,
        } => {
            assert_eq!(name, "encoder.transformer_encoder.layers.0.linear2.weight");
            assert_eq!(expected, &vec![64, 128]);
            assert_eq!(found, &vec![128, 64]);
        }
        other => panic!("expected a shape error, got {other:?}"),
    }
    message(&e);
}

#[test]
fn integer_dtype_is_refused() {
    let mut raw = Raw::weights();
    let t = raw.get_mut("pre_norm.weight");
    t.1 = Dtype::I32; // same byte count as F32
    let e = raw.load().unwrap_err();
    assert!(
        matches!(&e, Error::Dtype { name, dtype, .. } if name == "pre_norm.weight" && dtype == "I32"),
        "{e:?}"
    );
    message(&e);
}

#[test]
fn tied_pair_that_differs_is_an_error() {
    let mut raw = Raw::weights();
    let t = raw.get_mut("patch_decoder.weight");
    t.3[40] ^= 0x01; // flip the lowest mantissa bit of element 10
    let e = raw.load().unwrap_err();
    assert!(matches!(&e, Error::TiedMismatch { index: 10, .. }), "{e:?}");
    assert!(message(&e).contains("patch_encoder.weight"));
}

#[test]
fn tied_pair_loads_under_either_name_and_fails_without_both() {
    for drop in ["patch_encoder.weight", "patch_decoder.weight"] {
        let mut raw = Raw::weights();
        raw.remove(drop);
        raw.load().unwrap_or_else(|e| panic!("without {drop}: {e}"));
    }
    let mut raw = Raw::weights();
    raw.remove("patch_encoder.weight");
    raw.remove("patch_decoder.weight");
    let e = raw.load().unwrap_err();
    assert!(matches!(&e, Error::MissingTensor { name } if name.contains("patch_encoder.weight")));
    message(&e);
}

#[test]
fn head_count_that_does_not_divide_d_model_is_an_error() {
    let raw = Raw::weights();
    let e = raw.load_with(LoadOptions { heads: Some(5) }).unwrap_err();
    assert!(
        matches!(&e, Error::Config { field, .. } if field == "nhead"),
        "{e:?}"
    );
    assert!(message(&e).contains("64"));
    let mut raw = Raw::weights();
    raw.metadata.insert(
        "vertiformer.config".into(),
        r#"{"d_model": 64, "nhead": 6}"#.into(),
    );
    let e = raw.load().unwrap_err();
    assert!(
        matches!(&e, Error::Config { field, .. } if field == "nhead"),
        "{e:?}"
    );
}

#[test]
fn metadata_contradicting_shapes_is_an_error() {
    let mut raw = Raw::weights();
    raw.metadata.insert(
        "vertiformer.config".into(),
        r#"{"dim_feedforward": 512, "nhead": 4}"#.into(),
    );
    let e = raw.load().unwrap_err();
    assert!(
        matches!(&e, Error::Config { field, .. } if field == "dim_feedforward"),
        "{e:?}"
    );
    // The message names the tensor whose shape disagrees.
    assert!(message(&e).contains("layers.0.linear1.weight"), "{e}");
}

#[test]
fn misspelt_metadata_fields_and_keys_are_errors_naming_the_closest_known_one() {
    let cases = [
        (
            "vertiformer.config",
            r#"{"nheads": 4}"#,
            "vertiformer.config.nheads",
            "nhead",
        ),
        (
            "vertiformer.config",
            r#"{"d_modle": 64}"#,
            "vertiformer.config.d_modle",
            "d_model",
        ),
        (
            "vertiformer.stats",
            r#"{"pose_diff_mx": [1, 1, 1, 1, 1, 1]}"#,
            "vertiformer.stats.pose_diff_mx",
            "pose_diff_max",
        ),
        (
            "vertiformer.confg",
            r#"{"nhead": 4}"#,
            "vertiformer.confg",
            "vertiformer.config",
        ),
    ];
    for (key, json, field_named, closest) in cases {
        let mut raw = Raw::weights();
        raw.metadata.remove("vertiformer.config");
        raw.metadata.insert(key.into(), json.into());
        let e = raw.load().unwrap_err();
        let m = message(&e);
        assert!(
            matches!(&e, Error::Config { field, .. } if field == field_named),
            "{key} {json}: {e:?}"
        );
        assert!(m.contains(&format!("did you mean `{closest}`")), "{m}");
    }
}

#[test]
fn statistics_outside_what_f32_normalisation_survives_are_errors() {
    let cases = [
        (
            r#"{"pose_diff_max": [1e-45, 1, 1, 1, 1, 1]}"#,
            "pose_diff_max[0]",
        ),
        (
            r#"{"pose_diff_max": [1, 1, -0.2, 1, 1, 1]}"#,
            "pose_diff_max[2]",
        ),
        (
            r#"{"pose_diff_max": [1, 1, 1, 1, 1, 1e30]}"#,
            "pose_diff_max[5]",
        ),
        (r#"{"action_std": [1, 0]}"#, "action_std[1]"),
        (r#"{"action_mean": [1e30, 0]}"#, "action_mean[0]"),
        (r#"{"patch_std": 0}"#, "patch_std[0]"),
    ];
    for (json, field_named) in cases {
        let mut raw = Raw::weights();
        raw.metadata.insert("vertiformer.stats".into(), json.into());
        let e = raw.load().unwrap_err();
        let want = format!("vertiformer.stats.{field_named}");
        assert!(
            matches!(&e, Error::Config { field, .. } if *field == want),
            "{json}: {e:?}"
        );
        message(&e);
    }
    // The bundled model's statistics pass (its scales reach 1.8e3).
    let mut raw = Raw::weights();
    raw.metadata.insert(
        "vertiformer.stats".into(),
        r#"{"pose_diff_max": [1074.3, 421.2, 171.6, 1029.9, 1453.4, 1724.1], "action_mean": [0.38, 0.0026], "action_std": [1102.3, 1838.4], "patch_mean": -0.233, "patch_std": 0.0557}"#.into(),
    );
    raw.load().unwrap();
}

#[test]
fn unknown_tensors_and_metadata_are_a_warning_not_an_error() {
    let mut raw = Raw::weights();
    raw.tensors
        .push(("extra.thing".into(), Dtype::F32, vec![2], vec![0; 8]));
    raw.metadata
        .insert("patch_encoder.weight".into(), "patch_decoder.weight".into());
    let file = TensorFile::from_bytes(raw.bytes(), "extra").unwrap();
    let (_, report) = Weights::from_file(&file, LoadOptions::default()).unwrap();
    assert_eq!(report.unknown, vec!["extra.thing".to_string()]);
    assert!(report.warnings()[0].contains("extra.thing"));
    assert!(
        report
            .ignored
            .iter()
            .any(|n| n == "encoder.img_decoder.0.weight")
    );
}

#[test]
fn torch_compile_and_data_parallel_prefixes_are_stripped() {
    let plain = Raw::weights().load().unwrap();
    let mut raw = Raw::weights();
    for (i, t) in raw.tensors.iter_mut().enumerate() {
        t.0 = match i % 3 {
            0 => format!("_orig_mod.{}", t.0),
            1 => format!("module.{}", t.0),
            _ => format!("module._orig_mod.{}", t.0),
        };
    }
    assert_eq!(raw.load().unwrap(), plain);
}

#[test]
fn half_precision_checkpoints_are_converted() {
    let plain = Raw::weights().load().unwrap();
    for dtype in [Dtype::F16, Dtype::BF16] {
        let mut raw = Raw::weights();
        for t in &mut raw.tensors {
            let vals: Vec<f32> =
                t.3.chunks(4)
                    .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                    .collect();
            t.1 = dtype;
            t.3 = vals
                .iter()
                .flat_map(|&v| match dtype {
                    Dtype::F16 => half::f16::from_f32(v).to_le_bytes(),
                    _ => half::bf16::from_f32(v).to_le_bytes(),
                })
                .collect();
        }
        let w = raw.load().unwrap();
        // Every value must be the f32 value rounded to the half type, exactly.
        let round = |v: f32| match dtype {
            Dtype::F16 => half::f16::from_f32(v).to_f32(),
            _ => half::bf16::from_f32(v).to_f32(),
        };
        let a: Vec<f32> = plain.encoder.layers[1]
            .linear1
            .weight
            .iter()
            .map(|&v| round(v))
            .collect();
        assert_eq!(w.encoder.layers[1].linear1.weight, a, "{dtype:?}");
        assert_eq!(
            w.encoder.pos,
            plain
                .encoder
                .pos
                .iter()
                .map(|&v| round(v))
                .collect::<Vec<_>>()
        );
    }
}

#[test]
fn absent_positional_encoding_is_computed_sinusoidal() {
    let plain = Raw::weights().load().unwrap();
    let mut raw = Raw::weights();
    raw.remove("encoder.pos.pe");
    let file = TensorFile::from_bytes(raw.bytes(), "no pos").unwrap();
    let (w, report) = Weights::from_file(&file, LoadOptions::default()).unwrap();
    // Computing the table is said, not silent.
    let warnings = report.warnings();
    assert!(
        warnings
            .iter()
            .any(|w| w.contains("encoder.pos.pe") && w.contains("sinusoidal")),
        "{warnings:?}"
    );
    let max = w
        .encoder
        .pos
        .iter()
        .zip(&plain.encoder.pos)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    // The fixture stores the reference's own sinusoidal table (computed in f32 by PyTorch);
    // ours is computed in f64 and rounded, so they agree to a few f32 ulps of values ≤ 1.
    assert!(max < 2e-6, "max difference {max}");
    // Without the table and without history_len in the metadata, T cannot be known.
    raw.metadata
        .insert("vertiformer.config".into(), r#"{"nhead": 4}"#.into());
    let e = raw.load().unwrap_err();
    assert!(
        matches!(&e, Error::Config { field, .. } if field == "history_len"),
        "{e:?}"
    );
}

fn golden_inputs() -> InputSet {
    InputSet::take(&TensorFile::read(&fixture("official_small_golden.safetensors")).unwrap())
        .unwrap()
}

fn small_model() -> CpuModel {
    CpuModel::new(Arc::new(Raw::weights().load().unwrap()))
}

#[test]
fn inputs_whose_batch_sizes_disagree_are_an_error() {
    let mut set = golden_inputs();
    let cfg = small_model().weights().config;
    let a = set.actions.clone();
    set.actions.shape[0] = 3;
    set.actions.data.truncate(3 * 6 * 2);
    let e = set.validate(&cfg).unwrap_err();
    assert!(
        matches!(&e, Error::Input { name, .. } if name == "actions"),
        "{e:?}"
    );
    assert!(message(&e).contains("batch"));
    // The library's flat API says the same about a slice of the wrong length.
    set.actions = a;
    let model = small_model();
    let h = History {
        batch: 4,
        patches: &set.patches.data,
        actions: &set.actions.data[..3 * 12],
        poses: &set.poses.data,
    };
    let e = model.forward(&h, &Futures::default()).unwrap_err();
    assert!(
        matches!(&e, Error::Input { name, .. } if name == "actions"),
        "{e:?}"
    );
    message(&e);
}

#[test]
fn inputs_whose_time_sizes_disagree_are_an_error() {
    let mut set = golden_inputs();
    let cfg = small_model().weights().config;
    set.poses.shape = vec![4, 5, 6];
    set.poses.data.truncate(4 * 5 * 6);
    let e = set.validate(&cfg).unwrap_err();
    assert!(
        matches!(&e, Error::Input { name, .. } if name == "poses"),
        "{e:?}"
    );
    assert!(message(&e).contains("(T)"));
    let mut set = golden_inputs();
    set.future_actions.as_mut().unwrap().shape = vec![4, 2, 3];
    let e = set.validate(&cfg).unwrap_err();
    assert!(
        matches!(&e, Error::Input { name, .. } if name == "future_actions"),
        "{e:?}"
    );
}

#[test]
fn non_finite_inputs_name_the_tensor_and_first_bad_index() {
    let cfg = small_model().weights().config;
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut set = golden_inputs();
        // patches [4, 6, 16, 16]: flat index of [2, 3, 4, 5].
        let flat = ((2 * 6 + 3) * 16 + 4) * 16 + 5;
        set.patches.data[flat] = bad;
        set.patches.data[flat + 7] = bad;
        let e = set.validate(&cfg).unwrap_err();
        assert!(
            matches!(&e, Error::NonFinite { name, index, .. } if name == "patches" && index == &vec![2, 3, 4, 5]),
            "{e:?}"
        );
        message(&e);
    }
    // Through the library API, the futures are checked too.
    let set = golden_inputs();
    let mut fa = set.future_actions.clone().unwrap().data;
    fa[7] = f32::NAN;
    let f = Futures {
        actions: Some(&fa),
        poses: None,
    };
    let e = small_model().forward(&set.history(), &f).unwrap_err();
    assert!(
        matches!(&e, Error::NonFinite { name, index, .. } if name == "future_actions" && index == &vec![1, 0, 1]),
        "{e:?}"
    );
}

#[test]
fn integer_input_tensor_is_refused() {
    let mut raw = Raw::fixture("official_small_golden.safetensors");
    raw.get_mut("actions").1 = Dtype::I32;
    let file = TensorFile::from_bytes(raw.bytes(), "inputs").unwrap();
    let e = InputSet::take(&file).unwrap_err();
    assert!(
        matches!(&e, Error::Dtype { name, .. } if name == "actions"),
        "{e:?}"
    );
    message(&e);
}

#[test]
fn context_of_another_batch_is_refused() {
    let set = golden_inputs();
    let model = small_model();
    let ctx = model.encode(&set.history()).unwrap();
    let e = model.decode(&ctx, &Futures::default(), 3).unwrap_err();
    assert!(
        matches!(&e, Error::Input { name, .. } if name == "context"),
        "{e:?}"
    );
    message(&e);
}

/// The fixture's tensors as a checkpoint of another size, from the seeded random generator,
/// without metadata (the layer counts then come from the names alone).
fn random_raw(encoder_layers: usize, decoder_layers: usize) -> Raw {
    let cfg = vertiformer::model::ModelConfig {
        encoder_layers,
        decoder_layers,
        ..vertiformer::model::Preset::Small.config()
    };
    let ck = vertiformer::model::random::checkpoint(&cfg, 7);
    let tensors = ck
        .tensors
        .into_iter()
        .map(|(n, t)| {
            let bytes = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
            (n, Dtype::F32, t.shape, bytes)
        })
        .collect();
    Raw {
        tensors,
        metadata: HashMap::new(),
    }
}

#[test]
fn a_layer_missing_one_tensor_is_an_error_not_a_shorter_model() {
    // Without metadata the layer count came from the first missing linear1.weight: dropping
    // that tensor of decoder layer 1 of three ran a one-layer decoder.
    let mut raw = random_raw(2, 3);
    assert_eq!(raw.load().unwrap().decoder_layers.len(), 3);
    raw.remove("transformer_decoder.layers.1.linear1.weight");
    let e = raw.load().unwrap_err();
    assert!(
        matches!(&e, Error::MissingTensor { name } if name == "transformer_decoder.layers.1.linear1.weight"),
        "{e:?}"
    );
    message(&e);
}

#[test]
fn a_whole_middle_layer_missing_is_an_error_naming_it() {
    let mut raw = random_raw(3, 2);
    raw.tensors
        .retain(|t| !t.0.starts_with("encoder.transformer_encoder.layers.1."));
    let e = raw.load().unwrap_err();
    assert!(
        matches!(&e, Error::MissingTensor { name } if name.starts_with("encoder.transformer_encoder.layers.1.") && name.contains("layer 2")),
        "{e:?}"
    );
    message(&e);
}

#[test]
fn a_typo_in_a_layer_zero_name_is_an_error() {
    let mut raw = random_raw(2, 2);
    raw.get_mut("encoder.transformer_encoder.layers.0.linear1.weight")
        .0 = "encoder.transformer_encoder.layers.0.linear1.wieght".into();
    let e = raw.load().unwrap_err();
    assert!(
        matches!(&e, Error::MissingTensor { name } if name == "encoder.transformer_encoder.layers.0.linear1.weight"),
        "{e:?}"
    );
    // One flipped header byte in a layer index ("layers.0" → "layers.8") is a gap.
    let mut raw = random_raw(2, 2);
    raw.get_mut("transformer_decoder.layers.0.norm3.bias").0 =
        "transformer_decoder.layers.8.norm3.bias".into();
    let e = raw.load().unwrap_err();
    assert!(
        matches!(&e, Error::MissingTensor { name } if name.starts_with("transformer_decoder.layers.2.")),
        "{e:?}"
    );
}

#[test]
fn zero_encoder_or_decoder_layers_is_an_error() {
    for (prefix, field) in [
        ("encoder.transformer_encoder.layers.", "encoder_layers"),
        ("transformer_decoder.layers.", "decoder_layers"),
    ] {
        let mut raw = Raw::weights();
        raw.tensors.retain(|t| !t.0.starts_with(prefix));
        let e = raw.load().unwrap_err();
        assert!(
            matches!(&e, Error::Config { field: f, .. } if f == field),
            "{prefix}: {e:?}"
        );
        message(&e);
    }
}

#[test]
fn a_learned_positional_table_that_is_missing_is_an_error() {
    let mut raw = Raw::weights();
    raw.remove("encoder.pos.pe");
    raw.metadata.insert(
        "vertiformer.config".into(),
        r#"{"nhead": 4, "history_len": 6, "pos_encoding": "learned"}"#.into(),
    );
    let e = raw.load().unwrap_err();
    assert!(
        matches!(&e, Error::MissingTensor { name } if name.starts_with("encoder.pos.pe") && name.contains("learned")),
        "{e:?}"
    );
    message(&e);
}

#[test]
fn a_renamed_positional_table_is_an_error_not_a_computed_one() {
    let mut raw = Raw::weights();
    raw.get_mut("encoder.pos.pe").0 = "encoder.pos.qe".into();
    raw.metadata.insert(
        "vertiformer.config".into(),
        r#"{"nhead": 4, "history_len": 6}"#.into(),
    );
    let e = raw.load().unwrap_err();
    assert!(
        matches!(&e, Error::MissingTensor { name } if name.contains("encoder.pos.qe")),
        "{e:?}"
    );
    message(&e);
}

#[test]
fn non_finite_weights_name_the_tensor_and_first_bad_index() {
    for bad in [f32::NAN, f32::INFINITY] {
        let mut raw = Raw::weights();
        let t = raw.get_mut("transformer_decoder.layers.1.linear2.weight");
        // [64, 128]: flat index of [3, 17].
        let flat = 3 * 128 + 17;
        t.3[flat * 4..flat * 4 + 4].copy_from_slice(&bad.to_le_bytes());
        let e = raw.load().unwrap_err();
        assert!(
            matches!(&e, Error::NonFiniteWeight { name, index, .. } if name == "transformer_decoder.layers.1.linear2.weight" && index == &vec![3, 17]),
            "{e:?}"
        );
        message(&e);
    }
}

#[test]
fn finite_inputs_that_overflow_are_an_error_naming_the_output() {
    let engine = vertiformer::Engine::new(
        Arc::new(Raw::weights().load().unwrap()),
        vertiformer::Backend::Cpu,
    )
    .unwrap();
    for which in ["patches", "future_actions"] {
        let mut set = golden_inputs();
        match which {
            "patches" => set.patches.data.iter_mut().for_each(|v| *v = 1e38),
            _ => set
                .future_actions
                .as_mut()
                .unwrap()
                .data
                .iter_mut()
                .for_each(|v| *v = f32::MAX),
        }
        set.validate(engine.config()).unwrap();
        let f = set.futures(vertiformer::Task::Fkd).unwrap();
        let e = engine.forward(&set.history(), &f).unwrap_err();
        assert!(
            matches!(&e, Error::NonFiniteOutput { name, cause, .. } if name.starts_with("pred_") && cause.contains(which)),
            "{which}: {e:?}"
        );
        message(&e);
        // The decode alone says the same.
        let ctx = engine.encode(&set.history()).unwrap();
        let e = engine.decode(&ctx, &f, set.history().batch).unwrap_err();
        assert!(matches!(e, Error::NonFiniteOutput { .. }), "{e:?}");
    }
}

#[test]
fn a_device_or_directory_is_not_read_as_a_checkpoint() {
    for path in ["/dev/zero", "/tmp"] {
        let path = std::path::Path::new(path);
        if !path.exists() {
            continue;
        }
        let e = TensorFile::read(path).unwrap_err();
        assert!(
            matches!(&e, Error::Input { reason, .. } if reason.contains("not a regular file")),
            "{e:?}"
        );
        message(&e);
    }
}

#[test]
fn an_unknown_input_tensor_is_an_error_listing_the_known_ones() {
    let set = golden_inputs();
    let mut tensors = vec![
        ("patches".to_string(), set.patches.clone()),
        ("actions".to_string(), set.actions.clone()),
        ("poses".to_string(), set.poses.clone()),
    ];
    // `future_action`, a typo, would have silently run the BC task.
    tensors.push(("future_action".into(), set.future_actions.clone().unwrap()));
    let bytes = vertiformer::model::tensors::to_bytes(&tensors, None).unwrap();
    let file = TensorFile::from_bytes(bytes, "typo.safetensors").unwrap();
    let e = InputSet::from_file(&file).unwrap_err();
    assert!(
        matches!(&e, Error::Input { name, reason } if name == "future_action" && reason.contains("future_actions")),
        "{e:?}"
    );
    message(&e);
}

#[test]
fn an_input_of_the_wrong_rank_says_so() {
    let mut set = golden_inputs();
    set.patches.shape = vec![24, 16, 16];
    let cfg = small_model().weights().config;
    let e = set.validate(&cfg).unwrap_err();
    assert!(
        matches!(&e, Error::Input { name, reason } if name == "patches" && reason.contains("rank 3") && reason.contains("rank 4")),
        "{e:?}"
    );
    message(&e);
}

fn offsets(v: &serde_json::Value) -> (u64, u64) {
    let o = v["data_offsets"].as_array().unwrap();
    (o[0].as_u64().unwrap(), o[1].as_u64().unwrap())
}

#[test]
fn header_faults_name_the_tensors_at_fault() {
    let bytes = std::fs::read(fixture("official_small_weights.safetensors")).unwrap();
    let (header, data) = header_parts(&bytes);
    let victim = "encoder.mid_norm.weight";
    let (_, end) = offsets(&header[victim]);
    let next = header
        .iter()
        .filter(|(k, _)| *k != "__metadata__")
        .find(|(_, v)| offsets(v).0 == end)
        .map(|(k, _)| k.clone())
        .unwrap();

    // A hole of 4 bytes after the victim: both neighbours are named.
    let mut h = header.clone();
    for (k, v) in h.iter_mut() {
        if k == "__metadata__" {
            continue;
        }
        let (s, e) = offsets(v);
        if s >= end {
            v["data_offsets"] = serde_json::json!([s + 4, e + 4]);
        }
    }
    let mut d = data.clone();
    d.splice(end as usize..end as usize, [0u8; 4]);
    let e = TensorFile::from_bytes(header_join(&h, &d), "hole").unwrap_err();
    let m = message(&e);
    assert!(
        m.contains(victim) && m.contains(&next) && m.contains("4 bytes"),
        "{m}"
    );

    // A shape that disagrees with its byte range names the tensor, not "invalid shape".
    let mut h = header.clone();
    h[victim]["shape"] = serde_json::json!([65]);
    let m = message(&TensorFile::from_bytes(header_join(&h, &data), "shape").unwrap_err());
    assert!(m.contains(victim) && m.contains("[65]"), "{m}");

    // An unknown dtype, and a dtype whose size disagrees.
    for (dtype, says) in [("F31", "not a safetensors dtype"), ("F16", "take")] {
        let mut h = header.clone();
        h[victim]["dtype"] = serde_json::json!(dtype);
        let m = message(&TensorFile::from_bytes(header_join(&h, &data), "dtype").unwrap_err());
        assert!(m.contains(victim) && m.contains(says), "{dtype}: {m}");
    }

    // A truncated data section names the last tensor.
    let m = message(
        &TensorFile::from_bytes(header_join(&header, &data[..data.len() - 8]), "cut").unwrap_err(),
    );
    assert!(m.contains("truncated"), "{m}");
}

#[test]
fn a_checkpoint_is_judged_by_its_header_before_its_body_is_read() {
    // Sparse files of zeros just under the 8 GiB cap: a header length of 0, then a header
    // claiming a tensor far past the end. Reading either whole would take 8 GB; the header
    // alone refuses them (the time bound catches a whole read, not a performance target).
    let d = common::TempDir::new("bad_inputs-sparse");
    let size = (8u64 << 30) - 4096;
    let zeros = d.join("zeros.safetensors");
    std::fs::File::create(&zeros)
        .unwrap()
        .set_len(size)
        .unwrap();
    let claims = d.join("claims.safetensors");
    let header = br#"{"x":{"dtype":"F32","shape":[4],"data_offsets":[0,16]}}"#;
    let mut head = (header.len() as u64).to_le_bytes().to_vec();
    head.extend_from_slice(header);
    std::fs::write(&claims, &head).unwrap();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&claims)
        .unwrap()
        .set_len(size)
        .unwrap();
    for (path, says) in [(&zeros, "not valid JSON"), (&claims, "")] {
        let t0 = std::time::Instant::now();
        let e = TensorFile::read(path).unwrap_err();
        let m = message(&e);
        assert!(matches!(e, Error::Format { .. }), "{e:?}");
        assert!(m.contains(says), "{m}");
        assert!(
            t0.elapsed().as_secs() < 2,
            "{:?}: read the body?",
            t0.elapsed()
        );
    }
}
