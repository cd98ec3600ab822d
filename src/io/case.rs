//! Golden case files (MODEL.md section 8): one frame's inputs and the
//! outputs a PyTorch reference computed for them, and the comparison of the
//! engine's outputs against those expectations. `autoselect verify` and the
//! fixture tests both go through [`verify`].

use std::path::Path;

use crate::engine::gnn::GEOMETRY_WIDTH;
use crate::engine::model::{Branch, Model, NetworkInputs, Workspace, BOX2D, BOX3D};
use crate::engine::selection::SelectionKind;
use crate::engine::weights::TensorFile;
use crate::error::{Error, Result};
use crate::limits;

/// Absolute part of the contract's tolerance `|a - b| <= 1e-4 + 1e-3 |b|`.
pub const ABS_TOLERANCE: f64 = 1e-4;
/// Relative part of the contract's tolerance.
pub const REL_TOLERANCE: f64 = 1e-3;
/// A keep decision within this distance of its threshold may go either way.
pub const THRESHOLD_MARGIN: f64 = 1e-4;

/// The inputs of a case file, owned.
pub struct Case {
    file: TensorFile,
    history: usize,
    trk_len: Vec<usize>,
    trk_box3d: Vec<f32>,
    trk_box2d: Option<Vec<f32>>,
    trk_points: Option<Vec<f32>>,
    trk_crop: Option<Vec<f32>>,
    det_box3d: Vec<f32>,
    det_box2d: Option<Vec<f32>>,
    det_points: Option<Vec<f32>>,
    det_crop: Option<Vec<f32>>,
    num_points: usize,
    crop_size: usize,
}

const INPUTS: [&str; 9] = [
    "trk.box3d",
    "trk.box2d",
    "trk.len",
    "trk.points",
    "trk.crop",
    "det.box3d",
    "det.box2d",
    "det.points",
    "det.crop",
];

