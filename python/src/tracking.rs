//! The tracking classes: `Model` (a loaded, validated weights file),
//! `Tracker` (a [`Session`] stepped frame by frame with the GIL released)
//! and `StepResult` (one frame's reports and selection as numpy arrays).

use std::path::PathBuf;

use autoselect::pipeline::geometry::Box3d;
use autoselect::sensor;
use autoselect::session::{Session, Weights};
use autoselect::{Detection, Frame, FrameOutput, SelectionKind};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::dataset::Calib;
use crate::{config_dict, contiguous, engine_error, options_from_kwargs, rows_of, selection_name};

/// Model(path)
///
/// Weights following the model contract (a safetensors file), validated
/// once; any number of trackers can share one model. `Model.from_bytes`
/// reads them from memory. Raises AutoselectError naming the tensor or
/// metadata key at fault.
#[pyclass(frozen, module = "autoselect")]
pub(crate) struct Model {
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

/// The outputs of one `Tracker.step`, as numpy arrays: `ids` [K] uint64,
/// `boxes` [K, 7] float64 (x, y, z, l, w, h, rot_y), `scores` [K] float64
/// and `detections` [K] int64 (input row) of the reported tracks; `kept`
/// [N] bool; `tau` (frame selection) or `lambda_` [N] float32 (instance
/// selection), else None; `tracklet_ids` [M] uint64 and `affinity` [M, N]
/// float32 (rows: the tracklets of the association); `matches` [P, 2]
/// int64 (tracklet id, detection row).
#[pyclass(frozen, get_all, module = "autoselect")]
pub(crate) struct StepResult {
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
pub(crate) struct Tracker {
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
