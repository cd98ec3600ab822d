//! The prepared network inputs of one frame (the tensors of a golden case,
//! MODEL.md section 8) and the checks that make a forward pass on them
//! unable to fail: sizes against the limits first, then lengths, presence
//! and finiteness of everything a present branch reads.

use super::{Branch, Model, BOX2D, BOX3D};
use crate::engine::layers::pointnet::POINT_WIDTH;
use crate::engine::layers::resnet::IMAGE_CHANNELS;
use crate::error::{Error, Result};
use crate::limits;

/// One frame's prepared network inputs, laid out as the golden case files
/// of MODEL.md section 8 (row-major, f32). Inputs of absent branches may be
/// `None`.
#[derive(Clone, Copy, Debug, Default)]
pub struct NetworkInputs<'a> {
    /// H: rows per tracklet history in `trk_box3d` / `trk_box2d`.
    pub history: usize,
    /// T_i per tracklet, `1..=history`; this also gives M.
    pub trk_len: &'a [usize],
    /// `[M, H, 8]`; rows at or past `T_i` are never read.
    pub trk_box3d: &'a [f32],
    /// `[M, H, 4]`.
    pub trk_box2d: Option<&'a [f32]>,
    /// `[M, P, 4]` points of each tracklet's latest detection.
    pub trk_points: Option<&'a [f32]>,
    /// `[M, 3, S, S]` image crops of each tracklet's latest detection.
    pub trk_crop: Option<&'a [f32]>,
    /// `[M, width]` cached appearance3d features of each tracklet's latest
    /// detection; when given, `trk_points` is not needed nor read.
    pub trk_appearance3d: Option<&'a [f32]>,
    /// `[M, width]` cached appearance2d features; replaces `trk_crop`.
    pub trk_appearance2d: Option<&'a [f32]>,
    /// `[N, 8]`; this gives N.
    pub det_box3d: &'a [f32],
    pub det_box2d: Option<&'a [f32]>,
    pub det_points: Option<&'a [f32]>,
    pub det_crop: Option<&'a [f32]>,
    /// P.
    pub num_points: usize,
    /// S.
    pub crop_size: usize,
}

impl NetworkInputs<'_> {
    pub fn tracklets(&self) -> usize {
        self.trk_len.len()
    }

    pub fn detections(&self) -> usize {
        self.det_box3d.len() / BOX3D
    }
}

