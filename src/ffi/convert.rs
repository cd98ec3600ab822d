//! The C side of the API's data: the `#[repr(C)]` input and output structs,
//! the checked reads of C pointers (NULL, length, alignment), and the
//! conversions between the C structs and the library's types (frames,
//! calibration, image, LiDAR, outputs, config overrides).

use super::autoselect_status::*;
use super::{fail, Failure, Outcome};
use crate::config::{Config, ConfigOverrides, ReportScore, SelectionGates};
use crate::error::Error;
use crate::pipeline::geometry::Box3d;
use crate::sensor::{Calib, Image, ObjectClass};
use crate::tracker::{Detection, Frame, FrameOutput};

/// Run-time overrides of the weights' tracker defaults. Initialise with
/// `autoselect_config_init`, which sets every field to "use the default".
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct autoselect_config {
    /// Worker threads of a pool owned by the tracker; 0 uses the process
    /// wide pool. Outputs do not depend on it.
    pub threads: u32,
    /// H, boxes a tracklet keeps; 0: default.
    pub history: u32,
    /// Instance-level keep threshold; NaN: default.
    pub lambda_threshold: f32,
    /// Manual score threshold of `selection = "none"`; NaN: default;
    /// -INFINITY keeps all.
    pub score_threshold: f32,
    /// BEV gate of GNN edges in metres; NaN: default; +INFINITY: no gate.
    pub edge_gate_m: f32,
    /// Affinity a match needs; NaN: default.
    pub affinity_threshold: f32,
    /// Hits before a track is reported; negative: default.
    pub min_hits: i32,
    /// Missed frames before a track is deleted; negative: default.
    pub max_age: i32,
    /// (contract v2) What the selection gates: 0 every use of a detection
    /// (`all`), 1 only the start of a track (`births`); negative: default.
    pub selection_gates: i32,
    /// (contract v2) The score reported with a track: 0 the detector's, 1 the
    /// learned lambda (instance selection only); negative: default.
    pub report_score: i32,
}

/// A 3D box in KITTI rectified camera coordinates (x right, y down, z
/// forward): `(x, y, z)` the bottom centre, `ry` the yaw, sizes in metres.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct autoselect_box3d {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub l: f64,
    pub w: f64,
    pub h: f64,
    pub ry: f64,
}

impl From<autoselect_box3d> for Box3d {
    fn from(b: autoselect_box3d) -> Self {
        let autoselect_box3d {
            x,
            y,
            z,
            l,
            w,
            h,
            ry,
        } = b;
        Box3d {
            x,
            y,
            z,
            l,
            w,
            h,
            ry,
        }
    }
}

impl From<Box3d> for autoselect_box3d {
    fn from(b: Box3d) -> Self {
        let Box3d {
            x,
            y,
            z,
            l,
            w,
            h,
            ry,
        } = b;
        autoselect_box3d {
            x,
            y,
            z,
            l,
            w,
            h,
            ry,
        }
    }
}

/// One detection of the tracked class.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct autoselect_detection {
    pub box3d: autoselect_box3d,
    /// The detector's raw score.
    pub score: f64,
    /// Nonzero when `bbox2d` holds the detector's 2D box (only reported
    /// back; the networks use the projected box).
    pub has_bbox2d: u8,
    /// `[x1, y1, x2, y2]` in pixels.
    pub bbox2d: [f64; 4],
}

/// KITTI calibration, row-major.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct autoselect_calib {
    pub p2: [f64; 12],
    pub r0_rect: [f64; 9],
    pub tr_velo_to_cam: [f64; 12],
}

/// An 8-bit RGB image: `height` rows of `stride` bytes, each row starting
/// with `width` RGB triples (the last row may end after its pixels).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct autoselect_image {
    pub data: *const u8,
    pub width: usize,
    pub height: usize,
    pub stride: usize,
}

/// LiDAR points `[x, y, z, reflectance]` in the LiDAR frame.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct autoselect_lidar {
    /// `4 * num_points` floats.
    pub points: *const f32,
    pub num_points: usize,
}

/// One frame's input. `calib`, `image` and `lidar` may be NULL; models with
/// appearance branches need them.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct autoselect_frame {
    pub detections: *const autoselect_detection,
    pub num_detections: usize,
    pub calib: *const autoselect_calib,
    pub image: *const autoselect_image,
    pub lidar: *const autoselect_lidar,
}

