//! The classical baseline: an AB3DMOT-style 3D Kalman tracker (Weng, Wang,
//! Held, Kitani, "3D Multi-Object Tracking: A Baseline and New Evaluation
//! Metrics", IROS 2020, and its 2022 journal version). It owns the
//! constant-velocity filter, heading correction, association (GIoU-3D or
//! centre distance, Hungarian via [`crate::engine::matching`]), track birth and death,
//! and what is reported each frame. Written from the published description.
//!
//! Filter. State `(x, y, z, theta, l, w, h, vx, vy, vz)`, measurement
//! `(x, y, z, theta, l, w, h)`, one frame per step:
//! `F = I + [position <- velocity]`, `H = [I_7 | 0]`. Noise as published
//! with the AB3DMOT release (its `kalman_filter.py` settings, unchanged from
//! IROS 2020 to the 2022 release): initial covariance
//! `P0 = diag(10 x 7, 10 * 1000 x 3)` (the velocities are unobserved), process
//! noise `Q = diag(1 x 7, 0.01 x 3)`, measurement noise `R = I_7`. A new
//! track starts at its detection with zero velocity (the 2022 release draws
//! a tiny random velocity, N(0, 0.01); we start at zero to stay
//! deterministic). The covariance update is the Joseph form
//! `P = (I - KH) P (I - KH)^T + K R K^T`.
//!
//! Heading. Angles are wrapped to `[-pi, pi)` after predict and update; the
//! detection's heading is wrapped too. Before an update, when the wrapped
//! difference `d = wrap(theta_det - theta_pred)` exceeds 90 degrees in
//! magnitude, the predicted heading is flipped by pi; the predicted heading
//! is then set to `theta_det - d'` with `|d'| <= pi/2`, so the innovation
//! never crosses the `±pi` seam.
//!
//! One step (frame `f = 0, 1, ...`, one call per frame, also with no
//! detections):
//! 1. detections with a score below `score_threshold` (if set) are dropped;
//! 2. every track is predicted;
//! 3. affinity (detections x tracks): GIoU-3D of the detection and the
//!    predicted box, or minus the distance between their geometric centres;
//!    SciPy-style Hungarian maximising the total affinity; an assigned pair
//!    is accepted when `giou >= min_giou` or `distance <= max_dist`;
//! 4. matched tracks are updated (`hits += 1`, `misses = 0`), unmatched ones
//!    get `misses += 1`; each unmatched detection, in input order, starts a
//!    track with `hits = 1` and the next id (ids start at 1 per tracker and
//!    are never reused);
//! 5. reported: every track matched or born in frame `f` with
//!    `hits >= min_hits` or `f < min_hits`, in ascending id order, as its
//!    filtered box (a new track's is its detection; or, with
//!    [`ReportedBox::Raw`], that frame's detection box, as the learned
//!    tracker reports) with that frame's detection score and 2D box;
//! 6. tracks with `misses >= max_age` are deleted.
//!
//! Differences from the AB3DMOT release: no ego-motion compensation (no
//! oxts here), Hungarian matching for every class (the release matches
//! Pedestrian greedily), births numbered in detection order, and only tracks
//! updated this frame are reported.

use super::lifecycle::{Age, Lifecycle};
use super::{Detection, Track};
use crate::config::{Config, ConfigError, ConfigOverrides};
use crate::engine::matching::{self, MatchError};
use crate::limits;
use crate::pipeline::geometry::{self, Box3d};
use thiserror::Error;

mod filter;

use filter::{measurement, Filter};

/// How detections are associated with predicted tracks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Association {
    /// GIoU-3D ([`geometry::giou_3d`]); a pair needs `giou >= min_giou`.
    Giou3d { min_giou: f64 },
    /// Distance between geometric centres ([`geometry::centre_distance`]);
    /// a pair needs `distance <= max_dist` (metres).
    CentreDistance { max_dist: f64 },
}

impl Association {
    /// Affinity of a detection with a predicted track box (higher is better).
    fn affinity(&self, det: &Box3d, trk: &Box3d) -> f64 {
        match self {
            Association::Giou3d { .. } => geometry::giou_3d(det, trk),
            Association::CentreDistance { .. } => -geometry::centre_distance(det, trk),
        }
    }