impl Model {
    /// Checks sizes, lengths, presence and finiteness of every input a
    /// present branch reads, so that the forward pass itself cannot fail.
    pub(super) fn check_inputs(&self, inputs: &NetworkInputs) -> Result<()> {
        let (m, n, h) = (inputs.tracklets(), inputs.detections(), inputs.history);
        // Bounds first: every size below is a product of these.
        for (field, value, limit) in [
            ("trk.len", m, limits::MAX_TRACKLETS),
            ("det.box3d", n, limits::MAX_DETECTIONS),
            ("history", h, limits::MAX_HISTORY),
            ("num_points", inputs.num_points, limits::MAX_POINTS),
            ("crop_size", inputs.crop_size, limits::MAX_CROP_SIZE),
        ] {
            limits::check_count(value, limit).map_err(|p| Error::input(field, p))?;
        }
        if inputs.det_box3d.len() % BOX3D != 0 {
            return Err(Error::input(
                "det.box3d",
                format!(
                    "length {} is not a multiple of {BOX3D}",
                    inputs.det_box3d.len()
                ),
            ));
        }
        if h == 0 && m > 0 {
            return Err(Error::input("trk.box3d", "history H must be at least 1"));
        }
        if let Some(i) = inputs.trk_len.iter().position(|&t| t == 0 || t > h) {
            return Err(Error::input(
                "trk.len",
                format!(
                    "tracklet {i} has length {}, expected 1..={h}",
                    inputs.trk_len[i]
                ),
            ));
        }
        let sized = |field: &str, data: &[f32], expected: usize| {
            if data.len() == expected {
                Ok(())
            } else {
                Err(Error::input(
                    field,
                    format!("has {} values, expected {expected}", data.len()),
                ))
            }
        };
        fn required<'d>(field: &str, data: Option<&'d [f32]>, branch: Branch) -> Result<&'d [f32]> {
            data.ok_or_else(|| {
                Error::input(
                    field,
                    format!("required by the {} branch but absent", branch.name()),
                )
            })
        }
        // Rows past a tracklet's length are padding: only used rows must be finite.
        let finite_rows = |field: &str, data: &[f32], width: usize| -> Result<()> {
            for i in 0..m {
                let used = &data[i * h * width..(i * h + inputs.trk_len[i]) * width];
                if let Some(k) = used.iter().position(|v| !v.is_finite()) {
                    return Err(Error::input(
                        field,
                        format!("non-finite value in tracklet {i}, row {}", k / width),
                    ));
                }
            }
            Ok(())
        };
        let finite = |field: &str, data: &[f32]| match data.iter().position(|v| !v.is_finite()) {
            Some(k) => Err(Error::input(
                field,
                format!("non-finite value at flat index {k}"),
            )),
            None => Ok(()),
        };
        sized("trk.box3d", inputs.trk_box3d, m * h * BOX3D)?;
        finite_rows("trk.box3d", inputs.trk_box3d, BOX3D)?;
        finite("det.box3d", inputs.det_box3d)?;
        if self.has_branch(Branch::Motion2d) {
            let trk = required("trk.box2d", inputs.trk_box2d, Branch::Motion2d)?;
            sized("trk.box2d", trk, m * h * BOX2D)?;
            finite_rows("trk.box2d", trk, BOX2D)?;
            let det = required("det.box2d", inputs.det_box2d, Branch::Motion2d)?;
            sized("det.box2d", det, n * BOX2D)?;
            finite("det.box2d", det)?;
        }
        for &(branch, _, width) in &self.layout {
            let (trk_raw, trk_cached, det_raw, per) = match branch {
                Branch::Appearance3d => (
                    ("trk.points", inputs.trk_points),
                    ("trk.appearance3d", inputs.trk_appearance3d),
                    ("det.points", inputs.det_points),
                    inputs.num_points * POINT_WIDTH,
                ),
                Branch::Appearance2d => (
                    ("trk.crop", inputs.trk_crop),
                    ("trk.appearance2d", inputs.trk_appearance2d),
                    ("det.crop", inputs.det_crop),
                    IMAGE_CHANNELS * inputs.crop_size * inputs.crop_size,
                ),
                _ => continue,
            };
            let raw_objects = n + if trk_cached.1.is_some() { 0 } else { m };
            if raw_objects > 0 && per == 0 {
                return Err(Error::input(
                    det_raw.0,
                    "crops must not be empty (num_points or crop_size is 0)",
                ));
            }
            match trk_cached {
                (field, Some(features)) => {
                    sized(field, features, m * width)?;
                    finite(field, features)?;
                }
                (_, None) => {
                    let data = required(trk_raw.0, trk_raw.1, branch)?;
                    sized(trk_raw.0, data, m * per)?;
                    finite(trk_raw.0, data)?;
                }
            }
            let data = required(det_raw.0, det_raw.1, branch)?;
            sized(det_raw.0, data, n * per)?;
            finite(det_raw.0, data)?;
        }
        for (branch, field, cached) in [
            (
                Branch::Appearance3d,
                "trk.appearance3d",
                inputs.trk_appearance3d,
            ),
            (
                Branch::Appearance2d,
                "trk.appearance2d",
                inputs.trk_appearance2d,
            ),
        ] {
            if cached.is_some() && !self.has_branch(branch) {
                return Err(Error::input(
                    field,
                    format!("given, but the model has no {} branch", branch.name()),
                ));
            }
        }
        Ok(())
    }
}
