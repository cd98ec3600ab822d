//! `autoselect._native`: the Python extension module over the engine's
//! public API. It owns the conversions between numpy arrays / Python
//! values and the library's types, and the mapping of the library's errors
//! onto [`AutoselectError`] (the library's message unchanged). Tracking
//! runs on a [`Session`] with the GIL released. `python/autoselect/` is the
//! package around it (docstrings for users live there and in the stubs).

use std::path::PathBuf;

use autoselect::io::case::{self, Case};
use autoselect::kitti;
use autoselect::kitti::eval::{evaluate_split, Criterion, ProtocolParams, SummaryValue};
use autoselect::kitti::runner::{
    track_split, DataLayout, ReportArg, RunError, TrackJob, TrackerKind, TrackerOptions,
};
use autoselect::pipeline::geometry::Box3d;
use autoselect::sensor::{self, ObjectClass};
use autoselect::session::{Session, Weights};
use autoselect::{Config, Detection, Frame, FrameOutput, SelectionKind};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyException, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

pyo3::create_exception!(
    autoselect,
    AutoselectError,
    PyException,
    "An engine error; the message names the file, line, tensor or field at fault."
);

fn engine_error(e: impl std::fmt::Display) -> PyErr {
    AutoselectError::new_err(e.to_string())
}

/// `value` as a C-contiguous numpy array of `dtype` (no copy when it
/// already is one).
fn contiguous<'py, T: numpy::Element>(
    value: &Bound<'py, PyAny>,
    dtype: &str,
    name: &str,
) -> PyResult<Bound<'py, numpy::PyArrayDyn<T>>> {
    let py = value.py();
    let np = py.import("numpy")?;
    let array = np
        .getattr("ascontiguousarray")?
        .call1((value, np.getattr(dtype)?))
        .map_err(|e| PyTypeError::new_err(format!("{name}: not convertible to {dtype}: {e}")))?;
    Ok(array.cast_into::<numpy::PyArrayDyn<T>>()?)
}

/// Checks that `shape` is `[rows, width]` (`None` accepts any rows) and
/// returns the rows; an empty 1-D array is zero rows.
fn rows_of(shape: &[usize], width: usize, name: &str) -> PyResult<usize> {
    match shape {
        [0] => Ok(0),
        [rows, w] if *w == width => Ok(*rows),
        _ => Err(PyValueError::new_err(format!(
            "{name}: expected shape [N, {width}], got {shape:?}"
        ))),
    }
}

fn selection_name(kind: SelectionKind) -> &'static str {
    match kind {
        SelectionKind::Frame => "frame",
        SelectionKind::Instance => "instance",
        SelectionKind::None => "none",
    }
}

fn config_dict<'py>(py: Python<'py>, c: &Config) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("history", c.history)?;
    d.set_item("lambda_threshold", c.lambda_threshold)?;
    d.set_item("score_threshold", c.score_threshold)?;
    d.set_item("edge_gate_m", c.edge_gate_m)?;
    d.set_item("affinity_threshold", c.affinity_threshold)?;
    d.set_item("min_hits", c.min_hits)?;
    d.set_item("max_age", c.max_age)?;
    d.set_item("crop_size", c.crop_size)?;
    d.set_item("num_points", c.num_points)?;
    d.set_item("selection_gates", c.selection_gates.name())?;
    d.set_item("report_score", c.report_score.name())?;
    Ok(d)
}

/// The keyword overrides of `Tracker` and `track_kitti` (the CLI's flags;
/// `report` is the kalman tracker's, so only `track_kitti` takes it).
const OVERRIDES: &str = "min_hits, max_age, history, lambda_threshold, edge_gate_m, \
                         affinity_threshold, score_threshold, selection_gates, \
                         report_score, threads";

