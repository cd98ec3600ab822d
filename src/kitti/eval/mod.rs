//! The KITTI 3D multi-object tracking evaluation as AB3DMOT defines it: the
//! KITTI devkit's CLEAR MOT bookkeeping (`evaluate_tracking.py`) with 3D IoU
//! (or 2D IoU) matching, plus the score sweep giving sAMOTA, AMOTA and AMOTP.
//!
//!
//! This module owns the evaluation's types and entry points ([`Evaluator`],
//! [`evaluate`], [`evaluate_split`]); its parts: loading ground truth and results ([`load`]:
//! [`load_split`], [`build_sequence`]), the per-frame precomputation
//! (`prepare`: overlaps, ignore rules, track confidences), one pass's
//! association and CLEAR MOT counters (`clear`: TP, FP, FN, IDS, FRAG,
//! MT/PT/ML), the confidence sweep ([`sweep`]: [`sample_thresholds`],
//! sAMOTA, AMOTA, AMOTP) and the formatted table ([`table`]:
//! [`format_table`]).
//!
//! Protocol, as in AB3DMOT's `scripts/KITTI/evaluate.py` (rules re-implemented
//! here, not its code):
//! - Ground truth of the class and of its neighbour class (Van for Car,
//!   Person_sitting for Pedestrian) is loaded, plus DontCare regions. A
//!   ground-truth box is *ignored* when it is of the neighbour class, or its
//!   occlusion exceeds `max_occlusion` (2) or its truncation exceeds
//!   `max_truncation` (0). Ground truth has no height filter in that
//!   protocol.
//! - Every frame, ground truth and tracker boxes are associated by the
//!   Hungarian method minimising `1 - overlap`, pairs with
//!   `1 - overlap > 1 - min_overlap` forbidden (overlap is 3D IoU, or the 2D
//!   IoU of the image boxes).
//! - An unmatched tracker box is ignored (neither FP nor TP) when it is of the
//!   neighbour class, its image height `|y2 - y1|` is at most `min_height`
//!   (25 px), or more than half of its image box lies in one DontCare region.
//!   A matched ignored ground-truth box is an ignored TP, an unmatched one an
//!   ignored FN. As in the reference, a tracker box matched in *any earlier
//!   pass* of the sweep (the all-tracks pass first) is never ignored later.
//! - TP counts include ignored TPs (so do MOTP and recall); MOTA, MODA and
//!   sMOTA divide by the non-ignored ground-truth count. IDS and FRAG come
//!   from each ground-truth trajectory's list of matched tracker ids over the
//!   frames it is present in, with the devkit's exact conditions.
//! - Sweep: a track's confidence is the mean of its boxes' scores; a track
//!   under a threshold is removed whole. The pass over all tracks gives the
//!   matched confidences; sorted descending, they give up to
//!   `num_sample_points - 1` (40) thresholds at recall 1/40, 2/40, ...
//!   sAMOTA, AMOTA, AMOTP are the sums of sMOTA, MOTA, MOTP over those
//!   thresholds divided by 40 (recall levels never reached count 0). The
//!   CLEAR metrics are reported at the first threshold with the largest
//!   MOTA above 0 (else over all tracks), from one more pass at it.
//! - Replicated floating-point detail: the reference overwrites each box's
//!   score with its track's mean and re-averages those in every later pass,
//!   summing left to right (CPython up to 3.11); a mean can drift by an ulp
//!   and decide whether the track exactly at a threshold survives. Pass `j`
//!   here uses the `j`-fold re-averaged means, as there.
//!
//! Speed: overlaps and ignore flags are computed once per frame; the passes
//! at all thresholds associate in parallel (rayon); the order-dependent
//! bookkeeping then runs in threshold order, so results do not depend on the
//! thread count.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use thiserror::Error;

use crate::engine::matching::MatchError;
use crate::kitti::{KittiError, SeqmapEntry};
use crate::pipeline::geometry::Box3d;
use crate::sensor::ObjectClass;

mod clear;
pub mod load;
mod prepare;
pub mod selection;
pub mod sweep;
pub mod table;
#[cfg(test)]
mod tests;

pub use load::{build_sequence, load_split};
pub use sweep::sample_thresholds;
pub use table::{
    format_sweep_csv, format_table, format_threshold_free_table, SummaryValue, SWEEP_CSV_HEADER,
};

use clear::Pass;
use prepare::{prepare_sequence, PreparedSequence};

