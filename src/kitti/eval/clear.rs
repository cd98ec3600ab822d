//! One pass of the protocol at one confidence threshold: the Hungarian
//! association of every frame, the devkit's CLEAR MOT bookkeeping (TP, FP,
//! FN and their ignored variants, IDS, FRAG, MT/PT/ML) and the metrics
//! derived from the counts.

use super::prepare::{PreparedFrame, PreparedSequence};
use super::{ClearMetrics, EvalError};
use crate::engine::matching::{linear_sum_assignment, MatchError};

/// Whether a track with mean confidence `mean` survives `threshold` (the
/// reference removes a track when `mean < threshold`).
pub(super) fn is_active(mean: f64, threshold: f64) -> bool {
    mean.partial_cmp(&threshold) != Some(std::cmp::Ordering::Less)
}

/// The association of one pass.
pub(super) struct Pass {
    pub threshold: f64,
    /// Per sequence, the confidence of each track in this pass.
    pub track_means: Vec<Vec<f64>>,
    /// Per sequence and frame, for every ground-truth box (row order) the
    /// index of its matched tracker box within the frame, or -1.
    pub matches: Vec<Vec<Vec<i32>>>,
}

/// Associates every frame of `sequences` among the tracks whose confidence
/// (`track_means`, per sequence) survives `threshold`.
pub(super) fn associate(
    sequences: &[PreparedSequence],
    track_means: &[Vec<f64>],
    threshold: f64,
    max_cost: f64,
) -> Result<Pass, EvalError> {
    let matches = sequences
        .iter()
        .zip(track_means)
        .map(|(sequence, means)| {
            sequence
                .frames
                .iter()
                .enumerate()
                .map(|(index, frame)| {
                    associate_frame(frame, means, threshold, max_cost).map_err(|source| {
                        EvalError::Matching {
                            sequence: sequence.name.clone(),
                            frame: index,
                            source,
                        }
                    })
                })
                .collect::<Result<Vec<_>, _>>()
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Pass {
        threshold,
        track_means: track_means.to_vec(),
        matches,
    })
}

/// Hungarian association of one frame among the tracker boxes whose track
/// survives `threshold`: minimum total `1 - overlap` over a maximum number of
/// allowed pairs (cost `<= max_cost`), as the devkit's Munkres with its
/// prohibitive cost for forbidden pairs.
fn associate_frame(
    frame: &PreparedFrame,
    track_mean: &[f64],
    threshold: f64,
    max_cost: f64,
) -> Result<Vec<i32>, MatchError> {
    let gt_count = frame.gt_trajectory.len();
    let tracker_count = frame.tracker_track.len();
    let mut matches = vec![-1i32; gt_count];
    if gt_count == 0 || tracker_count == 0 {
        return Ok(matches);
    }
    let active: Vec<usize> = (0..tracker_count)
        .filter(|&j| is_active(track_mean[frame.tracker_track[j]], threshold))
        .collect();
    let allowed = |i: usize, j: usize| frame.cost(i, j) <= max_cost;
    if !(0..gt_count).any(|i| active.iter().any(|&j| allowed(i, j))) {
        return Ok(matches);
    }
    let active_count = active.len();
    // one forbidden pair more always costs more than any allowed costs (each
    // at most 1) can save, so the optimum maximises the allowed pairs first
    let forbidden = (gt_count.min(active_count) + 1) as f64;
    let mut cost = Vec::with_capacity(gt_count * active_count);
    for i in 0..gt_count {
        for &j in &active {
            cost.push(if allowed(i, j) {
                frame.cost(i, j)
            } else {
                forbidden
            });
        }
    }
    for (i, a) in linear_sum_assignment(&cost, gt_count, active_count, false)? {
        let j = active[a];
        if allowed(i, j) {
            matches[i] = j as i32;
        }
    }
    Ok(matches)
}

/// Marks the tracker boxes matched in `pass` in `matched_before` (indexed by
/// the global tracker box index).
pub(super) fn mark_matched(
    sequences: &[PreparedSequence],
    pass: &Pass,
    matched_before: &mut [bool],
) {
    for (sequence, sequence_matches) in sequences.iter().zip(&pass.matches) {
        for (frame, matches) in sequence.frames.iter().zip(sequence_matches) {
            for &j in matches {
                if j >= 0 {
                    matched_before[frame.first_tracker_box + j as usize] = true;
                }
            }
        }
    }
}

/// The devkit's bookkeeping of one pass over `frame_count` frames.
/// `matched_before` marks tracker boxes matched in this or any earlier pass.
/// Returns the metrics and, when `collect_scores`, the confidences of all
/// matches.
pub(super) fn count(
    sequences: &[PreparedSequence],
    frame_count: usize,
    pass: &Pass,
    matched_before: &[bool],
    collect_scores: bool,
) -> (ClearMetrics, Vec<f64>) {
    let mut tally = Tally::default();
    let mut scores = collect_scores.then(Vec::new);
    for ((sequence, sequence_matches), means) in
        sequences.iter().zip(&pass.matches).zip(&pass.track_means)
    {
        // per trajectory: (matched track or -1, ignored) over its frames
        let mut trajectories: Vec<Vec<(i64, bool)>> = vec![Vec::new(); sequence.trajectory_count];
        for (frame, matches) in sequence.frames.iter().zip(sequence_matches) {
            let frame_view = FrameInPass {
                frame,
                matches,
                means,
                threshold: pass.threshold,
                matched_before,
            };
            tally.add_frame(&frame_view, &mut trajectories, scores.as_mut());
        }
        for trajectory in trajectories.iter().filter(|t| !t.is_empty()) {
            tally.add_trajectory(trajectory);
        }
    }
    (tally.metrics(frame_count), scores.unwrap_or_default())
}

/// One prepared frame as one pass sees it.
struct FrameInPass<'a> {
    frame: &'a PreparedFrame,
    matches: &'a [i32],
    means: &'a [f64],
    threshold: f64,
    matched_before: &'a [bool],
}