/// Keyword overrides as the runner's options (a `None` value keeps the
/// default).
fn options_from_kwargs(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<TrackerOptions> {
    let mut options = TrackerOptions::default();
    let Some(kwargs) = kwargs else {
        return Ok(options);
    };
    for (key, value) in kwargs.iter() {
        let key: String = key.extract()?;
        let o = &mut options.flags;
        let typed = |e: PyErr| PyTypeError::new_err(format!("override {key}: {e}"));
        match key.as_str() {
            "min_hits" => o.min_hits = value.extract().map_err(typed)?,
            "max_age" => o.max_age = value.extract().map_err(typed)?,
            "history" => o.history = value.extract().map_err(typed)?,
            "lambda_threshold" => o.lambda_threshold = value.extract().map_err(typed)?,
            "edge_gate_m" => o.edge_gate_m = value.extract().map_err(typed)?,
            "affinity_threshold" => o.affinity_threshold = value.extract().map_err(typed)?,
            "score_threshold" => options.score_threshold = value.extract().map_err(typed)?,
            "threads" => o.threads = value.extract().map_err(typed)?,
            "selection_gates" => o.selection_gates = value.extract().map_err(typed)?,
            "report_score" => o.report_score = value.extract().map_err(typed)?,
            "report" => {
                let name: Option<String> = value.extract().map_err(typed)?;
                o.report = match name.as_deref() {
                    None => None,
                    Some("raw") => Some(ReportArg::Raw),
                    Some("filtered") => Some(ReportArg::Filtered),
                    Some(other) => {
                        return Err(PyValueError::new_err(format!(
                            "override report {other:?}: expected \"raw\" or \"filtered\""
                        )))
                    }
                };
            }
            _ => {
                return Err(PyTypeError::new_err(format!(
                    "unexpected keyword argument {key:?} (overrides: {OVERRIDES})"
                )))
            }
        }
    }
    Ok(options)
}

fn parse_class(name: &str) -> PyResult<ObjectClass> {
    ObjectClass::parse(name).ok_or_else(|| {
        PyValueError::new_err(format!("unknown class {name:?} (car, pedestrian, cyclist)"))
    })
}

/// Model(path)
///
/// Weights following the model contract (a safetensors file), validated
/// once; any number of trackers can share one model. `Model.from_bytes`
/// reads them from memory. Raises AutoselectError naming the tensor or
/// metadata key at fault.
#[pyclass(frozen, module = "autoselect")]
struct Model {
    bytes: Vec<u8>,
    weights: Weights,
}

impl Model {
    fn from_vec(py: Python<'_>, bytes: Vec<u8>, origin: String) -> PyResult<Model> {
        let weights = py
            .detach(|| Weights::from_bytes(bytes.clone(), &origin))
            .map_err(engine_error)?;
        Ok(Model { bytes, weights })
    }
}

#[pymethods]
impl Model {
    #[new]
    fn new(py: Python<'_>, path: PathBuf) -> PyResult<Model> {
        let bytes =
            std::fs::read(&path).map_err(|e| engine_error(format!("{}: {e}", path.display())))?;
        Model::from_vec(py, bytes, path.display().to_string())
    }

    /// from_bytes(data, origin="<bytes>") -> Model
    ///
    /// Validates weights held in memory; `origin` names them in messages.
    #[staticmethod]
    #[pyo3(signature = (data, origin = "<bytes>".to_string()))]
    fn from_bytes(py: Python<'_>, data: Vec<u8>, origin: String) -> PyResult<Model> {
        Model::from_vec(py, data, origin)
    }

    /// The tracker settings of the weights' metadata (dict).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        config_dict(py, self.weights.model.config())
    }

    /// The tracked class: "Car", "Pedestrian" or "Cyclist".
    #[getter]
    fn class_name(&self) -> String {
        self.weights.model.class().to_string()
    }

    /// The selector: "frame" (tau), "instance" (lambda) or "none".
    #[getter]
    fn selection(&self) -> &'static str {
        selection_name(self.weights.model.selection_kind())
    }

    /// The feature branches, in fusion order.
    #[getter]
    fn branches(&self) -> Vec<&'static str> {
        let model = &self.weights.model;
        model.branches().iter().map(|(b, _, _)| b.name()).collect()
    }

    /// SHA-256 of the weights' bytes (hex).
    #[getter]
    fn sha256(&self) -> String {
        autoselect::io::sha256::hex(&self.weights.sha256)
    }

    /// The path (or name) the weights came from.
    #[getter]
    fn origin(&self) -> &str {
        &self.weights.origin
    }

    fn __repr__(&self) -> String {
        format!(
            "Model({:?}, class={}, selection={})",
            self.weights.origin,
            self.weights.model.class(),
            self.selection()
        )
    }
}

