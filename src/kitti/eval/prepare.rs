//! What every pass of the sweep shares, computed once a sequence: the
//! trajectory of each ground-truth box, the ignore rules, the track of each
//! tracker box with the mean of its scores, and the `1 - overlap` costs.

use std::collections::HashMap;

use super::{Criterion, EvalSequence, ProtocolParams};
use crate::pipeline::geometry::{iou_2d, iou_3d};

/// One frame with its ignore flags and costs precomputed.
pub(super) struct PreparedFrame {
    /// Index of each ground-truth box's trajectory within the sequence.
    pub gt_trajectory: Vec<usize>,
    /// Whether each ground-truth box is ignored (neighbour class, occlusion,
    /// truncation).
    pub gt_ignored: Vec<bool>,
    /// Index of each tracker box's track within the sequence.
    pub tracker_track: Vec<usize>,
    /// Whether each tracker box is ignored if it stays unmatched (neighbour
    /// class, too short, inside a DontCare region).
    pub tracker_ignorable: Vec<bool>,
    /// Index of this frame's first tracker box among all tracker boxes of the
    /// evaluation (for the "matched in an earlier pass" flags).
    pub first_tracker_box: usize,
    /// `1 - overlap`, row-major `gt x tracker`.
    pub cost: Vec<f64>,
}

impl PreparedFrame {
    pub fn cost(&self, gt: usize, tracker: usize) -> f64 {
        self.cost[gt * self.tracker_track.len() + tracker]
    }
}

/// One sequence with its frames prepared.
pub(super) struct PreparedSequence {
    pub name: String,
    pub frames: Vec<PreparedFrame>,
    /// Number of ground-truth trajectories.
    pub trajectory_count: usize,
    /// Mean score of each track, from the boxes' own scores.
    pub track_mean: Vec<f64>,
    /// Number of boxes of each track.
    pub track_len: Vec<usize>,
}

/// The devkit's `boxoverlap(a, b, "a")`: intersection over the area of `a`.
pub(super) fn overlap_over_first(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let w = a[2].min(b[2]) - a[0].max(b[0]);
    let h = a[3].min(b[3]) - a[1].max(b[1]);
    if !(w > 0.0 && h > 0.0) {
        return 0.0;
    }
    let area = (a[2] - a[0]) * (a[3] - a[1]);
    if area > 0.0 {
        w * h / area
    } else {
        0.0
    }
}

/// Prepares `sequence`, whose first tracker box has the global index
/// `first_tracker_box`.
pub(super) fn prepare_sequence(
    sequence: &EvalSequence,
    first_tracker_box: usize,
    criterion: Criterion,
    params: &ProtocolParams,
) -> PreparedSequence {
    let mut trajectory_index: HashMap<i64, usize> = HashMap::new();
    let mut track_index: HashMap<i64, usize> = HashMap::new();
    let mut score_sum: Vec<f64> = Vec::new();
    let mut score_count: Vec<usize> = Vec::new();
    let mut next_tracker_box = first_tracker_box;
    let mut frames = Vec::with_capacity(sequence.frames.len());
    for frame in &sequence.frames {
        let gt_trajectory: Vec<usize> = frame
            .gt
            .iter()
            .map(|g| {
                let next = trajectory_index.len();
                *trajectory_index.entry(g.track_id).or_insert(next)
            })
            .collect();
        let gt_ignored: Vec<bool> = frame
            .gt
            .iter()
            .map(|g| {
                g.neighbour
                    || g.occlusion > params.max_occlusion
                    || g.truncation > params.max_truncation
            })
            .collect();
        let tracker_track: Vec<usize> = frame
            .tracker
            .iter()
            .map(|t| {
                let next = track_index.len();
                let track = *track_index.entry(t.track_id).or_insert(next);
                if track == score_sum.len() {
                    score_sum.push(0.0);
                    score_count.push(0);
                }
                score_sum[track] += t.score;
                score_count[track] += 1;
                track
            })
            .collect();
        let tracker_ignorable: Vec<bool> = frame
            .tracker
            .iter()
            .map(|t| {
                let height = (t.bbox2d[1] - t.bbox2d[3]).abs();
                t.neighbour
                    || height <= params.min_height
                    || frame
                        .dontcare
                        .iter()
                        .any(|d| overlap_over_first(&t.bbox2d, d) > 0.5)
            })
            .collect();
        let mut cost = Vec::with_capacity(frame.gt.len() * frame.tracker.len());
        for g in &frame.gt {
            for t in &frame.tracker {
                let overlap = match criterion {
                    Criterion::Iou3d => iou_3d(&g.box3d, &t.box3d),
                    Criterion::Iou2d => iou_2d(g.bbox2d, t.bbox2d),
                };
                cost.push(1.0 - overlap);
            }
        }
        frames.push(PreparedFrame {
            gt_trajectory,
            gt_ignored,
            tracker_track,
            tracker_ignorable,
            first_tracker_box: next_tracker_box,
            cost,
        });
        next_tracker_box += frame.tracker.len();
    }
    let track_mean = score_sum
        .iter()
        .zip(&score_count)
        .map(|(sum, &count)| sum / count as f64)
        .collect();
    PreparedSequence {
        name: sequence.name.clone(),
        frames,
        trajectory_count: trajectory_index.len(),
        track_mean,
        track_len: score_count,
    }
}
