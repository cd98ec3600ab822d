//! The loader must reject every malformed weights file with an error that
//! names the problem, and never panic.

use crate::common::{metadata, model_tensors, serialize, Spec, Tensors};
use autoselect::Model;

fn load_error(bytes: Vec<u8>) -> String {
    match Model::from_bytes(bytes, "bad.safetensors") {
        Ok(_) => panic!("a malformed file was accepted"),
        Err(e) => e.to_string(),
    }
}

fn valid() -> (Tensors, Vec<u8>) {
    let spec = Spec::narrow();
    let tensors = model_tensors(&spec, 7);
    let bytes = serialize(&tensors, Some(metadata("frame")));
    (tensors, bytes)
}

fn assert_mentions(error: &str, needles: &[&str]) {
    for needle in needles {
        assert!(
            error.contains(needle),
            "error `{error}` does not mention `{needle}`"
        );
    }
}

#[test]
fn the_valid_file_loads() {
    let model = Model::from_bytes(valid().1, "good").unwrap();
    assert_eq!(model.feature_width(), 32);
    assert_eq!(model.resnet_layout(), Some(vec![2, 2, 2, 2]));
    assert_eq!(model.gnn_widths(), vec![16, 12]);
}

#[test]
fn empty_truncated_and_garbage_files_are_format_errors() {
    let (_, bytes) = valid();
    assert_mentions(
        &load_error(Vec::new()),
        &["bad.safetensors", "not a valid safetensors file"],
    );
    assert_mentions(
        &load_error(bytes[..bytes.len() - 3].to_vec()),
        &["not a valid safetensors file"],
    );
    assert_mentions(
        &load_error(bytes[..20].to_vec()),
        &["not a valid safetensors file"],
    );
    let mut garbage = bytes.clone();
    garbage[8..40].copy_from_slice(&[b'#'; 32]);
    assert_mentions(&load_error(garbage), &["not a valid safetensors file"]);
    let mut oversized = bytes.clone();
    oversized[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    assert_mentions(&load_error(oversized), &["not a valid safetensors file"]);
    let mut too_long = bytes;
    too_long[..8].copy_from_slice(&(1u64 << 40).to_le_bytes());
    assert_mentions(&load_error(too_long), &["not a valid safetensors file"]);
}

#[test]
fn offsets_out_of_range_are_rejected() {
    let header = r#"{"x.weight":{"dtype":"F32","shape":[2],"data_offsets":[0,800]}}"#;
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(&[0u8; 8]);
    assert_mentions(&load_error(bytes), &["not a valid safetensors file"]);
}

#[test]
fn missing_tensor_is_named() {
    let (mut tensors, _) = valid();
    tensors.retain(|(n, _, _)| n != "gnn.edges.1.2.bias");
    assert_mentions(
        &load_error(serialize(&tensors, Some(metadata("frame")))),
        &["missing tensor `gnn.edges.1.2.bias`"],
    );
}

#[test]
fn unexpected_tensor_is_named() {
    let (mut tensors, _) = valid();
    tensors.push(("gnn.layers.0.extra".into(), vec![1], vec![0.0]));
    assert_mentions(
        &load_error(serialize(&tensors, Some(metadata("frame")))),
        &["unexpected tensor `gnn.layers.0.extra`"],
    );
}

#[test]
fn shape_that_does_not_chain_is_named() {
    let (mut tensors, _) = valid();
    let gnn = tensors
        .iter_mut()
        .find(|(n, _, _)| n == "gnn.layers.1.self.weight")
        .unwrap();
    gnn.1 = vec![12, 15];
    gnn.2.truncate(12 * 15);
    assert_mentions(
        &load_error(serialize(&tensors, Some(metadata("frame")))),
        &["`gnn.layers.1.self.weight`", "[12, 15]", "expected [_, 16]"],
    );
}

#[test]
fn wrong_dtype_is_named() {
    let (_, bytes) = valid();
    let text = String::from_utf8_lossy(&bytes).into_owned();
    // Relabel one F32 tensor as I32 (same byte size, so offsets stay valid).
    let key = "\"motion3d.mlp.0.bias\":{\"dtype\":\"F32\"";
    let at = text.find(key).expect("tensor in header") + key.len() - 4;
    let mut bytes = bytes;
    bytes[at..at + 3].copy_from_slice(b"I32");
    assert_mentions(
        &load_error(bytes),
        &["`motion3d.mlp.0.bias`", "I32", "expected F32"],
    );
}

#[test]
fn non_finite_weight_is_rejected_with_its_index() {
    let (mut tensors, _) = valid();
    let t = tensors
        .iter_mut()
        .find(|(n, _, _)| n == "appearance3d.head.3.weight")
        .unwrap();
    t.2[5] = f32::NAN;
    assert_mentions(
        &load_error(serialize(&tensors, Some(metadata("frame")))),
        &["`appearance3d.head.3.weight`", "non-finite", "index 5"],
    );
}

#[test]
fn metadata_problems_name_the_key() {
    let (tensors, _) = valid();
    let mut meta = metadata("frame");
    meta.remove("format");
    assert_mentions(
        &load_error(serialize(&tensors, Some(meta))),
        &["`format`", "missing"],
    );
    assert_mentions(
        &load_error(serialize(&tensors, None)),
        &["`format`", "missing"],
    );
    let mut meta = metadata("frame");
    meta.insert("selection".into(), "sometimes".into());
    assert_mentions(
        &load_error(serialize(&tensors, Some(meta))),
        &["`selection`", "sometimes"],
    );
    let mut meta = metadata("frame");
    meta.insert("max_age".into(), "two".into());
    assert_mentions(
        &load_error(serialize(&tensors, Some(meta))),
        &["`max_age`", "two"],
    );
    let mut meta = metadata("frame");
    meta.insert("version".into(), "3".into());
    assert_mentions(
        &load_error(serialize(&tensors, Some(meta))),
        &["`version`", "expected `1` or `2`", "`3`"],
    );
}

/// Version 2 (MODEL.md section 1): its keys and geometric edge columns are
/// errors naming them in a version-1 file, and load in a version-2 one.
#[test]
fn version_2_features_need_a_version_2_file() {
    let (tensors, _) = valid();
    for (key, value) in [("selection_gates", "births"), ("report_score", "detection")] {
        let mut meta = metadata("frame");
        meta.insert(key.into(), value.into());
        assert_mentions(
            &load_error(serialize(&tensors, Some(meta.clone()))),
            &[&format!("`{key}`"), "version-2 key in a version-1 file"],
        );
        meta.insert("version".into(), "2".into());
        Model::from_bytes(serialize(&tensors, Some(meta)), "v2").unwrap();
    }
    let mut meta = metadata("frame");
    meta.insert("version".into(), "2".into());
    meta.insert("selection_gates".into(), "sometimes".into());
    assert_mentions(
        &load_error(serialize(&tensors, Some(meta))),
        &["`selection_gates`", "sometimes", "all, births"],
    );
    // report_score = lambda needs instance selection.
    let mut meta = metadata("frame");
    meta.insert("version".into(), "2".into());
    meta.insert("report_score".into(), "lambda".into());
    assert_mentions(
        &load_error(serialize(&tensors, Some(meta))),
        &["`report_score`", "instance selection", "frame"],
    );

    // The first GNN edge layer widened by the 10 geometry columns.
    let mut geometric = tensors.clone();
    let (_, shape, values) = geometric
        .iter_mut()
        .find(|(n, _, _)| n == "gnn.edges.0.0.weight")
        .unwrap();
    let (rows, cols) = (shape[0], shape[1]);
    *values = (0..rows * (cols + 10))
        .map(|k| (k % 7) as f32 * 0.01)
        .collect();
    shape[1] = cols + 10;
    assert_mentions(
        &load_error(serialize(&geometric, Some(metadata("frame")))),
        &["`gnn.edges.0.0.weight`", "version-1", "geometric"],
    );
    let mut meta = metadata("frame");
    meta.insert("version".into(), "2".into());
    let model = Model::from_bytes(serialize(&geometric, Some(meta.clone())), "v2").unwrap();
    assert_eq!(model.gnn_geometry_layers(), vec![true, false]);
    assert_eq!(model.version(), autoselect::Version::V2);
    // Neither D_l nor D_l + 10 columns.
    let (_, shape, values) = geometric
        .iter_mut()
        .find(|(n, _, _)| n == "gnn.edges.0.0.weight")
        .unwrap();
    shape[1] = cols + 3;
    values.truncate(rows * (cols + 3));
    assert_mentions(
        &load_error(serialize(&geometric, Some(meta))),
        &["`gnn.edges.0.0.weight`"],
    );
}

#[test]
fn selection_head_must_match_the_metadata() {
    let (tensors, _) = valid();
    // Frame-level tensors under `selection = none` are not part of that model.
    assert_mentions(
        &load_error(serialize(&tensors, Some(metadata("none")))),
        &["unexpected tensor `select.frame.0.bias`"],
    );
    assert_mentions(
        &load_error(serialize(&tensors, Some(metadata("instance")))),
        &["missing tensor `select.instance.0.weight`"],
    );
}

#[test]
fn zero_std_normaliser_is_rejected() {
    let (mut tensors, _) = valid();
    tensors
        .iter_mut()
        .find(|(n, _, _)| n == "norm.box3d.std")
        .unwrap()
        .2[3] = 0.0;
    assert_mentions(
        &load_error(serialize(&tensors, Some(metadata("frame")))),
        &["`norm.box3d.std`", "index 3"],
    );
}

#[test]
fn a_file_on_disk_is_memory_mapped_and_a_missing_one_names_the_path() {
    let scratch = crate::common::Scratch::new();
    let dir = scratch.dir();
    let path = dir.join("model.safetensors");
    std::fs::write(&path, valid().1).unwrap();
    assert_eq!(Model::load(&path).unwrap().feature_width(), 32);
    let missing = dir.join("absent.safetensors");
    let error = Model::load(&missing).err().unwrap().to_string();
    assert_mentions(&error, &["absent.safetensors"]);
}
