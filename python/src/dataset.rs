//! The dataset-level functions (KITTI layout): calibration and seqmap
//! readers, golden case verification, the evaluator over a results
//! directory and whole-split tracking (`track_kitti`, the CLI's `track`
//! through the same runner).

use std::path::PathBuf;

use autoselect::io::case::{self, Case};
use autoselect::kitti;
use autoselect::kitti::eval::{evaluate_split, Criterion, ProtocolParams, SummaryValue};
use autoselect::kitti::runner::{track_split, DataLayout, RunError, TrackJob, TrackerKind};
use autoselect::sensor::{self, ObjectClass};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::{contiguous, engine_error, options_from_kwargs, parse_class};

/// Calib(p2, r0_rect, tr_velo_to_cam)
///
/// KITTI calibration: `p2` [3, 4] projects rectified camera coordinates
/// onto the left colour image, `r0_rect` [3, 3] rectifies, `tr_velo_to_cam`
/// [3, 4] maps LiDAR to reference camera coordinates.
#[pyclass(frozen, module = "autoselect")]
pub(crate) struct Calib {
    pub(crate) calib: sensor::Calib,
}

fn matrix<const R: usize, const C: usize>(
    value: &Bound<'_, PyAny>,
    name: &str,
) -> PyResult<[[f64; C]; R]> {
    let array = contiguous::<f64>(value, "float64", name)?;
    let readonly = array.readonly();
    if readonly.shape() != [R, C] {
        return Err(PyValueError::new_err(format!(
            "{name}: expected shape [{R}, {C}], got {:?}",
            readonly.shape()
        )));
    }
    let flat = readonly.as_slice()?;
    Ok(std::array::from_fn(|i| {
        std::array::from_fn(|j| flat[i * C + j])
    }))
}

fn to_array<'py, const C: usize>(
    py: Python<'py>,
    m: &[[f64; C]],
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    PyArray1::from_vec(py, m.as_flattened().to_vec()).reshape([m.len(), C])
}

#[pymethods]
impl Calib {
    #[new]
    fn new(
        p2: &Bound<'_, PyAny>,
        r0_rect: &Bound<'_, PyAny>,
        tr_velo_to_cam: &Bound<'_, PyAny>,
    ) -> PyResult<Calib> {
        Ok(Calib {
            calib: sensor::Calib {
                p2: matrix(p2, "p2")?,
                r0_rect: matrix(r0_rect, "r0_rect")?,
                tr_velo_to_cam: matrix(tr_velo_to_cam, "tr_velo_to_cam")?,
            },
        })
    }

    #[getter]
    fn p2<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        to_array(py, &self.calib.p2)
    }

    #[getter]
    fn r0_rect<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        to_array(py, &self.calib.r0_rect)
    }

    #[getter]
    fn tr_velo_to_cam<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        to_array(py, &self.calib.tr_velo_to_cam)
    }
}

/// read_calib(path) -> Calib
///
/// Reads a KITTI calibration file (`P2`, `R0_rect`, `Tr_velo_to_cam`).
#[pyfunction]
pub(crate) fn read_calib(path: PathBuf) -> PyResult<Calib> {
    let calib = kitti::read_calib(&path).map_err(engine_error)?;
    Ok(Calib { calib })
}

/// read_seqmap(path) -> list[tuple[str, int]]
///
/// The sequences of a seqmap file: `(name, frame_count)` in file order.
#[pyfunction]
pub(crate) fn read_seqmap(path: PathBuf) -> PyResult<Vec<(String, u32)>> {
    let entries = kitti::read_seqmap(&path).map_err(engine_error)?;
    Ok(entries
        .into_iter()
        .map(|e| (e.name, e.frame_count))
        .collect())
}

/// default_weights(cls) -> str
///
/// The weights `track_kitti` and `autoselect track` use for the learned
/// tracker when none are given, relative to the working directory:
/// `weights/car_instance.safetensors` for Car,
/// `weights/<class>_none.safetensors` for Pedestrian and Cyclist (the
/// engine's `kitti::runner::default_weights`).
#[pyfunction]
pub(crate) fn default_weights(cls: &str) -> PyResult<String> {
    Ok(kitti::runner::default_weights(parse_class(cls)?)
        .display()
        .to_string())
}

/// verify(weights, case) -> dict
///
/// Runs the engine on a golden case exported from PyTorch and compares
/// every expected output, as `autoselect verify`: returns
/// `{"outputs": [{"name", "shape", "max_abs_error", "tolerance",
/// "passed"}, ...], "passed": bool}`.
#[pyfunction]
pub(crate) fn verify<'py>(
    py: Python<'py>,
    weights: PathBuf,
    case: PathBuf,
) -> PyResult<Bound<'py, PyDict>> {
    let report = py
        .detach(|| -> autoselect::Result<case::Report> {
            let model = autoselect::Model::load(&weights)?;
            let case = Case::load(&case)?;
            case::verify(&model, &case, &mut model.workspace())
        })
        .map_err(engine_error)?;
    let outputs = PyList::empty(py);
    for check in &report.checks {
        let row = PyDict::new(py);
        row.set_item("name", &check.name)?;
        row.set_item("shape", check.shape.clone())?;
        row.set_item("max_abs_error", check.max_abs_error)?;
        row.set_item("tolerance", &check.tolerance)?;
        row.set_item("passed", check.passed)?;
        outputs.append(row)?;
    }
    let result = PyDict::new(py);
    result.set_item("outputs", outputs)?;
    result.set_item("passed", report.passed())?;
    Ok(result)
}

