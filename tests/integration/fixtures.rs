//! Every committed golden fixture (PyTorch reference outputs) must verify,
//! through the same code path as `autoselect verify`.

use crate::common;

use std::path::{Path, PathBuf};

use autoselect::io::case::{self, Case};
use autoselect::Model;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn models() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(fixtures())
        .expect("fixtures/ is committed")
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("weights.safetensors").is_file())
        .collect();
    dirs.sort();
    dirs
}

fn cases(dir: &Path) -> Vec<PathBuf> {
    let mut cases: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".case.safetensors"))
        .collect();
    cases.sort();
    cases
}

#[test]
fn every_fixture_verifies() {
    let mut failures = Vec::new();
    let mut checked = 0;
    for dir in models() {
        let model = Model::load(dir.join("weights.safetensors")).unwrap();
        let mut ws = model.workspace();
        for path in cases(&dir) {
            let case = Case::load(&path).unwrap();
            let report = case::verify(&model, &case, &mut ws).unwrap();
            assert!(
                !report.checks.is_empty(),
                "{} holds no expected outputs",
                path.display()
            );
            for check in report.checks.iter().filter(|c| !c.passed) {
                failures.push(format!(
                    "{}: {} max error {}",
                    path.display(),
                    check.name,
                    check.max_abs_error
                ));
            }
            checked += 1;
        }
    }
    assert!(checked >= 20, "only {checked} cases found");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Each shipped model (`weights/X.safetensors`) reproduces the golden case
/// PyTorch exported from it on a held-out KITTI frame
/// (`fixtures/shipped/X.case.safetensors`).
#[test]
fn shipped_models_reproduce_their_golden_cases() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut checked = 0;
    for entry in std::fs::read_dir(root.join("weights")).unwrap() {
        let weights = entry.unwrap().path();
        if weights.extension().is_none_or(|e| e != "safetensors") {
            continue;
        }
        let name = weights.file_stem().unwrap().to_string_lossy().into_owned();
        let case_path = fixtures()
            .join("shipped")
            .join(format!("{name}.case.safetensors"));
        assert!(
            case_path.is_file(),
            "shipped model {name} has no golden case"
        );
        let model = Model::load(&weights).unwrap();
        let case = Case::load(&case_path).unwrap();
        let report = case::verify(&model, &case, &mut model.workspace()).unwrap();
        assert!(
            report.checks.iter().any(|c| c.name == "out.match"),
            "{name}: no expected matches"
        );
        let failed: Vec<_> = report.checks.iter().filter(|c| !c.passed).collect();
        assert!(failed.is_empty(), "{name}: {failed:?}");
        checked += 1;
    }
    assert!(checked >= 9, "only {checked} shipped models");
}

