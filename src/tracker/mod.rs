//! The streaming tracker users run frame by frame: detections (and, for
//! the branches that need them, calibration, image and LiDAR scan) go in,
//! tracks with persistent ids come out. It owns the pipeline of MODEL.md
//! section 7 (2D boxes and crops), one model forward per frame with cached
//! tracklet appearance, and the tracking management of section 6 (birth,
//! the reporting rule, death). [`MultiClassTracker`] runs one tracker per
//! class over one detection stream.
//!
//! Once a frame with at least as many tracklets and detections (and no
//! smaller scan) has been stepped, [`Tracker::step`] called from a rayon
//! worker thread does not allocate: every buffer is kept and reused (see
//! `docs/streaming.md`).

pub mod kalman;
pub mod lifecycle;
mod multiclass;
mod state;

use std::sync::Arc;
use std::time::{Duration, Instant};

pub use multiclass::{ClassFrameOutput, MultiClassTracker};

use crate::config::{Config, ReportScore};
use crate::engine::model::{Branch, Model, NetworkInputs, StageTimes, Workspace, BOX2D, BOX3D};
use crate::engine::selection::SelectionKind;
use crate::error::{Error, Result};
use crate::limits;
use crate::pipeline::crops::{self, POINT_WIDTH};
use crate::pipeline::geometry::{xyxy_to_cxcywh, Box3d};
use crate::sensor::Image;
use crate::sensor::{Calib, ObjectClass};
use lifecycle::{Age, Lifecycle};
use state::{Observation, Tracklets};

/// One detection of a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// KITTI rectified camera coordinates, bottom centre.
    pub box3d: Box3d,
    /// The detector's raw score (compared with thresholds unchanged).
    pub score: f64,
    pub class: ObjectClass,
    /// The detector's own 2D box `[x1, y1, x2, y2]`, if it has one. Only
    /// reported back; the networks always use the projected box.
    pub bbox2d: Option<[f64; 4]>,
}

/// Everything known about one frame. What the model's branches need must
/// be present: calibration for motion2d and both appearance branches, the
/// image for appearance2d, the LiDAR scan for appearance3d.
#[derive(Clone, Copy, Debug, Default)]
pub struct Frame<'a> {
    /// In file order; reports refer to them by index.
    pub detections: &'a [Detection],
    pub calibration: Option<&'a Calib>,
    /// The left colour image (RGB8).
    pub image: Option<Image<'a>>,
    /// LiDAR points `(x, y, z, reflectance)` in the LiDAR frame.
    pub scan: Option<&'a [[f32; 4]]>,
}

/// One reported object of a frame: that frame's detection with the
/// tracklet's id.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Track {
    pub id: u64,
    pub box3d: Box3d,
    pub score: f64,
    /// `[x1, y1, x2, y2]`: the detector's 2D box when it gave one, else the
    /// projected box (unclipped); `None` without either.
    pub bbox2d: Option<[f64; 4]>,
    /// Index of the detection in [`Frame::detections`].
    pub detection: usize,
}

/// Wall-clock durations of the stages of one step: the model's own stages
/// and the tracker's work around them. Outputs for profiling, never
/// compared by tests.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timings {
    /// Projected 2D boxes, point clouds and image crops of the detections.
    pub preparation: Duration,
    /// Networks, AutoSelect, and gate, GNN and matching.
    pub model: StageTimes,
    /// Tracklet updates, births, reports and deaths.
    pub management: Duration,
}

/// The outputs of one [`Tracker::step`], reused from frame to frame.
#[derive(Debug, Default)]
pub struct FrameOutput {
    selection: Option<SelectionKind>,
    tracks: Vec<Track>,
    kept: Vec<bool>,
    tau: Option<f32>,
    lambda: Vec<f32>,
    tracklet_ids: Vec<u64>,
    affinity: Vec<f32>,
    matches: Vec<(u64, usize)>,
    timings: Timings,
}

impl FrameOutput {
    /// Reported objects, in id order.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Per detection: kept by the selection (only kept detections can
    /// start tracklets; with `selection_gates = all` only they can match
    /// or be reported).
    pub fn kept(&self) -> &[bool] {
        &self.kept
    }

    /// The frame threshold `tau` (frame-level selection), else `None`.
    pub fn tau(&self) -> Option<f32> {
        self.tau
    }

    /// `lambda` per detection (instance-level selection), else empty.
    pub fn lambda(&self) -> &[f32] {
        &self.lambda
    }