impl Case {
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_file(TensorFile::open(path)?)
    }

    pub fn from_file(file: TensorFile) -> Result<Self> {
        let shape_error = |tensor: &str, found: &[usize], expected: String| Error::Shape {
            origin: file.origin().to_string(),
            tensor: tensor.to_string(),
            found: found.to_vec(),
            expected,
        };
        let trk_box3d = file.f32("trk.box3d")?;
        let &[m, history, BOX3D] = trk_box3d.shape() else {
            return Err(shape_error(
                "trk.box3d",
                trk_box3d.shape(),
                format!("[M, H, {BOX3D}]"),
            ));
        };
        // Sizes bounded before anything is sized from them (the workspace
        // grows with H, P and S even when M = N = 0).
        let bounded = |tensor: &str, what: &str, value: usize, limit: usize| {
            limits::check_count(value, limit).map_err(|problem| Error::Input {
                field: tensor.to_string(),
                problem: format!("{}: {what} {problem}", file.origin()),
            })
        };
        bounded("trk.box3d", "M", m, limits::MAX_TRACKLETS)?;
        bounded("trk.box3d", "H", history, limits::MAX_HISTORY)?;
        let (lengths, len_shape) = file.i64("trk.len")?;
        if len_shape != [m] {
            return Err(shape_error("trk.len", &len_shape, format!("[{m}]")));
        }
        let trk_len = lengths
            .iter()
            .map(|&t| {
                usize::try_from(t)
                    .ok()
                    .filter(|&t| (1..=history).contains(&t))
            })
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| {
                Error::input(
                    "trk.len",
                    format!("{}: lengths must lie in 1..={history}", file.origin()),
                )
            })?;
        let det_box3d = file.f32("det.box3d")?;
        let &[n, BOX3D] = det_box3d.shape() else {
            return Err(shape_error(
                "det.box3d",
                det_box3d.shape(),
                format!("[N, {BOX3D}]"),
            ));
        };
        bounded("det.box3d", "N", n, limits::MAX_DETECTIONS)?;
        // Each optional input must have exactly its contract shape; P and S
        // are read from the first tensor that has them.
        let mut num_points = None;
        let mut crop_size = None;
        let mut optional = |name: &str, count: usize| -> Result<Option<Vec<f32>>> {
            if !file.contains(name) {
                return Ok(None);
            }
            let tensor = file.f32(name)?;
            let shape = tensor.shape();
            let lead: &[usize] = if name.starts_with("trk.") {
                &[m, history]
            } else {
                &[n]
            };
            let ok = match name.rsplit('.').next() {
                Some("box2d") => {
                    shape.len() == lead.len() + 1
                        && shape[..lead.len()] == *lead
                        && shape[lead.len()] == BOX2D
                }
                Some("points") => {
                    let p = *num_points.get_or_insert(shape.get(1).copied().unwrap_or(0));
                    shape == [count, p, 4]
                }
                _ => {
                    let s = *crop_size.get_or_insert(shape.get(2).copied().unwrap_or(0));
                    shape == [count, 3, s, s]
                }
            };
            if !ok {
                let expected = match name.rsplit('.').next() {
                    Some("box2d") if name.starts_with("trk.") => {
                        format!("[{m}, {history}, {BOX2D}]")
                    }
                    Some("box2d") => format!("[{n}, {BOX2D}]"),
                    Some("points") => format!("[{count}, P, 4] with one P for the whole case"),
                    _ => format!("[{count}, 3, S, S] with one S for the whole case"),
                };
                return Err(shape_error(name, shape, expected));
            }
            match name.rsplit('.').next() {
                Some("points") => bounded(name, "P", shape[1], limits::MAX_POINTS)?,
                Some("crop") => bounded(name, "S", shape[2], limits::MAX_CROP_SIZE)?,
                _ => {}
            }
            Ok(Some(tensor.into_vec()))
        };
        let trk_box2d = optional("trk.box2d", m)?;
        let trk_points = optional("trk.points", m)?;
        let trk_crop = optional("trk.crop", m)?;
        let det_box2d = optional("det.box2d", n)?;
        let det_points = optional("det.points", n)?;
        let det_crop = optional("det.crop", n)?;
        if let Some(name) = file
            .names()
            .find(|name| !INPUTS.contains(name) && !is_output_name(name))
        {
            return Err(Error::UnexpectedTensor {
                origin: file.origin().to_string(),
                tensor: name.to_string(),
            });
        }
        Ok(Case {
            history,
            trk_len,
            trk_box3d: trk_box3d.into_vec(),
            trk_box2d,
            trk_points,
            trk_crop,
            det_box3d: det_box3d.into_vec(),
            det_box2d,
            det_points,
            det_crop,
            num_points: num_points.unwrap_or(0),
            crop_size: crop_size.unwrap_or(0),
            file,
        })
    }

    /// The case's inputs as the forward pass takes them.
    pub fn inputs(&self) -> NetworkInputs<'_> {
        NetworkInputs {
            history: self.history,
            trk_len: &self.trk_len,
            trk_box3d: &self.trk_box3d,
            trk_box2d: self.trk_box2d.as_deref(),
            trk_points: self.trk_points.as_deref(),
            trk_crop: self.trk_crop.as_deref(),
            trk_appearance3d: None,
            trk_appearance2d: None,
            det_box3d: &self.det_box3d,
            det_box2d: self.det_box2d.as_deref(),
            det_points: self.det_points.as_deref(),
            det_crop: self.det_crop.as_deref(),
            num_points: self.num_points,
            crop_size: self.crop_size,
        }
    }
}

/// Whether `name` is one of the expected outputs of MODEL.md section 8:
/// anything else (a misspelt output included) is an error, never skipped.
fn is_output_name(name: &str) -> bool {
    const FIXED: [&str; 8] = [
        "out.trk.feat",
        "out.det.feat",
        "out.tau",
        "out.lambda",
        "out.keep",
        "out.affinity",
        "out.match",
        "out.geo",
    ];
    FIXED.contains(&name)
        || Branch::ALL.iter().any(|b| {
            ["out.trk.", "out.det."]
                .iter()
                .any(|side| name.strip_prefix(side) == Some(b.name()))
        })
}

/// The comparison of one expected output.
#[derive(Clone, Debug, PartialEq)]
pub struct Check {
    pub name: String,
    pub shape: Vec<usize>,
    /// Largest `|engine - expected|` (for `keep`/`match`, the count of
    /// disagreements).
    pub max_abs_error: f64,
    pub tolerance: String,
    pub passed: bool,
}

/// Every check of one case.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Report {
    pub checks: Vec<Check>,
}

impl Report {
    pub fn passed(&self) -> bool {
        self.checks.iter().all(|c| c.passed)
    }
}