/// The threshold of the reference's first, all-tracks pass.
pub const ALL_TRACKS_THRESHOLD: f64 = -10000.0;

/// Errors of the evaluation.
#[derive(Debug, Error)]
pub enum EvalError {
    /// A label or results file is unreadable or malformed.
    #[error(transparent)]
    Kitti(#[from] KittiError),
    /// The same track id appears twice in one frame of a results file.
    #[error("{}:{line}: track id {track_id} occurs twice in frame {frame}", path.display())]
    DuplicateTrackId {
        path: PathBuf,
        line: usize,
        frame: u32,
        track_id: i64,
    },
    /// The evaluated sequences contain no (non-ignored) ground truth of the class.
    #[error("no non-ignored ground truth of class {class} in the evaluated sequences")]
    NoGroundTruth { class: ObjectClass },
    /// The assignment solver failed (non-finite overlap).
    #[error("sequence {sequence} frame {frame}: assignment failed: {source}")]
    Matching {
        sequence: String,
        frame: usize,
        #[source]
        source: MatchError,
    },
    /// A parameter outside its domain.
    #[error("invalid evaluation parameter: {0}")]
    InvalidConfig(String),
    /// A `--dump-selection` file is malformed or does not describe the
    /// detections it is measured against.
    #[error("{}:{line}: {problem}", path.display())]
    SelectionDump {
        path: PathBuf,
        line: usize,
        problem: String,
    },
}

/// The overlap that decides whether a tracker box can match a ground-truth box.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Criterion {
    /// 3D IoU of the boxes (the 3D-MOT protocol).
    Iou3d,
    /// IoU of the image boxes (the 2D MOT protocol, usually at 0.5).
    Iou2d,
}

/// Protocol parameters besides the class, the criterion and the threshold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProtocolParams {
    /// Ground truth with a larger truncation level is ignored (default 0).
    pub max_truncation: i64,
    /// Ground truth with a larger occlusion level is ignored (default 2).
    pub max_occlusion: i64,
    /// Unmatched tracker boxes at most this tall (pixels) are ignored (25).
    pub min_height: f64,
    /// Recall sample points of the sweep, zero recall included (41).
    pub num_sample_points: usize,
    /// Re-average the track confidences in every pass as the reference does
    /// (default `true`, for parity); `false` uses each track's mean of its
    /// boxes' scores in every pass.
    pub reference_reaveraging: bool,
    /// Also report the CLEAR metrics of the tracks whose mean score is at
    /// least this value, a threshold fixed beforehand (on training data),
    /// beside those at the best threshold found on the evaluated data itself.
    pub fixed_score_threshold: Option<f64>,
}

impl Default for ProtocolParams {
    fn default() -> Self {
        ProtocolParams {
            max_truncation: 0,
            max_occlusion: 2,
            min_height: 25.0,
            num_sample_points: 41,
            reference_reaveraging: true,
            fixed_score_threshold: None,
        }
    }
}

/// One ground-truth box of an evaluated frame.
#[derive(Clone, Debug, PartialEq)]
pub struct GtBox {
    pub track_id: i64,
    /// Of the neighbour class (Van for Car, Person_sitting for Pedestrian).
    pub neighbour: bool,
    pub truncation: i64,
    pub occlusion: i64,
    pub bbox2d: [f64; 4],
    pub box3d: Box3d,
}

/// One tracker box of an evaluated frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackerBox {
    pub track_id: i64,
    /// Reported as the neighbour class.
    pub neighbour: bool,
    pub bbox2d: [f64; 4],
    pub box3d: Box3d,
    /// The box's confidence (-1 when the results line has no score).
    pub score: f64,
}

/// Ground truth, DontCare regions and tracker output of one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EvalFrame {
    pub gt: Vec<GtBox>,
    /// DontCare regions `[x1, y1, x2, y2]`.
    pub dontcare: Vec<[f64; 4]>,
    pub tracker: Vec<TrackerBox>,
}

/// One sequence ready for evaluation.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalSequence {
    pub name: String,
    /// One entry a frame, `SeqmapEntry::devkit_frames` of them.
    pub frames: Vec<EvalFrame>,
}