    /// The selection value detection `j` was compared with its threshold
    /// by: the frame's `tau` (frame selection, against the score), its own
    /// `lambda` (instance selection); `None` for selection `none`.
    pub fn selection_value(&self, j: usize) -> Option<f32> {
        match self.selection? {
            SelectionKind::Frame => self.tau,
            SelectionKind::Instance => self.lambda.get(j).copied(),
            SelectionKind::None => None,
        }
    }

    /// Ids of the tracklets that took part in this frame's association:
    /// the rows of [`FrameOutput::affinity`].
    pub fn tracklet_ids(&self) -> &[u64] {
        &self.tracklet_ids
    }

    /// `[M, N]` GNN affinity, rows [`FrameOutput::tracklet_ids`], columns
    /// the detections (zero for dropped detections and non-edges).
    pub fn affinity(&self) -> &[f32] {
        &self.affinity
    }

    /// Accepted `(tracklet id, detection index)` pairs, in id order.
    pub fn matches(&self) -> &[(u64, usize)] {
        &self.matches
    }

    pub fn timings(&self) -> Timings {
        self.timings
    }
}

/// A read-only view of one live tracklet.
#[derive(Clone, Copy, Debug)]
pub struct TrackletView<'a> {
    pub id: u64,
    pub hits: u32,
    pub misses: u32,
    /// `T_i` rows of `[x, y, z, l, w, h, theta, score]`, oldest first.
    pub box3d: &'a [f32],
    /// `T_i` rows of `[xc, yc, w, h]` (empty without the motion2d branch).
    pub box2d: &'a [f32],
    /// Cached appearance3d feature of the latest detection (empty without
    /// the branch).
    pub appearance3d: &'a [f32],
    /// Cached appearance2d feature (empty without the branch).
    pub appearance2d: &'a [f32],
}

/// Where the model's appearance branches sit in the fused feature.
#[derive(Clone, Copy, Debug, Default)]
struct Columns {
    start: usize,
    width: usize,
}

/// A tracker for one class and one sequence, stepped once per frame.
pub struct Tracker {
    model: Arc<Model>,
    config: Config,
    class: ObjectClass,
    motion2d: bool,
    appearance3d: Option<Columns>,
    appearance2d: Option<Columns>,
    tracklets: Tracklets,
    lifecycle: Lifecycle,
    ws: Workspace,
    // Per-frame inputs, reused.
    det_box3d: Vec<f32>,
    det_box2d: Vec<f32>,
    det_xyxy: Vec<Option<[f64; 4]>>,
    det_points: Vec<f32>,
    det_crop: Vec<f32>,
    rect_points: Vec<[f64; 4]>,
    matched_det: Vec<bool>,
    matched_trk: Vec<bool>,
    output: FrameOutput,
}

impl Tracker {
    /// A tracker with the weights' default settings ([`Model::config`]).
    pub fn new(model: Arc<Model>) -> Result<Self> {
        let config = model.config().clone();
        Self::with_config(model, config)
    }

    /// A tracker with settings overriding the weights' defaults.
    pub fn with_config(model: Arc<Model>, config: Config) -> Result<Self> {
        let class = ObjectClass::parse(model.class()).ok_or_else(|| {
            Error::input(
                "model.class",
                format!("`{}` is not Car, Pedestrian or Cyclist", model.class()),
            )
        })?;
        model.validate_config(&config)?;
        let columns = |branch: Branch| {
            model
                .branches()
                .iter()
                .find(|&&(b, _, _)| b == branch)
                .map(|&(_, start, width)| Columns { start, width })
        };
        let appearance3d = columns(Branch::Appearance3d);
        let appearance2d = columns(Branch::Appearance2d);
        let tracklets = Tracklets::new(
            config.history,
            appearance3d.map_or(0, |c| c.width),
            appearance2d.map_or(0, |c| c.width),
        );
        Ok(Tracker {
            ws: model.workspace_for(&config),
            lifecycle: Lifecycle::new(config.min_hits, config.max_age),
            motion2d: model.has_branch(Branch::Motion2d),
            model,
            config,
            class,
            appearance3d,
            appearance2d,
            tracklets,
            det_box3d: Vec::new(),
            det_box2d: Vec::new(),
            det_xyxy: Vec::new(),
            det_points: Vec::new(),
            det_crop: Vec::new(),
            rect_points: Vec::new(),
            matched_det: Vec::new(),
            matched_trk: Vec::new(),
            output: FrameOutput::default(),
        })
    }

    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Changes the settings between frames. `history` can only change
    /// while no tracklet is alive (right after creation or
    /// [`Tracker::reset`]); an invalid config is an error and changes
    /// nothing.
    pub fn set_config(&mut self, config: Config) -> Result<()> {
        self.model.validate_config(&config)?;
        if config.history != self.config.history {
            if self.tracklets.count() > 0 {
                return Err(Error::input(
                    "config.history",
                    "cannot change while tracklets are alive (reset first)",
                ));
            }
            self.tracklets = Tracklets::new(
                config.history,
                self.appearance3d.map_or(0, |c| c.width),
                self.appearance2d.map_or(0, |c| c.width),
            );
        }
        self.lifecycle.set_rules(config.min_hits, config.max_age);
        self.config = config;
        Ok(())
    }

