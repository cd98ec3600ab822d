//! The `extern "C"` entry points. Each runs its body through [`guard`], so
//! no panic unwinds into C and every failure leaves its message.

use std::ffi::{c_char, CStr};
use std::path::PathBuf;

use super::autoselect_status::{self, *};
use super::convert::{
    autoselect_config, autoselect_frame, autoselect_output, autoselect_output_sizes, read_frame,
    sizes, slice, write_out, write_output,
};
use super::handles::{autoselect_tracker, clear_out, create, last_output, registry, with_inner};
use super::{fail, guard, Failure, LAST_ERROR};
use crate::error::Error;
use crate::session::Weights;

/// The library version, e.g. `"0.1.0"` (static; never free it).
#[no_mangle]
pub extern "C" fn autoselect_version() -> *const c_char {
    static VERSION: &CStr =
        match CStr::from_bytes_with_nul(concat!(env!("CARGO_PKG_VERSION"), "\0").as_bytes()) {
            Ok(v) => v,
            Err(_) => c"unknown",
        };
    VERSION.as_ptr()
}

/// The name of a status code, e.g. `"AUTOSELECT_NULL_ARGUMENT"` (static);
/// `"AUTOSELECT_UNKNOWN_STATUS"` for any other value.
#[no_mangle]
pub extern "C" fn autoselect_status_name(status: i32) -> *const c_char {
    let name: &CStr = match status {
        0 => c"AUTOSELECT_OK",
        1 => c"AUTOSELECT_NULL_ARGUMENT",
        2 => c"AUTOSELECT_INVALID_ARGUMENT",
        3 => c"AUTOSELECT_INVALID_HANDLE",
        4 => c"AUTOSELECT_BUFFER_TOO_SMALL",
        5 => c"AUTOSELECT_NO_OUTPUT",
        6 => c"AUTOSELECT_IO_ERROR",
        7 => c"AUTOSELECT_INVALID_WEIGHTS",
        8 => c"AUTOSELECT_TRACKER_ERROR",
        9 => c"AUTOSELECT_PANIC",
        _ => c"AUTOSELECT_UNKNOWN_STATUS",
    };
    name.as_ptr()
}

/// The message of the last failed call on this thread (`""` after a
/// successful one). Valid until the next autoselect call on this thread;
/// never free it.
#[no_mangle]
pub extern "C" fn autoselect_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// Sets every field of `config` to "use the weights' default" (threads 0).
///
/// # Safety
/// `config` is NULL or points to writable memory for one config.
#[no_mangle]
pub unsafe extern "C" fn autoselect_config_init(
    config: *mut autoselect_config,
) -> autoselect_status {
    guard("autoselect_config_init", || {
        // SAFETY: the caller guarantees `config` is NULL or writable, which
        // is what `write_out` needs.
        unsafe {
            write_out(
                config,
                autoselect_config {
                    threads: 0,
                    history: 0,
                    lambda_threshold: f32::NAN,
                    score_threshold: f32::NAN,
                    edge_gate_m: f32::NAN,
                    affinity_threshold: f32::NAN,
                    min_hits: -1,
                    max_age: -1,
                    selection_gates: -1,
                    report_score: -1,
                },
                "config",
            )
        }
    })
}

/// Creates a tracker from a weights file. `config` may be NULL (defaults).
/// On success `*out` is the new handle; on failure it is NULL.
///
/// # Safety
/// `path` is NULL or a NUL-terminated string; `config` NULL or valid; `out`
/// NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn autoselect_tracker_new_from_file(
    path: *const c_char,
    config: *const autoselect_config,
    out: *mut *mut autoselect_tracker,
) -> autoselect_status {
    guard("autoselect_tracker_new_from_file", || {
        // SAFETY: the caller guarantees `out` is NULL or writable.
        unsafe { clear_out(out)? };
        if path.is_null() {
            return Err(fail(AUTOSELECT_NULL_ARGUMENT, "path is NULL"));
        }
        // SAFETY: non-NULL, and the caller guarantees a NUL-terminated string.
        let path = path_from_bytes(unsafe { CStr::from_ptr(path) }.to_bytes())?;
        let weights = Weights::read(&path)?;
        // SAFETY: the caller guarantees `config` is NULL or valid;
        // `clear_out` checked that `out` is not NULL, so it is writable.
        unsafe { create(weights, config, out) }
    })
}

#[cfg(unix)]
fn path_from_bytes(bytes: &[u8]) -> Result<PathBuf, Failure> {
    use std::os::unix::ffi::OsStrExt;
    Ok(PathBuf::from(std::ffi::OsStr::from_bytes(bytes)))
}

#[cfg(not(unix))]
fn path_from_bytes(bytes: &[u8]) -> Result<PathBuf, Failure> {
    std::str::from_utf8(bytes)
        .map(PathBuf::from)
        .map_err(|_| fail(AUTOSELECT_INVALID_ARGUMENT, "path is not UTF-8"))
}