#[pyfunction]
#[pyo3(signature = (results_dir, labels_dir, seqmap, classes, ious, criterion = "3d", stable_means = false))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn evaluate<'py>(
    py: Python<'py>,
    results_dir: PathBuf,
    labels_dir: PathBuf,
    seqmap: PathBuf,
    classes: Vec<String>,
    ious: Vec<f64>,
    criterion: &str,
    stable_means: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let classes: Vec<ObjectClass> = classes
        .iter()
        .map(|c| parse_class(c))
        .collect::<PyResult<_>>()?;
    let criterion = match criterion {
        "3d" => Criterion::Iou3d,
        "2d" => Criterion::Iou2d,
        other => {
            return Err(PyValueError::new_err(format!(
                "criterion {other:?}: expected \"3d\" or \"2d\""
            )))
        }
    };
    if ious.is_empty() {
        return Err(PyValueError::new_err(
            "at least one iou threshold is needed",
        ));
    }
    let params = ProtocolParams {
        reference_reaveraging: !stable_means,
        ..ProtocolParams::default()
    };
    let reports = py
        .detach(|| -> Result<_, RunError> {
            let seqmap = kitti::read_seqmap(&seqmap)?;
            Ok(evaluate_split(
                &labels_dir,
                &results_dir,
                &seqmap,
                &classes,
                criterion,
                params,
                &ious,
            )?)
        })
        .map_err(engine_error)?;
    let root = PyDict::new(py);
    for report in &reports {
        let class = report.class.kitti_name().to_ascii_lowercase();
        let by_iou = match root.get_item(&class)? {
            Some(d) => d.cast_into::<PyDict>()?,
            None => {
                let d = PyDict::new(py);
                root.set_item(&class, &d)?;
                d
            }
        };
        let row = PyDict::new(py);
        for (key, value) in report.summary() {
            match value {
                SummaryValue::Fraction(v) => row.set_item(key, v)?,
                SummaryValue::Count(n) => row.set_item(key, n)?,
                SummaryValue::Name(name) => row.set_item(key, name)?,
            }
        }
        // The key of `eval --json`: Rust's shortest round-trip form.
        by_iou.set_item(format!("{}", report.min_overlap), row)?;
    }
    Ok(root)
}

#[pyfunction]
#[pyo3(signature = (data, seqmap, cls, out, tracker = "autoselect", weights = None, dump_selection = None, record = None, sequences = None, **overrides))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn track_kitti<'py>(
    py: Python<'py>,
    data: PathBuf,
    seqmap: Option<PathBuf>,
    cls: &str,
    out: PathBuf,
    tracker: &str,
    weights: Option<PathBuf>,
    dump_selection: Option<PathBuf>,
    record: Option<PathBuf>,
    sequences: Option<Vec<String>>,
    overrides: Option<&Bound<'_, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let class = parse_class(cls)?;
    let kind = TrackerKind::parse(tracker).ok_or_else(|| {
        PyValueError::new_err(format!(
            "unknown tracker {tracker:?} (\"kalman\" or \"autoselect\")"
        ))
    })?;
    let mut options = options_from_kwargs(overrides)?;
    options.weights = weights;
    let data = DataLayout::new(&data);
    let seqmap = seqmap.unwrap_or_else(|| data.default_seqmap());
    let summary = py
        .detach(|| -> Result<_, RunError> {
            let mut entries = kitti::read_seqmap(&seqmap)?;
            if let Some(names) = &sequences {
                if let Some(missing) = names
                    .iter()
                    .find(|n| !entries.iter().any(|e| &e.name == *n))
                {
                    return Err(RunError::Usage(format!(
                        "sequence {missing} is not in {}",
                        seqmap.display()
                    )));
                }
                entries.retain(|e| names.contains(&e.name));
            }
            let job = TrackJob {
                data,
                sequences: entries,
                class,
                kind,
                options,
                out,
                dump_selection,
                record,
            };
            track_split(&job, |_| {})
        })
        .map_err(engine_error)?;
    let d = PyDict::new(py);
    d.set_item("sequences", summary.sequences)?;
    d.set_item("frames", summary.frames)?;
    d.set_item("objects", summary.objects)?;
    d.set_item("tracking_seconds", summary.tracking_seconds)?;
    Ok(d)
}