/// The running counts of one pass.
#[derive(Default)]
struct Tally {
    /// Matched ground truth, ignored included.
    true_positives: usize,
    ignored_true_positives: usize,
    false_positives: usize,
    /// Unmatched non-ignored ground truth.
    false_negatives: usize,
    ignored_false_negatives: usize,
    id_switches: usize,
    fragmentations: usize,
    gt_boxes: usize,
    ignored_gt_boxes: usize,
    tracker_boxes: usize,
    ignored_tracker_boxes: usize,
    /// Sum of the overlaps of all matches (MOTP).
    total_overlap: f64,
    /// Sum over frames of the mean overlap of the non-ignored matches (MODP).
    modp_sum: f64,
    mostly_tracked: usize,
    partly_tracked: usize,
    mostly_lost: usize,
    trajectories: usize,
    ignored_trajectories: usize,
}

impl Tally {
    /// Counts one frame, appending each ground-truth box's outcome to its
    /// trajectory and the confidences of the matches to `scores`.
    fn add_frame(
        &mut self,
        view: &FrameInPass<'_>,
        trajectories: &mut [Vec<(i64, bool)>],
        mut scores: Option<&mut Vec<f64>>,
    ) {
        let frame = view.frame;
        let tracker_count = frame.tracker_track.len();
        let mut tracker_matched = vec![false; tracker_count];
        let mut frame_true_positives = 0usize;
        let mut frame_ignored_true_positives = 0usize;
        let mut frame_ignored_false_negatives = 0usize;
        let mut frame_overlap = 0.0f64;
        for (i, &matched) in view.matches.iter().enumerate() {
            let ignored = frame.gt_ignored[i];
            let trajectory = &mut trajectories[frame.gt_trajectory[i]];
            if matched >= 0 {
                let j = matched as usize;
                tracker_matched[j] = true;
                let overlap = 1.0 - frame.cost(i, j);
                self.true_positives += 1;
                frame_true_positives += 1;
                self.total_overlap += overlap;
                if let Some(scores) = scores.as_deref_mut() {
                    scores.push(view.means[frame.tracker_track[j]]);
                }
                if ignored {
                    frame_ignored_true_positives += 1;
                } else {
                    frame_overlap += overlap;
                }
                trajectory.push((frame.tracker_track[j] as i64, ignored));
            } else {
                if ignored {
                    frame_ignored_false_negatives += 1;
                } else {
                    self.false_negatives += 1;
                }
                trajectory.push((-1, ignored));
            }
        }
        let mut active = 0usize;
        let mut frame_ignored_tracker_boxes = 0usize;
        for (j, &matched) in tracker_matched.iter().enumerate() {
            if !is_active(view.means[frame.tracker_track[j]], view.threshold) {
                continue;
            }
            active += 1;
            if frame.tracker_ignorable[j]
                && !view.matched_before[frame.first_tracker_box + j]
                && !matched
            {
                frame_ignored_tracker_boxes += 1;
            }
        }
        let frame_ignored_gt = frame_ignored_false_negatives + frame_ignored_true_positives;
        self.tracker_boxes += active;
        self.ignored_tracker_boxes += frame_ignored_tracker_boxes;
        self.ignored_true_positives += frame_ignored_true_positives;
        self.ignored_false_negatives += frame_ignored_false_negatives;
        self.gt_boxes += view.matches.len() - frame_ignored_gt;
        self.ignored_gt_boxes += frame_ignored_gt;
        self.false_positives += active - frame_true_positives - frame_ignored_tracker_boxes;
        let scored_true_positives = frame_true_positives - frame_ignored_true_positives;
        self.modp_sum += if scored_true_positives != 0 {
            frame_overlap / scored_true_positives as f64
        } else {
            1.0
        };
    }

    /// Counts one ground-truth trajectory (present in at least one frame).
    fn add_trajectory(&mut self, trajectory: &[(i64, bool)]) {
        self.trajectories += 1;
        match trajectory_outcome(trajectory) {
            TrajectoryOutcome::Ignored => self.ignored_trajectories += 1,
            TrajectoryOutcome::Scored { ids, frag, class } => {
                self.id_switches += ids;
                self.fragmentations += frag;
                match class {
                    TrackedClass::Mostly => self.mostly_tracked += 1,
                    TrackedClass::Partly => self.partly_tracked += 1,
                    TrackedClass::Lost => self.mostly_lost += 1,
                }
            }
        }
    }