/// Creates a tracker from weights in memory (copied; the buffer may be
/// freed after the call). `config` may be NULL.
///
/// # Safety
/// `data` is NULL or holds `len` bytes; `config` NULL or valid; `out` NULL
/// or writable.
#[no_mangle]
pub unsafe extern "C" fn autoselect_tracker_new_from_memory(
    data: *const u8,
    len: usize,
    config: *const autoselect_config,
    out: *mut *mut autoselect_tracker,
) -> autoselect_status {
    guard("autoselect_tracker_new_from_memory", || {
        // SAFETY: the caller guarantees `out` is NULL or writable.
        unsafe { clear_out(out)? };
        if data.is_null() {
            return Err(fail(AUTOSELECT_NULL_ARGUMENT, "data is NULL"));
        }
        if len as u64 > crate::limits::MAX_TENSOR_FILE_BYTES {
            return Err(fail(
                AUTOSELECT_INVALID_ARGUMENT,
                format!(
                    "len {len} exceeds the limit of {} bytes",
                    crate::limits::MAX_TENSOR_FILE_BYTES
                ),
            ));
        }
        // SAFETY: the caller guarantees a non-NULL `data` holds `len` bytes;
        // they are copied before the call returns.
        let bytes = unsafe { slice(data, len, "data")? }.to_vec();
        let weights = Weights::from_bytes(bytes, "<memory>")?;
        // SAFETY: the caller guarantees `config` is NULL or valid;
        // `clear_out` checked that `out` is not NULL, so it is writable.
        unsafe { create(weights, config, out) }
    })
}

/// Frees a tracker. NULL is a no-op; an unknown or already freed handle
/// gives `AUTOSELECT_INVALID_HANDLE`.
#[no_mangle]
pub extern "C" fn autoselect_tracker_free(tracker: *mut autoselect_tracker) -> autoselect_status {
    guard("autoselect_tracker_free", || {
        if tracker.is_null() {
            return Ok(());
        }
        // Take it out under the lock, drop it (joining its pool) after.
        let removed = registry().remove(&(tracker as usize));
        match removed {
            Some(_) => Ok(()),
            None => Err(fail(
                AUTOSELECT_INVALID_HANDLE,
                "not a live tracker handle (never created, or already freed)",
            )),
        }
    })
}

/// M, the tracklets the next frame associates against. Before a step with
/// N detections, the output needs at most N tracks, N selection entries,
/// M tracklet ids, `M * N` affinity values and `min(M, N)` matches.
///
/// # Safety
/// `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn autoselect_tracker_num_tracklets(
    tracker: *const autoselect_tracker,
    out: *mut usize,
) -> autoselect_status {
    guard("autoselect_tracker_num_tracklets", || {
        let m = with_inner(tracker, |inner| Ok(inner.session.tracklets()))?;
        // SAFETY: the caller guarantees `out` is NULL or writable.
        unsafe { write_out(out, m, "out") }
    })
}

/// Runs one frame. When `output` is not NULL the results are copied into it
/// (as `autoselect_tracker_get_output`); `AUTOSELECT_BUFFER_TOO_SMALL` then
/// still means the frame was tracked, and the results stay available to
/// `autoselect_tracker_get_output`. Any other failure leaves the tracker
/// as it was (the frame is not consumed).
///
/// # Safety
/// `frame` is NULL or valid with pointers matching its lengths; `output`
/// NULL or valid with arrays holding their capacities.
#[no_mangle]
pub unsafe extern "C" fn autoselect_tracker_step(
    tracker: *mut autoselect_tracker,
    frame: *const autoselect_frame,
    output: *mut autoselect_output,
) -> autoselect_status {
    guard("autoselect_tracker_step", || {
        with_inner(tracker, |inner| {
            if frame.is_null() {
                return Err(fail(AUTOSELECT_NULL_ARGUMENT, "frame is NULL"));
            }
            let class = inner.session.class();
            let mut calib = None;
            // SAFETY: checked non-NULL above, and the caller guarantees
            // `frame` is valid with pointers matching its lengths for the
            // whole call, over which the borrowed frame lives.
            let frame = unsafe { read_frame(&*frame, class, &mut inner.detections, &mut calib)? };
            let last = inner.session.step(&frame).map_err(|e| {
                let status = match e {
                    Error::Input { .. } => AUTOSELECT_INVALID_ARGUMENT,
                    _ => AUTOSELECT_TRACKER_ERROR,
                };
                fail(status, e.to_string())
            })?;
            if output.is_null() {
                return Ok(());
            }
            // SAFETY: checked non-NULL above, and the caller guarantees a
            // valid output whose arrays hold their capacities.
            unsafe { write_output(last, &mut *output) }
        })
    })
}

/// Sizes of the latest frame's outputs.
///
/// # Safety
/// `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn autoselect_tracker_output_sizes(
    tracker: *const autoselect_tracker,
    out: *mut autoselect_output_sizes,
) -> autoselect_status {
    guard("autoselect_tracker_output_sizes", || {
        let s = with_inner(tracker, |inner| last_output(inner).map(sizes))?;
        // SAFETY: the caller guarantees `out` is NULL or writable.
        unsafe { write_out(out, s, "out") }
    })
}

/// Copies the latest frame's outputs into caller arrays; with too small a
/// capacity it writes no array, sets the `num_*` fields and returns
/// `AUTOSELECT_BUFFER_TOO_SMALL`.
///
/// # Safety
/// `output` is NULL or valid with arrays holding their capacities.
#[no_mangle]
pub unsafe extern "C" fn autoselect_tracker_get_output(
    tracker: *const autoselect_tracker,
    output: *mut autoselect_output,
) -> autoselect_status {
    guard("autoselect_tracker_get_output", || {
        with_inner(tracker, |inner| {
            let last = last_output(inner)?;
            if output.is_null() {
                return Err(fail(AUTOSELECT_NULL_ARGUMENT, "output is NULL"));
            }
            // SAFETY: checked non-NULL above, and the caller guarantees a
            // valid output whose arrays hold their capacities.
            unsafe { write_output(last, &mut *output) }
        })
    })
}