    /// The class this tracker follows (the weights' `class`).
    pub fn class(&self) -> ObjectClass {
        self.class
    }

    /// Starts a new sequence: no tracklets, ids from 1, frame index 0.
    /// Buffers are kept.
    pub fn reset(&mut self) {
        self.tracklets.clear();
        self.lifecycle.reset();
    }

    /// Frames stepped since creation or the last [`Tracker::reset`].
    pub fn frames(&self) -> u64 {
        self.lifecycle.frame()
    }

    /// The live tracklets, in id order.
    pub fn tracklets(&self) -> impl ExactSizeIterator<Item = TrackletView<'_>> + '_ {
        let t = &self.tracklets;
        let h = t.history();
        let w3 = self.appearance3d.map_or(0, |c| c.width);
        let w2 = self.appearance2d.map_or(0, |c| c.width);
        (0..t.count()).map(move |i| TrackletView {
            id: t.ids[i],
            hits: t.ages[i].hits,
            misses: t.ages[i].misses,
            box3d: &t.box3d[i * h * BOX3D..][..t.len[i] * BOX3D],
            box2d: if self.motion2d {
                &t.box2d[i * h * BOX2D..][..t.len[i] * BOX2D]
            } else {
                &[]
            },
            appearance3d: &t.appearance3d[i * w3..(i + 1) * w3],
            appearance2d: &t.appearance2d[i * w2..(i + 1) * w2],
        })
    }

    /// The point crops `[N, P, 4]` the latest step fed to PointNet (empty
    /// without the appearance3d branch).
    pub fn detection_points(&self) -> &[f32] {
        &self.det_points
    }

    /// The image crops `[N, 3, S, S]` of the latest step (empty without the
    /// appearance2d branch).
    pub fn detection_crops(&self) -> &[f32] {
        &self.det_crop
    }

    /// The outputs of the latest step.
    pub fn output(&self) -> &FrameOutput {
        &self.output
    }

    /// Runs one frame: selection, association and tracking management.
    /// On error the tracker's state is unchanged and the frame counts as
    /// not stepped.
    pub fn step(&mut self, frame: &Frame) -> Result<&FrameOutput> {
        let start = Instant::now();
        self.check_frame(frame)?;
        self.prepare(frame)?;
        let crops_done = Instant::now();
        let t = &self.tracklets;
        let inputs = NetworkInputs {
            history: t.history(),
            trk_len: &t.len,
            trk_box3d: &t.box3d,
            trk_box2d: self.motion2d.then_some(&t.box2d[..]),
            trk_points: None,
            trk_crop: None,
            trk_appearance3d: self.appearance3d.map(|_| &t.appearance3d[..]),
            trk_appearance2d: self.appearance2d.map(|_| &t.appearance2d[..]),
            det_box3d: &self.det_box3d,
            det_box2d: self.motion2d.then_some(&self.det_box2d[..]),
            det_points: self.appearance3d.map(|_| &self.det_points[..]),
            det_crop: self.appearance2d.map(|_| &self.det_crop[..]),
            num_points: self.config.num_points,
            crop_size: self.config.crop_size,
        };
        self.model.forward(&inputs, &self.config, &mut self.ws)?;
        let managed = Instant::now();
        self.manage(frame);
        self.output.timings = Timings {
            preparation: crops_done - start,
            model: self.ws.times(),
            management: managed.elapsed(),
        };
        Ok(&self.output)
    }

