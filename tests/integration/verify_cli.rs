//! `autoselect verify` as a user runs it: exit 0 on a good export, 1 with
//! the failing output named when a value is off, 2 with the file named when
//! a file is malformed.

use crate::common::Scratch;
use std::path::{Path, PathBuf};
use std::process::Command;

use safetensors::tensor::TensorView;
use safetensors::SafeTensors;

fn fixture(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(path)
}

fn verify(weights: &Path, case: &Path) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_autoselect"))
        .args(["verify", "--weights"])
        .arg(weights)
        .arg("--case")
        .arg(case)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code().unwrap(), text)
}

/// Rewrites one f32 tensor of a safetensors file through `edit`.
fn rewrite(source: &Path, target: &Path, tensor: &str, edit: impl Fn(&mut [f32])) {
    let bytes = std::fs::read(source).unwrap();
    let parsed = SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut owned: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = parsed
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
    let entry = owned.iter_mut().find(|(n, ..)| n == tensor).unwrap();
    let mut values: Vec<f32> = entry
        .3
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    edit(&mut values);
    entry.3 = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let views: Vec<(String, TensorView)> = owned
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    std::fs::write(
        target,
        safetensors::serialize(views, header.metadata().clone()).unwrap(),
    )
    .unwrap();
}

#[test]
fn a_good_export_passes() {
    let (code, text) = verify(
        &fixture("all_r34_frame/weights.safetensors"),
        &fixture("all_r34_frame/main.case.safetensors"),
    );
    assert_eq!(code, 0, "{text}");
    for name in [
        "out.trk.motion3d",
        "out.det.appearance2d",
        "out.tau",
        "out.keep",
        "out.affinity",
        "out.match",
    ] {
        assert!(
            text.lines()
                .any(|l| l.contains(name) && l.ends_with("pass")),
            "{name} missing in\n{text}"
        );
    }
}

#[test]
fn a_wrong_expected_value_fails_naming_the_output() {
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let case = dir.join("bad.case.safetensors");
    rewrite(
        &fixture("paper_frame/main.case.safetensors"),
        &case,
        "out.det.motion2d",
        |v| v[3] += 0.01,
    );
    let (code, text) = verify(&fixture("paper_frame/weights.safetensors"), &case);
    assert_eq!(code, 1, "{text}");
    let line = text
        .lines()
        .find(|l| l.contains("out.det.motion2d"))
        .unwrap();
    assert!(line.ends_with("FAIL"), "{line}");
    assert!(
        text.lines().filter(|l| l.ends_with("FAIL")).count() == 1,
        "{text}"
    );
}

#[test]
fn a_corrupted_weight_changes_outputs_and_fails() {
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let weights = dir.join("weights.safetensors");
    rewrite(
        &fixture("motion3d_frame/weights.safetensors"),
        &weights,
        "gnn.edges.1.2.bias",
        |v| v[0] += 3.0,
    );
    let (code, text) = verify(&weights, &fixture("motion3d_frame/main.case.safetensors"));
    assert_eq!(code, 1, "{text}");
    assert!(
        text.lines()
            .any(|l| l.contains("out.affinity") && l.ends_with("FAIL")),
        "{text}"
    );
}

#[test]
fn malformed_files_exit_2_naming_the_problem() {
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let truncated = dir.join("truncated.safetensors");
    let bytes = std::fs::read(fixture("motion3d_frame/weights.safetensors")).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let (code, text) = verify(&truncated, &fixture("motion3d_frame/main.case.safetensors"));
    assert_eq!(code, 2, "{text}");
    assert!(
        text.contains("truncated.safetensors") && text.contains("not a valid safetensors file"),
        "{text}"
    );

    let nan = dir.join("nan.safetensors");
    rewrite(
        &fixture("motion3d_frame/weights.safetensors"),
        &nan,
        "motion3d.lstm.weight_hh_l1",
        |v| v[7] = f32::NAN,
    );
    let (code, text) = verify(&nan, &fixture("motion3d_frame/main.case.safetensors"));
    assert_eq!(code, 2, "{text}");
    assert!(
        text.contains("motion3d.lstm.weight_hh_l1") && text.contains("non-finite"),
        "{text}"
    );

    // A case made for another model: its expected branch does not exist here.
    let (code, text) = verify(
        &fixture("motion3d_frame/weights.safetensors"),
        &fixture("motion2d_instance/main.case.safetensors"),
    );
    assert_ne!(code, 0, "{text}");
}
