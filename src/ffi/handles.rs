//! Tracker handles: the opaque `autoselect_tracker`, the registry of live
//! handles every call looks its pointer up in, and their creation.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};

use super::autoselect_status::*;
use super::convert::{apply_config, autoselect_config, reference};
use super::{fail, Failure, Outcome};
use crate::session::{Session, Weights};
use crate::tracker::{Detection, FrameOutput};

const MAGIC: u64 = 0x6175_746f_7365_6c31; // "autosel1"

/// The opaque tracker handle.
pub struct autoselect_tracker {
    magic: u64,
    inner: Mutex<Inner>,
}

pub(super) struct Inner {
    pub session: Session,
    /// Reused conversion buffer of the C detections.
    pub detections: Vec<Detection>,
}

type Registry = Mutex<BTreeMap<usize, Arc<autoselect_tracker>>>;

pub(super) fn registry() -> MutexGuard<'static, BTreeMap<usize, Arc<autoselect_tracker>>> {
    static REGISTRY: OnceLock<Registry> = OnceLock::new();
    REGISTRY
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|p| p.into_inner())
}

pub(super) fn lookup(
    handle: *const autoselect_tracker,
) -> Result<Arc<autoselect_tracker>, Failure> {
    if handle.is_null() {
        return Err(fail(AUTOSELECT_INVALID_HANDLE, "tracker handle is NULL"));
    }
    match registry().get(&(handle as usize)) {
        Some(t) if t.magic == MAGIC => Ok(Arc::clone(t)),
        _ => Err(fail(
            AUTOSELECT_INVALID_HANDLE,
            "not a live tracker handle (never created, or already freed)",
        )),
    }
}

pub(super) fn with_inner<R>(
    handle: *const autoselect_tracker,
    body: impl FnOnce(&mut Inner) -> Result<R, Failure>,
) -> Result<R, Failure> {
    let tracker = lookup(handle)?;
    let mut inner = tracker.inner.lock().map_err(|_| {
        fail(
            AUTOSELECT_TRACKER_ERROR,
            "tracker is unusable after an internal panic; free it",
        )
    })?;
    body(&mut inner)
}

pub(super) fn last_output(inner: &Inner) -> Result<&FrameOutput, Failure> {
    inner
        .session
        .output()
        .ok_or_else(|| fail(AUTOSELECT_NO_OUTPUT, "no frame has been stepped"))
}

/// Checks `out` and sets `*out` to NULL, so every failure leaves it NULL.
///
/// # Safety
/// `out` is NULL or writable.
pub(super) unsafe fn clear_out(out: *mut *mut autoselect_tracker) -> Outcome {
    if out.is_null() {
        return Err(fail(AUTOSELECT_NULL_ARGUMENT, "out is NULL"));
    }
    // SAFETY: checked non-NULL; the caller guarantees a non-NULL `out` is
    // writable.
    unsafe { out.write(std::ptr::null_mut()) };
    Ok(())
}

/// Creates a tracker, registers it and stores it in `*out` (checked by
/// [`clear_out`] before).
///
/// # Safety
/// `config` is NULL or valid; `out` is writable.
pub(super) unsafe fn create(
    weights: Weights,
    config: *const autoselect_config,
    out: *mut *mut autoselect_tracker,
) -> Outcome {
    let overrides = if config.is_null() {
        None
    } else {
        // SAFETY: non-NULL, and the caller guarantees a non-NULL `config`
        // points to a valid config.
        Some(*unsafe { reference(config, "config")? })
    };
    let defaults = weights.model.config().clone();
    let (effective, threads) = match &overrides {
        Some(c) => (apply_config(defaults, c)?, c.threads as usize),
        None => (defaults, 0),
    };
    let session = Session::new(weights, effective, threads)?;
    let tracker = Arc::new(autoselect_tracker {
        magic: MAGIC,
        inner: Mutex::new(Inner {
            session,
            detections: Vec::new(),
        }),
    });
    let ptr = Arc::as_ptr(&tracker) as *mut autoselect_tracker;
    registry().insert(ptr as usize, tracker);
    // SAFETY: the caller guarantees `out` is writable (`clear_out` has
    // already written it).
    unsafe { out.write(ptr) };
    Ok(())
}