/// One reported track: this frame's detection with the track's id.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct autoselect_track {
    pub id: u64,
    pub box3d: autoselect_box3d,
    pub score: f64,
    /// 1 when `box2d` is set: the detector's 2D box when it gave one, else
    /// the projected box (needs calibration).
    pub has_box2d: u8,
    /// `[x1, y1, x2, y2]` in pixels.
    pub box2d: [f64; 4],
    /// Index of this frame's detection the track reports.
    pub detection: usize,
}

/// The selection's verdict on one detection.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct autoselect_selection {
    /// 1 when the detection was kept, else 0.
    pub kept: u8,
    /// lambda of instance-level selection; NaN otherwise.
    pub lambda: f32,
}

/// An accepted association: tracklet id and detection index.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct autoselect_match {
    pub tracklet_id: u64,
    pub detection: usize,
}

/// Sizes of the latest frame's outputs.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct autoselect_output_sizes {
    pub num_tracks: usize,
    /// N: entries of the selection; columns of the affinity.
    pub num_detections: usize,
    /// M: tracklet ids; rows of the affinity.
    pub num_tracklets: usize,
    pub num_matches: usize,
}

/// Caller-owned output arrays with their capacities (in elements). An array
/// may be NULL when its capacity is 0. The call sets the `num_*` fields to
/// the sizes of the output (also when it returns
/// `AUTOSELECT_BUFFER_TOO_SMALL`).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct autoselect_output {
    pub tracks: *mut autoselect_track,
    pub tracks_capacity: usize,
    pub num_tracks: usize,
    pub selection: *mut autoselect_selection,
    pub selection_capacity: usize,
    pub num_detections: usize,
    /// Ids of the tracklets of this frame's association, in id order (the
    /// rows of `affinity`).
    pub tracklet_ids: *mut u64,
    pub tracklet_ids_capacity: usize,
    pub num_tracklets: usize,
    /// `num_tracklets x num_detections` floats, row-major.
    pub affinity: *mut f32,
    pub affinity_capacity: usize,
    pub matches: *mut autoselect_match,
    pub matches_capacity: usize,
    pub num_matches: usize,
    /// tau of frame-level selection; NaN otherwise.
    pub tau: f32,
}

/// Stores `value` in `*out`.
///
/// # Safety
/// `out` is NULL or writable.
pub(super) unsafe fn write_out<T>(out: *mut T, value: T, what: &str) -> Outcome {
    if out.is_null() {
        return Err(fail(AUTOSELECT_NULL_ARGUMENT, format!("{what} is NULL")));
    }
    // SAFETY: checked non-NULL; the caller guarantees a non-NULL `out` is
    // writable.
    unsafe { out.write(value) };
    Ok(())
}

/// A slice from a C pointer and length, checking NULL and the byte size.
///
/// # Safety
/// A non-NULL `ptr` must point to `len` valid values.
pub(super) unsafe fn slice<'a, T>(
    ptr: *const T,
    len: usize,
    what: &str,
) -> Result<&'a [T], Failure> {
    if len == 0 {
        return Ok(&[]);
    }
    if ptr.is_null() {
        return Err(fail(
            AUTOSELECT_NULL_ARGUMENT,
            format!("{what} is NULL with length {len}"),
        ));
    }
    if len
        .checked_mul(size_of::<T>())
        .is_none_or(|b| b > isize::MAX as usize)
    {
        return Err(fail(
            AUTOSELECT_INVALID_ARGUMENT,
            format!("{what}: length {len} is too large"),
        ));
    }
    if (ptr as usize) % align_of::<T>() != 0 {
        return Err(fail(
            AUTOSELECT_INVALID_ARGUMENT,
            format!("{what} is not aligned"),
        ));
    }
    // SAFETY: non-NULL, aligned and at most `isize::MAX` bytes (checked
    // above); the caller guarantees `len` valid values behind `ptr`.
    Ok(unsafe { std::slice::from_raw_parts(ptr, len) })
}

/// # Safety
/// A non-NULL `ptr` must point to a valid `T`.
pub(super) unsafe fn reference<'a, T>(ptr: *const T, what: &str) -> Result<&'a T, Failure> {
    // SAFETY: the caller guarantees a non-NULL `ptr` points to one valid
    // `T`, all `slice` needs for length 1 (it checks NULL and alignment).
    unsafe { slice(ptr, 1, what) }.map(|s| &s[0])
}

pub(super) fn rows<const R: usize, const C: usize>(flat: &[f64]) -> [[f64; C]; R] {
    let mut m = [[0.0; C]; R];
    for (i, row) in m.iter_mut().enumerate() {
        row.copy_from_slice(&flat[i * C..(i + 1) * C]);
    }
    m
}