    /// The metrics of the counts, over `frame_count` frames.
    fn metrics(&self, frame_count: usize) -> ClearMetrics {
        let tp = self.true_positives as f64;
        let fp = self.false_positives as f64;
        let misses = self.false_negatives as f64;
        let (recall, precision) = if self.false_positives + self.true_positives == 0
            || self.true_positives + self.false_negatives == 0
        {
            (0.0, 0.0)
        } else {
            (tp / (tp + misses), tp / (fp + tp))
        };
        let f1 = if recall + precision == 0.0 {
            0.0
        } else {
            2.0 * precision * recall / (precision + recall)
        };
        let frames = frame_count as f64;
        let gt_boxes = self.gt_boxes as f64;
        let id_switches = self.id_switches as f64;
        let (mota, moda, motal) = if self.gt_boxes == 0 {
            (f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY)
        } else {
            let motal = if self.id_switches == 0 {
                1.0 - (misses + fp) / gt_boxes
            } else {
                1.0 - (misses + fp + id_switches.log10()) / gt_boxes
            };
            (
                1.0 - (misses + fp + id_switches) / gt_boxes,
                1.0 - (misses + fp) / gt_boxes,
                motal,
            )
        };
        let motp = if self.true_positives == 0 {
            0.0
        } else {
            self.total_overlap / tp
        };
        let scored = self.trajectories - self.ignored_trajectories;
        let fraction = |count: usize| {
            if scored == 0 {
                0.0
            } else {
                count as f64 / scored as f64
            }
        };
        ClearMetrics {
            mota,
            motp,
            moda,
            modp: if frame_count == 0 {
                0.0
            } else {
                self.modp_sum / frames
            },
            motal,
            recall,
            precision,
            f1,
            far: if frame_count == 0 { 0.0 } else { fp / frames },
            tp: self.true_positives,
            itp: self.ignored_true_positives,
            fp: self.false_positives,
            fn_: self.false_negatives,
            ifn: self.ignored_false_negatives,
            ids: self.id_switches,
            frag: self.fragmentations,
            n_gt: self.gt_boxes,
            n_igt: self.ignored_gt_boxes,
            n_tr: self.tracker_boxes,
            n_itr: self.ignored_tracker_boxes,
            mt: fraction(self.mostly_tracked),
            pt: fraction(self.partly_tracked),
            ml: fraction(self.mostly_lost),
            gt_trajectories: self.trajectories,
            ignored_trajectories: self.ignored_trajectories,
        }
    }
}

#[derive(Debug, PartialEq)]
pub(super) enum TrackedClass {
    Mostly,
    Partly,
    Lost,
}

#[derive(Debug, PartialEq)]
pub(super) enum TrajectoryOutcome {
    Ignored,
    Scored {
        ids: usize,
        frag: usize,
        class: TrackedClass,
    },
}

/// The devkit's per-trajectory ID switches, fragmentations and MT/PT/ML from
/// the matched track (-1 none) and ignored flag of each frame the
/// ground-truth trajectory is present in.
pub(super) fn trajectory_outcome(trajectory: &[(i64, bool)]) -> TrajectoryOutcome {
    let n = trajectory.len();
    if trajectory.iter().all(|&(_, ignored)| ignored) {
        return TrajectoryOutcome::Ignored;
    }
    if trajectory.iter().all(|&(track, _)| track == -1) {
        return TrajectoryOutcome::Scored {
            ids: 0,
            frag: 0,
            class: TrackedClass::Lost,
        };
    }
    let track = |k: usize| trajectory[k].0;
    let ignored = |k: usize| trajectory[k].1;
    let mut last_id = track(0);
    let mut tracked = usize::from(track(0) >= 0);
    let (mut ids, mut frag) = (0usize, 0usize);
    for f in 1..n {
        if ignored(f) {
            last_id = -1;
            continue;
        }
        if last_id != track(f) && last_id != -1 && track(f) != -1 && track(f - 1) != -1 {
            ids += 1;
        }
        if f < n - 1
            && track(f - 1) != track(f)
            && last_id != -1
            && track(f) != -1
            && track(f + 1) != -1
        {
            frag += 1;
        }
        if track(f) != -1 {
            tracked += 1;
            last_id = track(f);
        }
    }
    if n > 1 {
        let f = n - 1;
        if track(f - 1) != track(f) && last_id != -1 && track(f) != -1 && !ignored(f) {
            frag += 1;
        }
    }
    let considered = n - trajectory.iter().filter(|&&(_, ignored)| ignored).count();
    let ratio = tracked as f64 / considered as f64;
    let class = if ratio > 0.8 {
        TrackedClass::Mostly
    } else if ratio < 0.2 {
        TrackedClass::Lost
    } else {
        TrackedClass::Partly
    };
    TrajectoryOutcome::Scored { ids, frag, class }
}