/// Runs the model on a case (with the model's metadata thresholds) and
/// compares every expected output the case holds.
pub fn verify(model: &Model, case: &Case, ws: &mut Workspace) -> Result<Report> {
    model.forward(&case.inputs(), model.config(), ws)?;
    let file = &case.file;
    let (m, n, d) = (ws.tracklets(), ws.detections(), model.feature_width());
    let mut report = Report::default();
    let mut expected_f32 = |name: &str, actual: &[f32], shape: &[usize]| -> Result<()> {
        let expected = file.f32(name)?;
        if expected.shape() != shape {
            return Err(Error::Shape {
                origin: file.origin().to_string(),
                tensor: name.to_string(),
                found: expected.shape().to_vec(),
                expected: format!("{shape:?}"),
            });
        }
        report
            .checks
            .push(compare_values(name, actual, &expected, shape));
        Ok(())
    };
    for side in ["trk", "det"] {
        let (rows, features) = if side == "trk" {
            (m, ws.trk_features())
        } else {
            (n, ws.det_features())
        };
        for branch in Branch::ALL {
            let name = format!("out.{side}.{}", branch.name());
            if !file.contains(&name) {
                continue;
            }
            let Some(&(_, start, width)) = model.branches().iter().find(|(b, _, _)| *b == branch)
            else {
                return Err(Error::input(
                    name,
                    "the case expects a branch the model does not have",
                ));
            };
            let columns: Vec<f32> = features
                .chunks_exact(d)
                .flat_map(|row| &row[start..start + width])
                .copied()
                .collect();
            expected_f32(&name, &columns, &[rows, width])?;
        }
        let name = format!("out.{side}.feat");
        if file.contains(&name) {
            expected_f32(&name, features, &[rows, d])?;
        }
    }
    if file.contains("out.tau") {
        let tau = ws.tau().ok_or_else(|| {
            Error::input(
                "out.tau",
                "the case expects tau but the model's selection is not frame-level",
            )
        })?;
        expected_f32("out.tau", &[tau], &[1])?;
    }
    if file.contains("out.lambda") {
        if model.selection_kind() != SelectionKind::Instance {
            return Err(Error::input(
                "out.lambda",
                "the case expects lambda but the model's selection is not instance-level",
            ));
        }
        expected_f32("out.lambda", ws.lambda(), &[n])?;
    }
    if file.contains("out.affinity") {
        expected_f32("out.affinity", ws.affinity(), &[m, n])?;
    }
    if file.contains("out.geo") {
        let geometry = ws.geometry().ok_or_else(|| {
            Error::input(
                "out.geo",
                "the case expects geometric edge features but no GNN layer of the model uses them",
            )
        })?;
        expected_f32("out.geo", geometry, &[m, n, GEOMETRY_WIDTH])?;
    }

    let excused = excused_decisions(model, case, file)?;
    let mut any_excused = false;
    if file.contains("out.keep") {
        let (keep, shape) = file.i64("out.keep")?;
        if shape != [n] {
            return Err(shape_mismatch(file, "out.keep", &shape, &[n]));
        }
        let mut disagreements = 0;
        for (j, (&expected, &actual)) in keep.iter().zip(ws.keep()).enumerate() {
            if (expected != 0) != actual {
                if excused.get(j).copied().unwrap_or(false) {
                    any_excused = true;
                } else {
                    disagreements += 1;
                }
            }
        }
        report.checks.push(Check {
            name: "out.keep".to_string(),
            shape,
            max_abs_error: f64::from(disagreements),
            tolerance: "exact".to_string(),
            passed: disagreements == 0,
        });
    }
    if file.contains("out.match") {
        let (pairs, shape) = file.i64("out.match")?;
        if shape.len() != 2 || shape[1] != 2 {
            return Err(shape_mismatch(
                file,
                "out.match",
                &shape,
                &[pairs.len() / 2, 2],
            ));
        }
        let expected: Vec<(i64, i64)> = pairs.chunks_exact(2).map(|p| (p[0], p[1])).collect();
        let actual: Vec<(i64, i64)> = ws
            .matches()
            .iter()
            .map(|&(i, j)| (i as i64, j as i64))
            .collect();
        let disagreements = expected.iter().filter(|p| !actual.contains(p)).count()
            + actual.iter().filter(|p| !expected.contains(p)).count();
        report.checks.push(Check {
            name: "out.match".to_string(),
            shape,
            max_abs_error: disagreements as f64,
            tolerance: "exact".to_string(),
            passed: disagreements == 0 || any_excused,
        });
    }
    Ok(report)
}

fn shape_mismatch(file: &TensorFile, name: &str, found: &[usize], expected: &[usize]) -> Error {
    Error::Shape {
        origin: file.origin().to_string(),
        tensor: name.to_string(),
        found: found.to_vec(),
        expected: format!("{expected:?}"),
    }
}