    /// Whether an assigned pair with this affinity is accepted.
    fn accepts(&self, affinity: f64) -> bool {
        match *self {
            Association::Giou3d { min_giou } => affinity >= min_giou,
            Association::CentreDistance { max_dist } => affinity >= -max_dist,
        }
    }
}

/// Which 3D box a reported track carries.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ReportedBox {
    /// The filter's state after this frame's update (AB3DMOT).
    #[default]
    Filtered,
    /// The detection matched (or born) this frame, unchanged.
    Raw,
}

/// Tracker settings for one class.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KalmanConfig {
    pub association: Association,
    /// Hits a track needs before it is reported (waived while `f < min_hits`).
    pub min_hits: u32,
    /// Consecutive missed frames after which a track is deleted.
    pub max_age: u32,
    /// Detections scoring below this are dropped before tracking.
    pub score_threshold: Option<f32>,
    pub reported: ReportedBox,
}

impl KalmanConfig {
    /// The AB3DMOT release's KITTI settings for PointRCNN detections
    /// (`AB3DMOT_libs/model.py`, `get_param`, `det_name == 'pointrcnn'`):
    /// Car: GIoU-3D >= -0.2, min_hits 3, max_age 2;
    /// Pedestrian: GIoU-3D >= -0.4, min_hits 1, max_age 4;
    /// Cyclist: centre distance <= 2 m, min_hits 3, max_age 4.
    /// No score threshold; filtered boxes reported. `None` for any other
    /// class name.
    pub fn for_class(class: &str) -> Option<KalmanConfig> {
        let (association, min_hits, max_age) = match class {
            "Car" => (Association::Giou3d { min_giou: -0.2 }, 3, 2),
            "Pedestrian" => (Association::Giou3d { min_giou: -0.4 }, 1, 4),
            "Cyclist" => (Association::CentreDistance { max_dist: 2.0 }, 3, 4),
            _ => return None,
        };
        Some(KalmanConfig {
            association,
            min_hits,
            max_age,
            score_threshold: None,
            reported: ReportedBox::Filtered,
        })
    }
}

impl KalmanConfig {
    /// These settings with the overrides that apply to this tracker
    /// (`min_hits`, `max_age`, `score_threshold`), checked by the same
    /// rules as the learned tracker's; the learned tracker's own settings
    /// are refused, naming the key.
    pub fn with_overrides(&self, overrides: &ConfigOverrides) -> Result<Self, ConfigError> {
        let learned_only = [
            ("history", overrides.history.is_some()),
            ("lambda_threshold", overrides.lambda_threshold.is_some()),
            ("edge_gate_m", overrides.edge_gate_m.is_some()),
            ("affinity_threshold", overrides.affinity_threshold.is_some()),
            ("crop_size", overrides.crop_size.is_some()),
            ("num_points", overrides.num_points.is_some()),
            ("selection_gates", overrides.selection_gates.is_some()),
            ("report_score", overrides.report_score.is_some()),
        ];
        if let Some((key, _)) = learned_only.into_iter().find(|&(_, set)| set) {
            return Err(ConfigError {
                key,
                problem: "is not a setting of the Kalman tracker".to_string(),
            });
        }
        let shared = Config {
            min_hits: self.min_hits,
            max_age: self.max_age,
            score_threshold: self.score_threshold,
            ..Config::default()
        }
        .with_overrides(overrides)?;
        Ok(KalmanConfig {
            min_hits: shared.min_hits,
            max_age: shared.max_age,
            score_threshold: shared.score_threshold,
            ..*self
        })
    }
}

/// Why a step failed. An `InvalidDetection` or `TooManyObjects` error
/// leaves the tracker untouched (the frame is not consumed); after the
/// others, discard it.
#[derive(Debug, Error, PartialEq)]
pub enum KalmanError {
    #[error("detection {index} has a non-finite 3D box or score, or a negative size")]
    InvalidDetection { index: usize },
    #[error("{tracks} live tracks and {detections} detections: {problem}")]
    TooManyObjects {
        tracks: usize,
        detections: usize,
        problem: String,
    },
    #[error("association failed: {0}")]
    Matching(#[from] MatchError),
    #[error("innovation covariance of track {id} is not invertible")]
    Singular { id: u64 },
}
#[derive(Clone, Debug)]
struct KalmanTrack {
    id: u64,
    filter: Filter,
    age: Age,
    /// Detection matched (or born from) in the latest step.
    last: Detection,
    last_index: usize,
}

/// AB3DMOT-style tracker of one class in one sequence.
#[derive(Clone, Debug)]
pub struct KalmanTracker {
    config: KalmanConfig,
    tracks: Vec<KalmanTrack>,
    lifecycle: Lifecycle,
}

impl KalmanTracker {
    pub fn new(config: KalmanConfig) -> Self {
        KalmanTracker {
            config,
            tracks: Vec::new(),
            lifecycle: Lifecycle::new(config.min_hits, config.max_age),
        }
    }