/// Calib(p2, r0_rect, tr_velo_to_cam)
///
/// KITTI calibration: `p2` [3, 4] projects rectified camera coordinates
/// onto the left colour image, `r0_rect` [3, 3] rectifies, `tr_velo_to_cam`
/// [3, 4] maps LiDAR to reference camera coordinates.
#[pyclass(frozen, module = "autoselect")]
struct Calib {
    calib: sensor::Calib,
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
fn read_calib(path: PathBuf) -> PyResult<Calib> {
    let calib = kitti::read_calib(&path).map_err(engine_error)?;
    Ok(Calib { calib })
}

/// read_seqmap(path) -> list[tuple[str, int]]
///
/// The sequences of a seqmap file: `(name, frame_count)` in file order.
#[pyfunction]
fn read_seqmap(path: PathBuf) -> PyResult<Vec<(String, u32)>> {
    let entries = kitti::read_seqmap(&path).map_err(engine_error)?;
    Ok(entries
        .into_iter()
        .map(|e| (e.name, e.frame_count))
        .collect())
}

/// The outputs of one `Tracker.step`, as numpy arrays: `ids` [K] uint64,
/// `boxes` [K, 7] float64 (x, y, z, l, w, h, rot_y), `scores` [K] float64
/// and `detections` [K] int64 (input row) of the reported tracks; `kept`
/// [N] bool; `tau` (frame selection) or `lambda_` [N] float32 (instance
/// selection), else None; `tracklet_ids` [M] uint64 and `affinity` [M, N]
/// float32 (rows: the tracklets of the association); `matches` [P, 2]
/// int64 (tracklet id, detection row).
#[pyclass(frozen, get_all, module = "autoselect")]
struct StepResult {
    /// `[K]` uint64: ids of the reported tracks.
    ids: Py<PyAny>,
    /// `[K, 7]` float64: x, y, z, l, w, h, rot_y of the reported tracks.
    boxes: Py<PyAny>,
    /// `[K]` float64: the reported detections' scores.
    scores: Py<PyAny>,
    /// `[K]` int64: the row of `boxes` (input) each track reports.
    detections: Py<PyAny>,
    /// `[N]` bool: detections kept by the selection.
    kept: Py<PyAny>,
    /// The frame threshold (frame-level selection), else None.
    tau: Option<f32>,
    /// `[N]` float32 lambda (instance-level selection), else None.
    lambda_: Option<Py<PyAny>>,
    /// `[M]` uint64: the tracklets of the association (rows of `affinity`).
    tracklet_ids: Py<PyAny>,
    /// `[M, N]` float32 GNN affinity.
    affinity: Py<PyAny>,
    /// `[P, 2]` int64: accepted (tracklet id, detection row) pairs.
    matches: Py<PyAny>,
}

impl StepResult {
    fn new(py: Python<'_>, out: &FrameOutput, selection: SelectionKind) -> PyResult<StepResult> {
        let tracks = out.tracks();
        let boxes: Vec<f64> = tracks
            .iter()
            .flat_map(|t| {
                let b = t.box3d;
                [b.x, b.y, b.z, b.l, b.w, b.h, b.ry]
            })
            .collect();
        let m = out.tracklet_ids().len();
        let n = out.kept().len();
        let matches: Vec<i64> = out
            .matches()
            .iter()
            .flat_map(|&(id, j)| [id as i64, j as i64])
            .collect();
        let array1 = |v: Vec<u64>| PyArray1::from_vec(py, v).into_any().unbind();
        Ok(StepResult {
            ids: array1(tracks.iter().map(|t| t.id).collect()),
            boxes: PyArray1::from_vec(py, boxes)
                .reshape([tracks.len(), 7])?
                .into_any()
                .unbind(),
            scores: PyArray1::from_iter(py, tracks.iter().map(|t| t.score))
                .into_any()
                .unbind(),
            detections: PyArray1::from_iter(py, tracks.iter().map(|t| t.detection as i64))
                .into_any()
                .unbind(),
            kept: PyArray1::from_slice(py, out.kept()).into_any().unbind(),
            tau: out.tau(),
            lambda_: (selection == SelectionKind::Instance)
                .then(|| PyArray1::from_slice(py, out.lambda()).into_any().unbind()),
            tracklet_ids: array1(out.tracklet_ids().to_vec()),
            affinity: PyArray1::from_slice(py, out.affinity())
                .reshape([m, n])?
                .into_any()
                .unbind(),
            matches: PyArray1::from_vec(py, matches)
                .reshape([out.matches().len(), 2])?
                .into_any()
                .unbind(),
        })
    }
}

#[pymethods]
impl StepResult {
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let len = |a: &Py<PyAny>| a.bind(py).len();
        Ok(format!(
            "StepResult({} tracks, {} of {} detections kept, tau={})",
            len(&self.ids)?,
            self.kept.bind(py).call_method0("sum")?.extract::<usize>()?,
            len(&self.kept)?,
            self.tau.map_or("None".to_string(), |t| t.to_string())
        ))
    }
}