/// Detections whose keep decision sits within [`THRESHOLD_MARGIN`] of its
/// threshold (by the expected tau or lambda), where either answer is right.
fn excused_decisions(model: &Model, case: &Case, file: &TensorFile) -> Result<Vec<bool>> {
    let scores: Vec<f64> = case
        .det_box3d
        .chunks_exact(BOX3D)
        .map(|b| f64::from(b[7]))
        .collect();
    let near = |value: f64, threshold: f64| (value - threshold).abs() <= THRESHOLD_MARGIN;
    Ok(match model.selection_kind() {
        SelectionKind::Frame if file.contains("out.tau") => {
            let tau = f64::from(file.f32("out.tau")?.first().copied().unwrap_or(f32::NAN));
            scores.iter().map(|&s| near(s, tau)).collect()
        }
        SelectionKind::Instance if file.contains("out.lambda") => {
            let threshold = f64::from(model.config().lambda_threshold);
            file.f32("out.lambda")?
                .iter()
                .map(|&l| near(f64::from(l), threshold))
                .collect()
        }
        SelectionKind::None => match model.config().score_threshold {
            Some(t) => scores.iter().map(|&s| near(s, f64::from(t))).collect(),
            None => vec![false; scores.len()],
        },
        _ => vec![false; scores.len()],
    })
}

/// The contract's tolerance; a non-finite value on either side passes only
/// when both are the same value (NaN and NaN, or equal infinities).
fn compare_values(name: &str, actual: &[f32], expected: &[f32], shape: &[usize]) -> Check {
    let mut max_abs_error = 0.0f64;
    let mut passed = actual.len() == expected.len();
    for (&a, &b) in actual.iter().zip(expected) {
        let (a, b) = (f64::from(a), f64::from(b));
        let (error, within) = if a.is_finite() && b.is_finite() {
            let error = (a - b).abs();
            (error, error <= ABS_TOLERANCE + REL_TOLERANCE * b.abs())
        } else if a == b || (a.is_nan() && b.is_nan()) {
            (0.0, true)
        } else {
            (f64::INFINITY, false)
        };
        passed &= within;
        max_abs_error = max_abs_error.max(error);
    }
    Check {
        name: name.to_string(),
        shape: shape.to_vec(),
        max_abs_error,
        tolerance: format!("{ABS_TOLERANCE:e} + {REL_TOLERANCE:e}|b|"),
        passed,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn passes(actual: f32, expected: f32) -> bool {
        compare_values("out.x", &[actual], &[expected], &[1]).passed
    }

    #[test]
    fn tolerance_and_non_finite_values() {
        assert!(passes(1.0005, 1.0));
        assert!(!passes(1.002, 1.0));
        assert!(passes(f32::NAN, f32::NAN));
        assert!(passes(f32::INFINITY, f32::INFINITY));
        assert!(!passes(f32::INFINITY, f32::NEG_INFINITY));
        assert!(!passes(1.0, f32::INFINITY));
        assert!(!passes(f32::INFINITY, 1.0));
        assert!(!passes(f32::NAN, 1.0));
        assert!(!passes(1.0, f32::NAN));
    }

    #[test]
    fn only_the_contract_output_names_are_known() {
        for name in [
            "out.geo",
            "out.trk.motion3d",
            "out.det.appearance2d",
            "out.det.feat",
            "out.match",
        ] {
            assert!(is_output_name(name), "{name}");
        }
        for name in [
            "out.afinity",
            "out.trk.motion3",
            "out.det",
            "out.geo.x",
            "out.trk.tau",
        ] {
            assert!(!is_output_name(name), "{name}");
        }
    }

    /// A misspelt expected output is an error naming it, not a skipped check.
    #[test]
    fn an_unknown_case_tensor_is_named() {
        use safetensors::tensor::{Dtype, TensorView};
        let empty: &[u8] = &[];
        let tensors = [
            ("trk.box3d", Dtype::F32, vec![0, 5, 8]),
            ("trk.len", Dtype::I64, vec![0]),
            ("det.box3d", Dtype::F32, vec![0, 8]),
            ("out.afinity", Dtype::F32, vec![0, 0]),
        ]
        .map(|(name, dtype, shape)| (name, TensorView::new(dtype, shape, empty).unwrap()));
        let bytes = safetensors::serialize(tensors, None).unwrap();
        let file = TensorFile::from_bytes(bytes, "typo.case.safetensors").unwrap();
        let message = Case::from_file(file).err().unwrap().to_string();
        assert!(
            message.contains("out.afinity") && message.contains("typo.case.safetensors"),
            "{message}"
        );
    }
}