#[test]
fn fixtures_cover_the_contract() {
    let names: Vec<String> = models()
        .iter()
        .map(|d| d.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    let loaded: Vec<Model> = models()
        .iter()
        .map(|d| Model::load(d.join("weights.safetensors")).unwrap())
        .collect();
    use autoselect::{Branch, SelectionKind};
    for branch in Branch::ALL {
        assert!(
            loaded
                .iter()
                .any(|m| m.branches().len() == 1 && m.has_branch(branch)),
            "{branch:?} alone"
        );
    }
    assert!(
        loaded.iter().any(|m| m.branches().len() == 4),
        "all branches together"
    );
    for kind in [
        SelectionKind::Frame,
        SelectionKind::Instance,
        SelectionKind::None,
    ] {
        assert!(
            loaded.iter().any(|m| m.selection_kind() == kind),
            "{kind:?} selection"
        );
    }
    assert!(
        loaded
            .iter()
            .any(|m| m.resnet_layout() == Some(vec![2, 2, 2, 2])),
        "ResNet-18 layout"
    );
    assert!(
        loaded
            .iter()
            .any(|m| m.resnet_layout() == Some(vec![3, 4, 6, 3])),
        "ResNet-34 layout"
    );
    assert!(
        loaded
            .iter()
            .any(|m| m.feature_width() == 128 && m.gnn_widths().len() == 4),
        "paper widths D = 128, L = 4 in {names:?}"
    );
    assert!(
        loaded
            .iter()
            .any(|m| m.gnn_widths().windows(2).any(|w| w[0] != w[1])),
        "GNN widths that change"
    );
    use autoselect::{SelectionGates, Version};
    assert!(
        loaded.iter().any(|m| m.version() == Version::V1),
        "version 1"
    );
    let geometry: Vec<Vec<bool>> = loaded.iter().map(|m| m.gnn_geometry_layers()).collect();
    assert!(
        geometry.iter().any(|g| g.iter().all(|&l| l)),
        "geometric edge features on every layer"
    );
    assert!(
        geometry
            .iter()
            .any(|g| g.contains(&true) && g.contains(&false) && g[0]),
        "geometric edge features on some layers, the first among them"
    );
    assert!(
        geometry.iter().any(|g| g.last() == Some(&true) && !g[0]),
        "geometric edge features on the last layer only"
    );
    assert!(
        loaded
            .iter()
            .any(|m| m.version() == Version::V2
                && m.config().selection_gates == SelectionGates::Births),
        "births gating"
    );
}

/// The version-2 cases exercise what the contract's section 2 and 5 add:
/// `out.geo` is compared, thetas lie beyond 3 pi and below -3 pi, and
/// tracklets with a single box (`p = L`) are among the pairs; with births
/// gating some dropped detection is matched.
#[test]
fn version_2_cases_cover_geometry_and_wrapping() {
    let (mut geo_cases, mut single_box) = (0, 0);
    let (mut above, mut below) = (false, false);
    let mut dropped_matched = false;
    for dir in models() {
        let model = Model::load(dir.join("weights.safetensors")).unwrap();
        if model.version() != autoselect::Version::V2 {
            continue;
        }
        for path in cases(&dir) {
            let (t, _) = common::read_tensors(&path);
            let Some((shape, _)) = t.get("out.geo") else {
                continue;
            };
            let n = shape[1];
            geo_cases += 1;
            let lens = &t["trk.len"].1;
            let h = t["trk.box3d"].0[1];
            if n > 0 {
                single_box += lens.iter().filter(|&&l| l == 1.0).count();
            }
            let mut thetas: Vec<f64> = t["det.box3d"].1.chunks_exact(8).map(|b| b[6]).collect();
            for (i, &len) in lens.iter().enumerate() {
                for r in 0..len as usize {
                    thetas.push(t["trk.box3d"].1[(i * h + r) * 8 + 6]);
                }
            }
            above |= thetas.iter().any(|&v| v > 3.0 * std::f64::consts::PI);
            below |= thetas.iter().any(|&v| v < -3.0 * std::f64::consts::PI);
            if model.config().selection_gates == autoselect::SelectionGates::Births {
                let keep = &t["out.keep"].1;
                dropped_matched |= t["out.match"]
                    .1
                    .chunks_exact(2)
                    .any(|p| keep[p[1] as usize] == 0.0);
            }
        }
    }
    assert!(geo_cases >= 8, "only {geo_cases} cases with out.geo");
    assert!(single_box >= 3, "tracklets with T_i = 1: {single_box}");
    assert!(above && below, "thetas beyond +-3 pi");
    assert!(
        dropped_matched,
        "births gating never matched a dropped detection"
    );
}

/// A stock torchvision `resnet34()` state_dict without `fc`, under the
/// `appearance2d.backbone.` prefix, must load: the names and shapes come
/// from torchvision itself (tools/reference/check_torchvision.py).
#[test]
fn torchvision_resnet34_names_load() {
    let text = std::fs::read_to_string(fixtures().join("torchvision_resnet34_names.json")).unwrap();
    let entries = parse_names(&text);
    assert_eq!(
        entries
            .iter()
            .filter(|(n, _, _)| n.ends_with("num_batches_tracked"))
            .count(),
        36
    );
    // A motion3d + appearance2d model whose generated backbone is replaced
    // wholesale by tensors with torchvision's names and shapes.
    let spec = common::Spec {
        appearance3d: None,
        motion2d: None,
        appearance2d: Some((vec![64, 128, 256, 512], vec![3, 4, 6, 3], 8)),
        ..common::Spec::narrow()
    };
    let mut tensors = common::model_tensors(&spec, 2);
    tensors.retain(|(n, _, _)| !n.starts_with("appearance2d.backbone."));
    let mut rng = common::Rng::new(3);
    let mut counters = Vec::new();
    for (name, shape, dtype) in &entries {
        let full = format!("appearance2d.backbone.{name}");
        if dtype == "I64" {
            counters.push(full);
            continue;
        }
        let len = shape.iter().product();
        let values = if name.ends_with("running_var") {
            rng.vec_f32(len, 0.5, 1.5)
        } else {
            rng.vec_f32(len, -0.05, 0.05)
        };
        tensors.push((full, shape.clone(), values));
    }
    let bytes =
        common::serialize_with_counters(&tensors, &counters, Some(common::metadata("frame")));
    let model = Model::from_bytes(bytes, "torchvision-resnet34").unwrap();
    assert_eq!(model.resnet_layout(), Some(vec![3, 4, 6, 3]));
    assert!(model.has_branch(autoselect::Branch::Appearance2d));
}

/// Reads the `[{"name": .., "shape": [..], "dtype": ..}, ...]` list.
fn parse_names(text: &str) -> Vec<(String, Vec<usize>, String)> {
    let field = |entry: &str, key: &str| -> String {
        let start = entry.find(&format!("\"{key}\"")).unwrap() + key.len() + 2;
        let rest = entry[start..].trim_start_matches([' ', ':']);
        if let Some(rest) = rest.strip_prefix('"') {
            rest[..rest.find('"').unwrap()].to_string()
        } else {
            rest[..rest.find(']').unwrap() + 1].to_string()
        }
    };
    text.split('{')
        .skip(1)
        .map(|entry| {
            let shape = field(entry, "shape");
            let dims = shape
                .trim_matches(['[', ']'])
                .split(',')
                .filter(|s| !s.trim().is_empty())
                .map(|s| s.trim().parse().unwrap())
                .collect();
            (field(entry, "name"), dims, field(entry, "dtype"))
        })
        .collect()
}

/// A case expecting geometric edge features, verified against a model
/// without them (same branch and GNN widths, version 1), is an error naming
/// `out.geo`, not a skipped check.
#[test]
fn geometric_expectations_need_a_geometric_model() {
    let v1 = Model::load(fixtures().join("motion3d_frame/weights.safetensors")).unwrap();
    let case = Case::load(&fixtures().join("v2_geo_motion3d_frame/main.case.safetensors")).unwrap();
    let error = case::verify(&v1, &case, &mut v1.workspace())
        .err()
        .unwrap()
        .to_string();
    assert!(error.contains("out.geo"), "{error}");
}
