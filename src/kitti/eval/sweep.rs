//! The confidence sweep: the thresholds at the recall levels
//! ([`sample_thresholds`]), the track confidences of each pass (with the
//! reference's re-averaging), one pass a threshold, and the sums giving
//! sAMOTA, AMOTA and AMOTP.

use rayon::prelude::*;

use super::clear::{self, Pass};
use super::{EvalError, Evaluator, SweepPoint, ALL_TRACKS_THRESHOLD};

/// Confidence thresholds of the sweep, with the recall level each stands
/// for, as AB3DMOT's `getThresholds`: `scores` are the confidences of the
/// matched tracker boxes of the all-tracks pass, `num_gt` its TP + FN. Sorted
/// descending, score `i` (recall `(i+1)/num_gt`) is taken for the next recall
/// level `r` unless the next score's recall `(i+2)/num_gt` is closer to `r`
/// (the last score is always taken); the first level (recall 0) is dropped.
pub fn sample_thresholds(
    scores: &[f64],
    num_gt: usize,
    num_sample_points: usize,
) -> (Vec<f64>, Vec<f64>) {
    let mut sorted = scores.to_vec();
    sorted.sort_by(|a, b| b.total_cmp(a));
    let n = num_gt as f64;
    let step = 1.0 / (num_sample_points as f64 - 1.0);
    let mut current = 0.0f64;
    let mut thresholds = Vec::new();
    let mut recalls = Vec::new();
    let len = sorted.len();
    for (i, &score) in sorted.iter().enumerate() {
        let l_recall = (i + 1) as f64 / n;
        let last = i + 1 == len;
        let r_recall = if last { l_recall } else { (i + 2) as f64 / n };
        if (r_recall - current) < (current - l_recall) && !last {
            continue;
        }
        thresholds.push(score);
        recalls.push(current);
        current += step;
    }
    if thresholds.is_empty() {
        return (thresholds, recalls);
    }
    (thresholds[1..].to_vec(), recalls[1..].to_vec())
}

/// The sweep's aggregates.
pub(super) struct SweepSummary {
    pub samota: f64,
    pub amota: f64,
    pub amotp: f64,
    /// The first threshold with the largest MOTA above 0, else
    /// [`ALL_TRACKS_THRESHOLD`].
    pub best_threshold: f64,
}

impl Evaluator {
    /// The track confidences of the all-tracks pass (index 0) and of every
    /// later pass, `threshold_count + 1` of them (the thresholds' and the
    /// final one). The reference overwrites every box's score with its
    /// track's mean and recomputes the means from those in every later pass,
    /// so pass j sees the j-fold re-averaged mean (which can move by an ulp,
    /// and decides whether the track exactly at a threshold survives).
    pub(super) fn track_means_by_pass(&self, threshold_count: usize) -> Vec<Vec<Vec<f64>>> {
        let own_means: Vec<Vec<f64>> = self
            .sequences
            .iter()
            .map(|s| s.track_mean.clone())
            .collect();
        let mut means = Vec::with_capacity(threshold_count + 2);
        means.push(own_means);
        for pass in 1..=threshold_count + 1 {
            let next = if self.params.reference_reaveraging {
                self.reaverage(&means[pass - 1])
            } else {
                means[0].clone()
            };
            means.push(next);
        }
        means
    }

    /// Each track's mean of `n` copies of its previous mean, summed left to
    /// right as CPython's `sum` (up to 3.11) does.
    fn reaverage(&self, previous: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.sequences
            .iter()
            .zip(previous)
            .map(|(sequence, means)| {
                means
                    .iter()
                    .zip(&sequence.track_len)
                    .map(|(&mean, &n)| {
                        let mut sum = 0.0f64;
                        for _ in 0..n {
                            sum += mean;
                        }
                        sum / n as f64
                    })
                    .collect()
            })
            .collect()
    }

    /// One pass a threshold: the associations in parallel, then the
    /// order-dependent bookkeeping in threshold order. `track_means[i]` are
    /// the confidences of the pass at `thresholds[i]`.
    pub(super) fn sweep(
        &self,
        thresholds: &[f64],
        recall_levels: &[f64],
        track_means: &[Vec<Vec<f64>>],
        max_cost: f64,
        matched_before: &mut [bool],
    ) -> Result<Vec<SweepPoint>, EvalError> {
        let passes: Vec<Pass> = thresholds
            .par_iter()
            .zip(track_means)
            .map(|(&threshold, means)| {
                clear::associate(&self.sequences, means, threshold, max_cost)
            })
            // Collected before the `?` so that the error reported is the one
            // of the lowest threshold, whichever thread finished first.
            .collect::<Vec<_>>()
            .into_iter()
            .collect::<Result<_, _>>()?;
        let points = passes
            .iter()
            .zip(recall_levels)
            .map(|(pass, &recall_level)| {
                let metrics = self.record_pass(pass, matched_before);
                let n_gt = metrics.n_gt as f64;
                let errors = (metrics.fn_ + metrics.fp + metrics.ids) as f64;
                let smota = (1.0 - (errors - (1.0 - recall_level) * n_gt) / (recall_level * n_gt))
                    .clamp(0.0, 1.0);
                SweepPoint {
                    threshold: pass.threshold,
                    recall_level,
                    smota,
                    metrics,
                }
            })
            .collect();
        Ok(points)
    }

    /// The sums over the sweep's points, divided by the number of recall
    /// levels (levels never reached count 0), and the best threshold.
    pub(super) fn summarise(&self, sweep: &[SweepPoint]) -> SweepSummary {
        let levels = self.params.num_sample_points as f64 - 1.0;
        let mut best_mota = 0.0;
        let mut best_threshold = ALL_TRACKS_THRESHOLD;
        for point in sweep {
            if point.metrics.mota > best_mota {
                best_mota = point.metrics.mota;
                best_threshold = point.threshold;
            }
        }
        SweepSummary {
            samota: sweep.iter().map(|p| p.smota).sum::<f64>() / levels,
            amota: sweep.iter().map(|p| p.metrics.mota).sum::<f64>() / levels,
            amotp: sweep.iter().map(|p| p.metrics.motp).sum::<f64>() / levels,
            best_threshold,
        }
    }
}