/// A C frame as the tracker's borrowed [`Frame`]: detections converted into
/// `detections` (reused), the calibration into `calib`; the image and the
/// LiDAR points are borrowed, not copied.
///
/// # Safety
/// The frame's pointers must point to what their lengths say, for `'a`.
pub(super) unsafe fn read_frame<'a>(
    frame: &autoselect_frame,
    class: ObjectClass,
    detections: &'a mut Vec<Detection>,
    calib: &'a mut Option<Calib>,
) -> Result<Frame<'a>, Failure> {
    // SAFETY: the caller guarantees `frame.detections` points to
    // `frame.num_detections` detections valid for `'a`; `slice` checks the
    // rest.
    let dets = unsafe { slice(frame.detections, frame.num_detections, "frame.detections")? };
    detections.clear();
    detections.extend(dets.iter().map(|d| Detection {
        box3d: d.box3d.into(),
        score: d.score,
        class,
        bbox2d: (d.has_bbox2d != 0).then_some(d.bbox2d),
    }));
    *calib = if frame.calib.is_null() {
        None
    } else {
        // SAFETY: non-NULL, and the caller guarantees a non-NULL
        // `frame.calib` points to a valid calibration.
        let c = unsafe { reference(frame.calib, "frame.calib")? };
        Some(Calib {
            p2: rows(&c.p2),
            r0_rect: rows(&c.r0_rect),
            tr_velo_to_cam: rows(&c.tr_velo_to_cam),
        })
    };
    let image = if frame.image.is_null() {
        None
    } else {
        // SAFETY: non-NULL, and the caller guarantees a non-NULL
        // `frame.image` points to a valid image description.
        let img = unsafe { reference(frame.image, "frame.image")? };
        let row = img.width.checked_mul(3);
        let size = img.height.checked_mul(img.stride);
        let (Some(row), Some(size)) = (row, size) else {
            return Err(fail(AUTOSELECT_INVALID_ARGUMENT, "image size overflows"));
        };
        if img.width == 0 || img.height == 0 || img.stride < row {
            return Err(fail(
                AUTOSELECT_INVALID_ARGUMENT,
                format!(
                    "image {}x{} with stride {} (needs width, height > 0 and stride >= 3 * width)",
                    img.width, img.height, img.stride
                ),
            ));
        }
        // The last row may end after its pixels: borrow only what the image
        // covers.
        let covered = size - (img.stride - row);
        // SAFETY: the caller guarantees `image.data` holds `height` rows of
        // `stride` bytes, the last one at least `3 * width` long: `covered`
        // bytes, valid for `'a`.
        let data = unsafe { slice(img.data, covered, "image.data")? };
        Some(Image::new(img.width, img.height, img.stride, data)?)
    };
    let scan = if frame.lidar.is_null() {
        None
    } else {
        // SAFETY: non-NULL, and the caller guarantees a non-NULL
        // `frame.lidar` points to a valid scan description.
        let l = unsafe { reference(frame.lidar, "frame.lidar")? };
        // SAFETY: the caller guarantees `lidar.points` holds `4 * num_points`
        // floats valid for `'a`, and `[f32; 4]` has the size and alignment of
        // four `f32`s.
        let points = unsafe { slice(l.points.cast::<[f32; 4]>(), l.num_points, "lidar.points")? };
        Some(points)
    };
    Ok(Frame {
        detections,
        calibration: calib.as_ref(),
        image,
        scan,
    })
}

pub(super) fn sizes(o: &FrameOutput) -> autoselect_output_sizes {
    autoselect_output_sizes {
        num_tracks: o.tracks().len(),
        num_detections: o.kept().len(),
        num_tracklets: o.tracklet_ids().len(),
        num_matches: o.matches().len(),
    }
}