/// CLEAR MOT and related metrics of one pass (fractions, not percentages).
#[derive(Clone, Debug, PartialEq)]
pub struct ClearMetrics {
    pub mota: f64,
    pub motp: f64,
    pub moda: f64,
    pub modp: f64,
    pub motal: f64,
    pub recall: f64,
    pub precision: f64,
    pub f1: f64,
    /// False alarms a frame.
    pub far: f64,
    /// True positives, ignored ones included (the devkit's `tp`).
    pub tp: usize,
    /// Ignored true positives (matched ignored ground truth).
    pub itp: usize,
    pub fp: usize,
    /// False negatives, ignored ones excluded.
    pub fn_: usize,
    /// Ignored false negatives.
    pub ifn: usize,
    pub ids: usize,
    pub frag: usize,
    /// Non-ignored ground-truth boxes (MOTA's denominator).
    pub n_gt: usize,
    /// Ignored ground-truth boxes.
    pub n_igt: usize,
    /// Tracker boxes evaluated (after the threshold).
    pub n_tr: usize,
    /// Ignored tracker boxes.
    pub n_itr: usize,
    /// Mostly tracked / partly tracked / mostly lost, as fractions of the
    /// non-ignored ground-truth trajectories.
    pub mt: f64,
    pub pt: f64,
    pub ml: f64,
    pub gt_trajectories: usize,
    pub ignored_trajectories: usize,
}

/// One threshold of the sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepPoint {
    pub threshold: f64,
    /// The recall level the threshold stands for.
    pub recall_level: f64,
    pub smota: f64,
    pub metrics: ClearMetrics,
}

/// The result of one evaluation (one class, criterion and threshold).
#[derive(Clone, Debug, PartialEq)]
pub struct EvalReport {
    pub class: ObjectClass,
    pub criterion: Criterion,
    pub min_overlap: f64,
    pub samota: f64,
    pub amota: f64,
    pub amotp: f64,
    /// The confidence threshold maximising MOTA ([`ALL_TRACKS_THRESHOLD`] when
    /// no threshold gives MOTA > 0).
    pub best_threshold: f64,
    /// CLEAR metrics at `best_threshold`.
    pub best: ClearMetrics,
    /// The all-tracks pass: MOTA with no score threshold at all.
    pub all_tracks: ClearMetrics,
    /// With [`ProtocolParams::fixed_score_threshold`]: that threshold and
    /// the CLEAR metrics of a pass of its own at it.
    pub at_fixed_threshold: Option<(f64, ClearMetrics)>,
    pub sweep: Vec<SweepPoint>,
}

/// Evaluation data with overlaps and ignore flags precomputed: build once,
/// evaluate at any number of overlap thresholds.
pub struct Evaluator {
    class: ObjectClass,
    criterion: Criterion,
    params: ProtocolParams,
    sequences: Vec<PreparedSequence>,
    /// Tracker boxes of all sequences (the "matched before" flags).
    tracker_box_count: usize,
    /// Frames of all sequences, as the devkit counts them.
    frame_count: usize,
}

impl Evaluator {
    /// Precomputes overlaps (`criterion`) and ignore flags.
    pub fn new(
        sequences: &[EvalSequence],
        class: ObjectClass,
        criterion: Criterion,
        params: ProtocolParams,
    ) -> Result<Self, EvalError> {
        if params.num_sample_points < 2 {
            return Err(EvalError::InvalidConfig(format!(
                "num_sample_points must be at least 2, got {}",
                params.num_sample_points
            )));
        }
        if !params.min_height.is_finite() {
            return Err(EvalError::InvalidConfig("min_height must be finite".into()));
        }
        if params.fixed_score_threshold.is_some_and(|t| !t.is_finite()) {
            return Err(EvalError::InvalidConfig(
                "the fixed score threshold must be finite".into(),
            ));
        }
        let mut first_tracker_boxes = Vec::with_capacity(sequences.len());
        let mut tracker_box_count = 0usize;
        for s in sequences {
            first_tracker_boxes.push(tracker_box_count);
            tracker_box_count += s.frames.iter().map(|f| f.tracker.len()).sum::<usize>();
        }
        let prepared: Vec<PreparedSequence> = sequences
            .par_iter()
            .zip(first_tracker_boxes.par_iter())
            .map(|(s, &first)| prepare_sequence(s, first, criterion, &params))
            .collect();
        let frame_count = sequences.iter().map(|s| s.frames.len()).sum();
        Ok(Evaluator {
            class,
            criterion,
            params,
            sequences: prepared,
            tracker_box_count,
            frame_count,
        })
    }