    /// Everything that can be wrong with a frame, before any state changes.
    fn check_frame(&self, frame: &Frame) -> Result<()> {
        let n = frame.detections.len();
        limits::check_count(n, limits::MAX_DETECTIONS)
            .map_err(|p| Error::input("frame.detections", p))?;
        // Every detection may start a tracklet: refuse the frame rather
        // than grow past the bound of M.
        let m = self.tracklets.len.len();
        if m + n > limits::MAX_TRACKLETS {
            return Err(Error::input(
                "frame.detections",
                format!(
                    "{m} live tracklets and {n} detections could exceed the limit of {} tracklets",
                    limits::MAX_TRACKLETS
                ),
            ));
        }
        if let Some(scan) = frame.scan {
            limits::check_count(scan.len(), limits::MAX_SCAN_POINTS)
                .map_err(|p| Error::input("frame.scan", p))?;
        }
        for (j, d) in frame.detections.iter().enumerate() {
            if d.class != self.class {
                return Err(Error::input(
                    format!("detections[{j}].class"),
                    format!(
                        "{}, but this tracker follows {}",
                        d.class.kitti_name(),
                        self.class.kitti_name()
                    ),
                ));
            }
            if !d.box3d.is_valid() {
                return Err(Error::input(
                    format!("detections[{j}].box3d"),
                    "non-finite field or negative size",
                ));
            }
            if !d.score.is_finite() {
                return Err(Error::input(format!("detections[{j}].score"), "not finite"));
            }
            if d.bbox2d.is_some_and(|b| b.iter().any(|v| !v.is_finite())) {
                return Err(Error::input(
                    format!("detections[{j}].bbox2d"),
                    "not finite",
                ));
            }
            let as_f32 = [d.box3d.x, d.box3d.y, d.box3d.z, d.box3d.l, d.box3d.w]
                .into_iter()
                .chain([d.box3d.h, d.box3d.ry, d.score]);
            if as_f32.into_iter().any(|v| !(v as f32).is_finite()) {
                return Err(Error::input(
                    format!("detections[{j}]"),
                    "a value overflows f32",
                ));
            }
        }
        let need = |what: &str, present: bool, branch: Branch| {
            if present {
                Ok(())
            } else {
                Err(Error::input(
                    format!("frame.{what}"),
                    format!(
                        "required by the model's {} branch but absent",
                        branch.name()
                    ),
                ))
            }
        };
        let calibrated = frame.calibration.is_some();
        if self.motion2d {
            need("calibration", calibrated, Branch::Motion2d)?;
        }
        if self.appearance3d.is_some() {
            need("calibration", calibrated, Branch::Appearance3d)?;
            need("scan", frame.scan.is_some(), Branch::Appearance3d)?;
        }
        if self.appearance2d.is_some() {
            need("calibration", calibrated, Branch::Appearance2d)?;
            need("image", frame.image.is_some(), Branch::Appearance2d)?;
        }
        let finite = |c: &Calib| {
            c.p2.iter()
                .flatten()
                .chain(c.r0_rect.iter().flatten())
                .chain(c.tr_velo_to_cam.iter().flatten())
                .all(|v| v.is_finite())
        };
        if frame.calibration.is_some_and(|c| !finite(c)) {
            return Err(Error::input("frame.calibration", "non-finite entry"));
        }
        if let Some(k) = frame
            .scan
            .and_then(|s| s.iter().position(|p| p.iter().any(|v| !v.is_finite())))
        {
            return Err(Error::input(format!("frame.scan[{k}]"), "non-finite value"));
        }
        Ok(())
    }