    /// Number of live tracks (reported or not).
    pub fn num_tracks(&self) -> usize {
        self.tracks.len()
    }

    /// Advance one frame with that frame's detections (in file order) and
    /// return the reported objects, ascending by id.
    pub fn step(&mut self, detections: &[Detection]) -> Result<Vec<Track>, KalmanError> {
        let (tracks, n) = (self.tracks.len(), detections.len());
        // The same bounds as the learned tracker: every detection may start
        // a track, and the association is M x N.
        limits::check_count(n, limits::MAX_DETECTIONS)
            .and_then(|()| limits::check_count(tracks + n, limits::MAX_TRACKLETS))
            .map_err(|problem| KalmanError::TooManyObjects {
                tracks,
                detections: n,
                problem,
            })?;
        if let Some(index) = detections
            .iter()
            .position(|d| !(d.box3d.is_valid() && d.score.is_finite()))
        {
            return Err(KalmanError::InvalidDetection { index });
        }
        let kept: Vec<usize> = (0..detections.len())
            .filter(|&i| {
                self.config
                    .score_threshold
                    .is_none_or(|t| detections[i].score >= f64::from(t))
            })
            .collect();

        for track in &mut self.tracks {
            track.filter.predict();
        }
        let det_of_track = self.associate(detections, &kept)?;

        let mut matched = vec![false; kept.len()];
        for (track, det) in self.tracks.iter_mut().zip(&det_of_track) {
            match *det {
                Some(k) => {
                    matched[k] = true;
                    let index = kept[k];
                    let d = detections[index];
                    track
                        .filter
                        .update(&measurement(&d.box3d))
                        .ok_or(KalmanError::Singular { id: track.id })?;
                    track.age.matched();
                    track.last = d;
                    track.last_index = index;
                }
                None => track.age.missed(),
            }
        }
        for (k, &index) in kept.iter().enumerate() {
            if !matched[k] {
                let d = detections[index];
                self.tracks.push(KalmanTrack {
                    id: self.lifecycle.birth(),
                    filter: Filter::new(&measurement(&d.box3d)),
                    age: Age::BORN,
                    last: d,
                    last_index: index,
                });
            }
        }

        let life = &self.lifecycle;
        let reports = self
            .tracks
            .iter()
            .filter(|t| life.reported(t.age))
            .map(|t| Track {
                id: t.id,
                box3d: match self.config.reported {
                    ReportedBox::Filtered => t.filter.box3d(),
                    ReportedBox::Raw => t.last.box3d,
                },
                score: t.last.score,
                bbox2d: t.last.bbox2d,
                detection: t.last_index,
            })
            .collect();
        self.tracks.retain(|t| !life.is_dead(t.age));
        self.lifecycle.end_frame();
        Ok(reports)
    }

    /// For each track, the position in `kept` of its accepted detection.
    fn associate(
        &self,
        detections: &[Detection],
        kept: &[usize],
    ) -> Result<Vec<Option<usize>>, KalmanError> {
        let (n, m) = (kept.len(), self.tracks.len());
        let predicted: Vec<Box3d> = self.tracks.iter().map(|t| t.filter.box3d()).collect();
        let assoc = self.config.association;
        let mut affinity = Vec::with_capacity(n * m);
        for &i in kept {
            let det = &detections[i].box3d;
            affinity.extend(predicted.iter().map(|trk| assoc.affinity(det, trk)));
        }
        let mut det_of_track = vec![None; m];
        for (k, t) in matching::linear_sum_assignment(&affinity, n, m, true)? {
            if assoc.accepts(affinity[k * m + t]) {
                det_of_track[t] = Some(k);
            }
        }
        Ok(det_of_track)
    }
}

#[cfg(test)]
mod tests;