    /// Runs the full protocol at one overlap threshold: the all-tracks pass
    /// gives the thresholds, one pass at each gives the sweep, and one more
    /// at the best threshold the reported CLEAR metrics.
    pub fn evaluate(&self, min_overlap: f64) -> Result<EvalReport, EvalError> {
        if !(min_overlap.is_finite() && min_overlap > 0.0 && min_overlap <= 1.0) {
            return Err(EvalError::InvalidConfig(format!(
                "overlap threshold must lie in (0, 1], got {min_overlap}"
            )));
        }
        let max_cost = 1.0 - min_overlap;
        // As in the reference, a tracker box matched in any earlier pass is
        // never ignored later.
        let mut matched_before = vec![false; self.tracker_box_count];

        // the all-tracks pass: matched confidences and recall denominator
        let own_means = self.own_means();
        let all_tracks_pass =
            clear::associate(&self.sequences, &own_means, ALL_TRACKS_THRESHOLD, max_cost)?;
        clear::mark_matched(&self.sequences, &all_tracks_pass, &mut matched_before);
        let (all_tracks, matched_scores) = clear::count(
            &self.sequences,
            self.frame_count,
            &all_tracks_pass,
            &matched_before,
            true,
        );
        if all_tracks.n_gt == 0 {
            return Err(EvalError::NoGroundTruth { class: self.class });
        }
        let recall_denominator = all_tracks.tp + all_tracks.fn_;
        let (thresholds, recall_levels) = sample_thresholds(
            &matched_scores,
            recall_denominator,
            self.params.num_sample_points,
        );

        let track_means = self.track_means_by_pass(thresholds.len());
        let sweep = self.sweep(
            &thresholds,
            &recall_levels,
            &track_means[1..],
            max_cost,
            &mut matched_before,
        )?;
        let summary = self.summarise(&sweep);

        // the reference's final pass at the best threshold
        let final_pass = clear::associate(
            &self.sequences,
            &track_means[thresholds.len() + 1],
            summary.best_threshold,
            max_cost,
        )?;
        let best = self.record_pass(&final_pass, &mut matched_before);
        let at_fixed_threshold = match self.params.fixed_score_threshold {
            // A pass of its own, as if it were the only one: nothing the
            // sweep matched changes which of its boxes are ignored.
            Some(threshold) => {
                let pass = clear::associate(&self.sequences, &own_means, threshold, max_cost)?;
                let mut matched = vec![false; self.tracker_box_count];
                Some((threshold, self.record_pass(&pass, &mut matched)))
            }
            None => None,
        };
        Ok(EvalReport {
            class: self.class,
            criterion: self.criterion,
            min_overlap,
            samota: summary.samota,
            amota: summary.amota,
            amotp: summary.amotp,
            best_threshold: summary.best_threshold,
            best,
            all_tracks,
            at_fixed_threshold,
            sweep,
        })
    }

    /// Each track's mean of its boxes' scores, by sequence.
    fn own_means(&self) -> Vec<Vec<f64>> {
        self.sequences
            .iter()
            .map(|s| s.track_mean.clone())
            .collect()
    }

    /// Marks the matches of `pass` as matched before and counts it.
    fn record_pass(&self, pass: &Pass, matched_before: &mut [bool]) -> ClearMetrics {
        clear::mark_matched(&self.sequences, pass, matched_before);
        clear::count(
            &self.sequences,
            self.frame_count,
            pass,
            matched_before,
            false,
        )
        .0
    }
}

/// Convenience: precompute and evaluate at one threshold with the default
/// protocol parameters.
pub fn evaluate(
    sequences: &[EvalSequence],
    class: ObjectClass,
    criterion: Criterion,
    min_overlap: f64,
) -> Result<EvalReport, EvalError> {
    Evaluator::new(sequences, class, criterion, ProtocolParams::default())?.evaluate(min_overlap)
}

/// Evaluates a results directory (`results_dir/<seq>.txt`) against
/// `labels_dir` for every class at every overlap threshold, class-major:
/// the rows of `autoselect eval`.
pub fn evaluate_split(
    labels_dir: &Path,
    results_dir: &Path,
    seqmap: &[SeqmapEntry],
    classes: &[ObjectClass],
    criterion: Criterion,
    params: ProtocolParams,
    min_overlaps: &[f64],
) -> Result<Vec<EvalReport>, EvalError> {
    let mut reports = Vec::with_capacity(classes.len() * min_overlaps.len());
    for &class in classes {
        let seqs = load_split(labels_dir, results_dir, seqmap, class)?;
        let evaluator = Evaluator::new(&seqs, class, criterion, params)?;
        for &min_overlap in min_overlaps {
            reports.push(evaluator.evaluate(min_overlap)?);
        }
    }
    Ok(reports)
}