    /// The detections' network inputs: boxes, projected 2D boxes, crops.
    fn prepare(&mut self, frame: &Frame) -> Result<()> {
        let n = frame.detections.len();
        self.det_box3d.clear();
        self.det_box2d.clear();
        self.det_xyxy.clear();
        for d in frame.detections {
            // The network wraps theta itself (in f32); the pipeline's
            // geometry uses the wrapped f64 yaw (MODEL.md section 2).
            let b = &d.box3d;
            self.det_box3d
                .extend([b.x, b.y, b.z, b.l, b.w, b.h, b.ry, d.score].map(|v| v as f32));
            let xyxy = frame
                .calibration
                .map(|c| crops::projected_xyxy(&b.wrapped(), c));
            self.det_xyxy.push(xyxy);
            if self.motion2d {
                let b2 = xyxy.map_or([0.0; 4], xyxy_to_cxcywh);
                if b2.iter().any(|v| !(*v as f32).is_finite()) {
                    return Err(Error::input(
                        "detections.box2d",
                        "the projected 2D box is not finite",
                    ));
                }
                self.det_box2d.extend(b2.map(|v| v as f32));
            }
        }
        if let (Some(_), Some(calib), Some(scan)) =
            (self.appearance3d, frame.calibration, frame.scan)
        {
            crops::scan_to_rect(scan, &calib.velo_to_rect(), &mut self.rect_points);
            let per = self.config.num_points * POINT_WIDTH;
            self.det_points.resize(n * per, 0.0);
            for (d, out) in frame
                .detections
                .iter()
                .zip(self.det_points.chunks_exact_mut(per))
            {
                crops::point_crop(&self.rect_points, &d.box3d.wrapped(), out);
            }
        } else {
            self.det_points.clear();
        }
        if let (Some(_), Some(image)) = (self.appearance2d, frame.image) {
            let s = self.config.crop_size;
            let per = 3 * s * s;
            self.det_crop.resize(n * per, 0.0);
            for (xyxy, out) in self
                .det_xyxy
                .iter()
                .zip(self.det_crop.chunks_exact_mut(per))
            {
                crops::image_crop(&image, xyxy.unwrap_or([f64::NAN; 4]), out);
            }
        } else {
            self.det_crop.clear();
        }
        Ok(())
    }

    /// Section 6 of MODEL.md on the workspace's matches.
    fn manage(&mut self, frame: &Frame) {
        let (m, n) = (self.tracklets.count(), frame.detections.len());
        let out = &mut self.output;
        out.selection = Some(self.model.selection_kind());
        out.tracks.clear();
        out.matches.clear();
        out.kept.clear();
        out.kept.extend_from_slice(self.ws.keep());
        out.tau = self.ws.tau();
        out.lambda.clear();
        out.lambda.extend_from_slice(self.ws.lambda());
        out.tracklet_ids.clear();
        out.tracklet_ids.extend_from_slice(&self.tracklets.ids);
        out.affinity.clear();
        out.affinity.extend_from_slice(self.ws.affinity());

        // Room for every detection to be reported and born, so that how
        // many are never makes a buffer grow.
        out.tracks.reserve(n);
        out.matches.reserve(n);
        self.tracklets.reserve(n);
        self.matched_trk.clear();
        self.matched_trk.resize(m, false);
        self.matched_det.clear();
        self.matched_det.resize(n, false);
        let d = self.model.feature_width();
        let features = self.ws.det_features();
        let observation = |j: usize| {
            let row = &features[j * d..(j + 1) * d];
            let slice =
                |c: Option<Columns>| c.map_or(&[][..], |c| &row[c.start..c.start + c.width]);
            Observation {
                box3d: &self.det_box3d[j * BOX3D..(j + 1) * BOX3D],
                box2d: if self.motion2d {
                    &self.det_box2d[j * BOX2D..(j + 1) * BOX2D]
                } else {
                    &[0.0; BOX2D]
                },
                appearance3d: slice(self.appearance3d),
                appearance2d: slice(self.appearance2d),
            }
        };
        let lambda = self.ws.lambda();
        let report_lambda = self.config.report_score == ReportScore::Lambda;
        let report = |id: u64, j: usize| {
            let det = &frame.detections[j];
            Track {
                id,
                box3d: det.box3d,
                score: if report_lambda {
                    f64::from(lambda[j])
                } else {
                    det.score
                },
                bbox2d: det.bbox2d.or(self.det_xyxy[j]),
                detection: j,
            }
        };
        for &(i, j) in self.ws.matches() {
            self.tracklets.observe(i, &observation(j));
            self.matched_trk[i] = true;
            self.matched_det[j] = true;
            let id = self.tracklets.ids[i];
            out.matches.push((id, j));
            if self.lifecycle.reported(self.tracklets.ages[i]) {
                out.tracks.push(report(id, j));
            }
        }
        for i in (0..m).filter(|&i| !self.matched_trk[i]) {
            self.tracklets.miss(i);
        }
        for j in (0..n).filter(|&j| self.ws.keep()[j] && !self.matched_det[j]) {
            let id = self.lifecycle.birth();
            self.tracklets.push(id, &observation(j));
            if self.lifecycle.reported(Age::BORN) {
                out.tracks.push(report(id, j));
            }
        }
        self.tracklets.remove_dead(&self.lifecycle);
        self.lifecycle.end_frame();
    }
}
