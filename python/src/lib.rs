//! `autoselect._native`: the Python extension module over the engine's
//! public API. This file owns the module's registration and what its two
//! halves share: conversions between numpy arrays / Python values and the
//! library's types, and the mapping of the library's errors onto
//! [`AutoselectError`] (the library's message unchanged). `tracking` holds
//! the classes (tracking runs on a `Session` with the GIL released),
//! `dataset` the KITTI-level functions. `python/autoselect/` is the package
//! around it (docstrings for users live there and in the stubs).

use autoselect::kitti::runner::{ReportArg, TrackerOptions};
use autoselect::sensor::ObjectClass;
use autoselect::{Config, SelectionKind};
use pyo3::exceptions::{PyException, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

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

mod dataset;
mod tracking;

use dataset::{default_weights, evaluate, read_calib, read_seqmap, track_kitti, verify, Calib};
use tracking::{Model, StepResult, Tracker};

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("AutoselectError", m.py().get_type::<AutoselectError>())?;
    m.add_class::<Model>()?;
    m.add_class::<Calib>()?;
    m.add_class::<Tracker>()?;
    m.add_class::<StepResult>()?;
    m.add_function(wrap_pyfunction!(read_calib, m)?)?;
    m.add_function(wrap_pyfunction!(read_seqmap, m)?)?;
    m.add_function(wrap_pyfunction!(default_weights, m)?)?;
    m.add_function(wrap_pyfunction!(verify, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(track_kitti, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