/// Fills caller arrays after checking every capacity.
///
/// # Safety
/// Each non-NULL array must hold its capacity of elements.
pub(super) unsafe fn write_output(o: &FrameOutput, out: &mut autoselect_output) -> Outcome {
    let s = sizes(o);
    out.num_tracks = s.num_tracks;
    out.num_detections = s.num_detections;
    out.num_tracklets = s.num_tracklets;
    out.num_matches = s.num_matches;
    out.tau = o.tau().unwrap_or(f32::NAN);
    let needs = [
        (
            "tracks",
            s.num_tracks,
            out.tracks_capacity,
            out.tracks.is_null(),
        ),
        (
            "selection",
            s.num_detections,
            out.selection_capacity,
            out.selection.is_null(),
        ),
        (
            "tracklet_ids",
            s.num_tracklets,
            out.tracklet_ids_capacity,
            out.tracklet_ids.is_null(),
        ),
        (
            "affinity",
            o.affinity().len(),
            out.affinity_capacity,
            out.affinity.is_null(),
        ),
        (
            "matches",
            s.num_matches,
            out.matches_capacity,
            out.matches.is_null(),
        ),
    ];
    for (name, need, capacity, null) in needs {
        if need > capacity {
            return Err(fail(
                AUTOSELECT_BUFFER_TOO_SMALL,
                format!("output.{name}: {need} needed, capacity {capacity}"),
            ));
        }
        if need > 0 && null {
            return Err(fail(
                AUTOSELECT_NULL_ARGUMENT,
                format!("output.{name} is NULL with capacity {capacity}"),
            ));
        }
    }
    // SAFETY: every capacity was checked against the sizes above, and the
    // caller guarantees each array holds its capacity of elements.
    unsafe {
        for (k, t) in o.tracks().iter().enumerate() {
            out.tracks.add(k).write(autoselect_track {
                id: t.id,
                box3d: t.box3d.into(),
                score: t.score,
                has_box2d: u8::from(t.bbox2d.is_some()),
                box2d: t.bbox2d.unwrap_or([0.0; 4]),
                detection: t.detection,
            });
        }
        for (j, &kept) in o.kept().iter().enumerate() {
            out.selection.add(j).write(autoselect_selection {
                kept: u8::from(kept),
                lambda: o.lambda().get(j).copied().unwrap_or(f32::NAN),
            });
        }
        let ids = o.tracklet_ids();
        if !ids.is_empty() {
            std::ptr::copy_nonoverlapping(ids.as_ptr(), out.tracklet_ids, ids.len());
        }
        let affinity = o.affinity();
        if !affinity.is_empty() {
            std::ptr::copy_nonoverlapping(affinity.as_ptr(), out.affinity, affinity.len());
        }
        for (k, &(id, j)) in o.matches().iter().enumerate() {
            out.matches.add(k).write(autoselect_match {
                tracklet_id: id,
                detection: j,
            });
        }
    }
    Ok(())
}

/// The C struct's "use the default" conventions (0, NaN, negative) as
/// [`ConfigOverrides`]; the infinities that remove the score threshold and
/// the gate become `Some(None)`.
fn overrides(c: &autoselect_config) -> Result<ConfigOverrides, Failure> {
    let value = |v: f32| (!v.is_nan()).then_some(v);
    // A negative choice keeps the default; an index past the names is refused.
    fn choice<T>(
        field: &str,
        value: i32,
        from_index: fn(usize) -> Option<T>,
        names: &[&str],
    ) -> Result<Option<T>, Failure> {
        let Ok(index) = usize::try_from(value) else {
            return Ok(None);
        };
        from_index(index).map(Some).ok_or_else(|| {
            let listed: Vec<String> = names
                .iter()
                .enumerate()
                .map(|(k, n)| format!("{k} ({n})"))
                .collect();
            fail(
                AUTOSELECT_INVALID_ARGUMENT,
                format!(
                    "config.{field} is {value}: expected negative (default) or {}",
                    listed.join(", ")
                ),
            )
        })
    }
    Ok(ConfigOverrides {
        history: (c.history > 0).then_some(c.history as usize),
        lambda_threshold: value(c.lambda_threshold),
        score_threshold: value(c.score_threshold).map(|v| (v != f32::NEG_INFINITY).then_some(v)),
        edge_gate_m: value(c.edge_gate_m).map(|v| (v != f32::INFINITY).then_some(v)),
        affinity_threshold: value(c.affinity_threshold),
        min_hits: u32::try_from(c.min_hits).ok(),
        max_age: u32::try_from(c.max_age).ok(),
        crop_size: None,
        num_points: None,
        selection_gates: choice(
            "selection_gates",
            c.selection_gates,
            SelectionGates::from_index,
            &SelectionGates::NAMES,
        )?,
        report_score: choice(
            "report_score",
            c.report_score,
            ReportScore::from_index,
            &ReportScore::NAMES,
        )?,
    })
}

/// The weights' defaults with the C overrides applied and validated.
pub(super) fn apply_config(config: Config, c: &autoselect_config) -> Result<Config, Failure> {
    config
        .with_overrides(&overrides(c)?)
        .map_err(|e| fail(AUTOSELECT_INVALID_ARGUMENT, Error::from(e).to_string()))
}