/// Tracker(model, *, threads=0, **overrides)
///
/// The learned tracker of the model's class over one sequence, ids from 1.
/// Overrides of the weights' settings: min_hits, max_age, history,
/// lambda_threshold, edge_gate_m, affinity_threshold, score_threshold (the
/// manual threshold of selection "none"), selection_gates ("all" or
/// "births") and report_score ("detection" or "lambda"), as the CLI's
/// flags of the same names. `threads` = 0 runs on the shared pool, n > 0 on
/// a pool of its own; outputs do not depend on it.
#[pyclass(module = "autoselect")]
struct Tracker {
    session: Session,
    selection: SelectionKind,
    detections: Vec<Detection>,
}

#[pymethods]
impl Tracker {
    #[new]
    #[pyo3(signature = (model, **overrides))]
    fn new(
        py: Python<'_>,
        model: &Model,
        overrides: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Tracker> {
        let options = options_from_kwargs(overrides)?;
        if options.flags.report.is_some() {
            return Err(PyTypeError::new_err(
                "override report: the learned tracker reports its detection boxes \
                 (report is track_kitti's, for the kalman tracker)",
            ));
        }
        let threads = options.flags.threads;
        let overrides = options.overrides().map_err(engine_error)?;
        let config = model
            .weights
            .model
            .config()
            .with_overrides(&overrides)
            .map_err(engine_error)?;
        let origin = model.weights.origin.clone();
        let bytes = model.bytes.clone();
        let session = py
            .detach(|| {
                let weights = Weights::from_bytes(bytes, &origin)?;
                Session::new(weights, config, threads)
            })
            .map_err(engine_error)?;
        Ok(Tracker {
            session,
            selection: model.weights.model.selection_kind(),
            detections: Vec::new(),
        })
    }

    /// step(boxes, calib=None, image=None, points=None) -> StepResult
    ///
    /// Runs one frame. `boxes`: float [N, 8] = x, y, z, l, w, h, rot_y,
    /// score (KITTI camera coordinates, bottom centre). What the model's
    /// branches need must be given: `calib` for motion2d and appearance,
    /// `image` uint8 [H, W, 3] RGB for appearance2d, `points` float32
    /// [P, 4] (x, y, z, reflectance, LiDAR frame) for appearance3d. Arrays
    /// already of that dtype and C order are read in place. The GIL is
    /// released while the frame runs; a rejected frame leaves the tracker
    /// untouched.
    #[pyo3(signature = (boxes, calib = None, image = None, points = None))]
    fn step(
        &mut self,
        py: Python<'_>,
        boxes: &Bound<'_, PyAny>,
        calib: Option<PyRef<'_, Calib>>,
        image: Option<&Bound<'_, PyAny>>,
        points: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<StepResult> {
        let boxes = contiguous::<f64>(boxes, "float64", "boxes")?;
        let boxes = boxes.readonly();
        rows_of(boxes.shape(), 8, "boxes")?;
        let class = self.session.class();
        self.detections.clear();
        self.detections
            .extend(boxes.as_slice()?.chunks_exact(8).map(|r| Detection {
                box3d: Box3d {
                    x: r[0],
                    y: r[1],
                    z: r[2],
                    l: r[3],
                    w: r[4],
                    h: r[5],
                    ry: r[6],
                },
                score: r[7],
                class,
                bbox2d: None,
            }));
        let image = image
            .map(|i| contiguous::<u8>(i, "uint8", "image"))
            .transpose()?;
        let image = image.as_ref().map(|i| i.readonly());
        let image = match &image {
            Some(i) => {
                let [h, w, 3] = i.shape() else {
                    return Err(PyValueError::new_err(format!(
                        "image: expected shape [H, W, 3] (RGB8), got {:?}",
                        i.shape()
                    )));
                };
                let view = sensor::Image::new(*w, *h, 3 * w, i.as_slice()?);
                Some(view.map_err(engine_error)?)
            }
            None => None,
        };
        let points = points
            .map(|p| contiguous::<f32>(p, "float32", "points"))
            .transpose()?;
        let points = points.as_ref().map(|p| p.readonly());
        let scan = match &points {
            Some(p) => {
                rows_of(p.shape(), 4, "points")?;
                Some(p.as_slice()?.as_chunks::<4>().0)
            }
            None => None,
        };
        let frame = Frame {
            detections: &self.detections,
            calibration: calib.as_ref().map(|c| &c.calib),
            image,
            scan,
        };
        let session = &mut self.session;
        py.detach(|| session.step(&frame).map(|_| ()))
            .map_err(engine_error)?;
        let out = self
            .session
            .output()
            .ok_or_else(|| engine_error("no output after a step"))?;
        StepResult::new(py, out, self.selection)
    }

    /// The effective settings (the weights' defaults with the overrides).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        config_dict(py, &self.session.settings().config)
    }

    /// Tracklets the next frame associates against.
    #[getter]
    fn tracklets(&self) -> usize {
        self.session.tracklets()
    }
}

/// verify(weights, case) -> dict
///
/// Runs the engine on a golden case exported from PyTorch and compares
/// every expected output, as `autoselect verify`: returns
/// `{"outputs": [{"name", "shape", "max_abs_error", "tolerance",
/// "passed"}, ...], "passed": bool}`.
#[pyfunction]
fn verify<'py>(py: Python<'py>, weights: PathBuf, case: PathBuf) -> PyResult<Bound<'py, PyDict>> {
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
fn evaluate<'py>(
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
fn track_kitti<'py>(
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

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("AutoselectError", m.py().get_type::<AutoselectError>())?;
    m.add_class::<Model>()?;
    m.add_class::<Calib>()?;
    m.add_class::<Tracker>()?;
    m.add_class::<StepResult>()?;
    m.add_function(wrap_pyfunction!(read_calib, m)?)?;
    m.add_function(wrap_pyfunction!(read_seqmap, m)?)?;
    m.add_function(wrap_pyfunction!(verify, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(track_kitti, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
