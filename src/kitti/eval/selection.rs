//! The paper's detection-selection measure (Weng & Kitani, AutoSelect):
//! which share of the false-positive detections a selector drops and how
//! many points of detection recall that costs. Detections are labelled
//! against the ground truth of their frame by a Hungarian assignment
//! maximising the total 3D IoU over the class and its neighbour class; a
//! pair counts when its IoU reaches the threshold (0.25 in the paper). A
//! detection matched to a counted ground-truth box is a true positive; one
//! matched to an ignored box (the neighbour class, e.g. a Van for Car, or
//! too occluded or truncated, as in the CLEAR evaluation) is ignored, as is
//! an unmatched one at most `min_height` pixels tall or inside a DontCare
//! region; every other detection is a false positive. Recall is over the
//! counted ground-truth boxes.
//!
//! The selection comes from `autoselect track --dump-selection` (one row a
//! detection: `seq,frame,det,score,kept,tau_or_lambda`), the detections
//! from the files that run read.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::prepare::overlap_over_first;
use super::{EvalError, EvalFrame, ProtocolParams};
use crate::engine::matching::linear_sum_assignment;
use crate::kitti::Detection;
use crate::pipeline::geometry::iou_3d;

/// What a detection is against the ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DetectionLabel {
    TruePositive,
    FalsePositive,
    /// Neither: matched to an ignored ground-truth box, too small, or in a
    /// DontCare region.
    Ignored,
}

/// Labels the detections of one frame (in their order) against its ground
/// truth and DontCare regions; `sequence` and `frame_index` name it in errors.
pub fn label_detections(
    sequence: &str,
    frame_index: usize,
    frame: &EvalFrame,
    detections: &[&Detection],
    min_iou: f64,
    params: &ProtocolParams,
) -> Result<Vec<DetectionLabel>, EvalError> {
    let (n, m) = (detections.len(), frame.gt.len());
    let iou: Vec<f64> = detections
        .iter()
        .flat_map(|d| frame.gt.iter().map(move |g| iou_3d(&d.box3d, &g.box3d)))
        .collect();
    let mut matched: Vec<Option<usize>> = vec![None; n];
    let pairs = linear_sum_assignment(&iou, n, m, true).map_err(|source| EvalError::Matching {
        sequence: sequence.to_string(),
        frame: frame_index,
        source,
    })?;
    for (i, j) in pairs {
        if iou[i * m + j] >= min_iou {
            matched[i] = Some(j);
        }
    }
    Ok(detections
        .iter()
        .zip(matched)
        .map(|(d, gt)| match gt {
            Some(j) => {
                let g = &frame.gt[j];
                if g.neighbour
                    || g.occlusion > params.max_occlusion
                    || g.truncation > params.max_truncation
                {
                    DetectionLabel::Ignored
                } else {
                    DetectionLabel::TruePositive
                }
            }
            None => {
                let height = (d.bbox2d[3] - d.bbox2d[1]).abs();
                let in_dontcare = frame
                    .dontcare
                    .iter()
                    .any(|region| overlap_over_first(&d.bbox2d, region) > 0.5);
                if height <= params.min_height || in_dontcare {
                    DetectionLabel::Ignored
                } else {
                    DetectionLabel::FalsePositive
                }
            }
        })
        .collect())
}

/// The ground-truth boxes of a frame that recall counts.
fn counted_ground_truth(frame: &EvalFrame, params: &ProtocolParams) -> usize {
    frame
        .gt
        .iter()
        .filter(|g| {
            !g.neighbour
                && g.occlusion <= params.max_occlusion
                && g.truncation <= params.max_truncation
        })
        .count()
}

/// One row of a `--dump-selection` file.
#[derive(Clone, Debug, PartialEq)]
pub struct SelectionRow {
    pub sequence: String,
    pub frame: u32,
    /// Index among the frame's detections of the class, in file order.
    pub detection: usize,
    pub score: f64,
    pub kept: bool,
    /// The frame's tau (frame-level selection) or the detection's lambda
    /// (instance-level); `None` for selection `none`.
    pub tau_or_lambda: Option<f64>,
    /// 1-based line in the dump.
    pub line: usize,
}

/// The header line `track --dump-selection` writes.
pub const SELECTION_DUMP_HEADER: &str = "seq,frame,det,score,kept,tau_or_lambda";

/// Parses the text of a `--dump-selection` file; `path` names it in errors.
pub fn parse_selection_dump(text: &str, path: &Path) -> Result<Vec<SelectionRow>, EvalError> {
    let bad = |line: usize, problem: String| EvalError::SelectionDump {
        path: path.to_path_buf(),
        line,
        problem,
    };
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    match lines.next() {
        Some((_, header)) if header.trim_end() == SELECTION_DUMP_HEADER => {}
        _ => {
            return Err(bad(
                1,
                format!("expected the header `{SELECTION_DUMP_HEADER}`"),
            ))
        }
    }
    let mut rows = Vec::new();
    for (line, content) in lines {
        if content.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = content.trim_end().split(',').collect();
        if fields.len() != 6 {
            return Err(bad(line, format!("{} fields, expected 6", fields.len())));
        }
        let number = |k: usize, name: &str| {
            fields[k]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    bad(
                        line,
                        format!("{name} `{}` is not a finite number", fields[k]),
                    )
                })
        };
        let index = |k: usize, name: &str| {
            fields[k]
                .parse::<usize>()
                .map_err(|_| bad(line, format!("{name} `{}` is not an index", fields[k])))
        };
        let frame = u32::try_from(index(1, "frame")?)
            .map_err(|_| bad(line, format!("frame `{}` is too large", fields[1])))?;
        let kept = match fields[4] {
            "1" => true,
            "0" => false,
            other => return Err(bad(line, format!("kept `{other}` is neither 0 nor 1"))),
        };
        rows.push(SelectionRow {
            sequence: fields[0].to_string(),
            frame,
            detection: index(2, "det")?,
            score: number(3, "score")?,
            kept,
            tau_or_lambda: match fields[5] {
                "" => None,
                _ => Some(number(5, "tau_or_lambda")?),
            },
            line,
        });
    }
    Ok(rows)
}

/// Counts of one selection against the ground truth.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SelectionReport {
    /// Counted ground-truth boxes (recall's denominator).
    pub ground_truth: usize,
    pub true_positives: usize,
    pub false_positives: usize,
    pub ignored: usize,
    /// True positives the selector dropped.
    pub tp_dropped: usize,
    /// False positives the selector dropped.
    pub fp_dropped: usize,
}

impl SelectionReport {
    /// Share of the false positives dropped (0 without any).
    pub fn fp_removed(&self) -> f64 {
        ratio(self.fp_dropped, self.false_positives)
    }

    /// Share of the true positives kept (1 without any).
    pub fn tp_kept(&self) -> f64 {
        1.0 - ratio(self.tp_dropped, self.true_positives)
    }

    /// Detection recall of all detections.
    pub fn recall_before(&self) -> f64 {
        ratio(self.true_positives, self.ground_truth)
    }

    /// Detection recall of the kept detections.
    pub fn recall_after(&self) -> f64 {
        ratio(self.true_positives - self.tp_dropped, self.ground_truth)
    }
}

fn ratio(part: usize, whole: usize) -> f64 {
    if whole == 0 {
        0.0
    } else {
        part as f64 / whole as f64
    }
}

/// One sequence's inputs to the measure: its ground-truth frames (from
/// [`super::build_sequence`] with no results) and the detections the
/// tracker read.
pub struct SelectionSequence<'a> {
    pub name: &'a str,
    pub frames: &'a [EvalFrame],
    pub detections: &'a [Detection],
    /// The detections' file, for errors.
    pub detections_path: PathBuf,
}

/// The measure over `sequences` for the rows of a dump (`dump` names it in
/// errors). Every detection of every frame the dump covers must have its
/// row, with the detection's own score: a dump of other detections is an
/// error, not a silently wrong measure.
pub fn selection_report(
    sequences: &[SelectionSequence],
    rows: &[SelectionRow],
    dump: &Path,
    min_iou: f64,
    params: &ProtocolParams,
) -> Result<SelectionReport, EvalError> {
    let bad = |line: usize, problem: String| EvalError::SelectionDump {
        path: dump.to_path_buf(),
        line,
        problem,
    };
    // Rows by sequence and frame, in detection order.
    let mut by_frame: BTreeMap<(&str, u32), Vec<&SelectionRow>> = BTreeMap::new();
    for row in rows {
        by_frame
            .entry((row.sequence.as_str(), row.frame))
            .or_default()
            .push(row);
    }
    let mut report = SelectionReport::default();
    for sequence in sequences {
        let mut detections: BTreeMap<u32, Vec<&Detection>> = BTreeMap::new();
        for d in sequence.detections {
            detections.entry(d.frame).or_default().push(d);
        }
        for (f, frame) in sequence.frames.iter().enumerate() {
            let f = u32::try_from(f).unwrap_or(u32::MAX);
            report.ground_truth += counted_ground_truth(frame, params);
            let frame_detections = detections.remove(&f).unwrap_or_default();
            let frame_rows = by_frame.remove(&(sequence.name, f)).unwrap_or_default();
            if frame_rows.len() != frame_detections.len() {
                let line = frame_rows.first().map_or(0, |r| r.line);
                return Err(bad(
                    line,
                    format!(
                        "sequence {} frame {f}: {} rows for the {} detections of {}",
                        sequence.name,
                        frame_rows.len(),
                        frame_detections.len(),
                        sequence.detections_path.display()
                    ),
                ));
            }
            for (j, (row, d)) in frame_rows.iter().zip(&frame_detections).enumerate() {
                if row.detection != j || row.score != d.score {
                    return Err(bad(
                        row.line,
                        format!(
                            "det {} score {} is not detection {j} of frame {f} in {} (line {}, score {})",
                            row.detection,
                            row.score,
                            sequence.detections_path.display(),
                            d.line,
                            d.score
                        ),
                    ));
                }
            }
            let labels = label_detections(
                sequence.name,
                f as usize,
                frame,
                &frame_detections,
                min_iou,
                params,
            )?;
            for (label, row) in labels.iter().zip(&frame_rows) {
                match label {
                    DetectionLabel::TruePositive => {
                        report.true_positives += 1;
                        report.tp_dropped += usize::from(!row.kept);
                    }
                    DetectionLabel::FalsePositive => {
                        report.false_positives += 1;
                        report.fp_dropped += usize::from(!row.kept);
                    }
                    DetectionLabel::Ignored => report.ignored += 1,
                }
            }
        }
        if let Some((frame, d)) = detections.into_iter().next() {
            return Err(EvalError::SelectionDump {
                path: sequence.detections_path.clone(),
                line: d.first().map_or(0, |d| d.line),
                problem: format!(
                    "frame {frame} is past the sequence's {} frames",
                    sequence.frames.len()
                ),
            });
        }
    }
    if let Some(((name, frame), rows)) = by_frame.into_iter().next() {
        return Err(bad(
            rows.first().map_or(0, |r| r.line),
            format!("sequence {name} frame {frame} is not among the evaluated sequences' frames"),
        ));
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::super::tests::{self as eval_tests, bx};
    use super::*;
    use crate::kitti::eval::GtBox;
    use crate::sensor::ObjectClass;

    // `bx(x)`: a 4 x 1.5 x 2 m car at `x`; two of them `dx` apart along x
    // overlap `(4 - dx) / (4 + dx)` in 3D IoU with `l` along x (or
    // `(2 - dx) / (2 + dx)` with `l` along z): 1 m apart is >= 0.25 either
    // way, 2.5 m apart below it.

    fn gt(x: f64, neighbour: bool) -> GtBox {
        GtBox {
            neighbour,
            ..eval_tests::gt(1, x)
        }
    }

    fn detection(frame: u32, x: f64, bbox2d: [f64; 4], score: f64) -> Detection {
        Detection {
            frame,
            class: ObjectClass::Car,
            bbox2d,
            score,
            box3d: bx(x),
            alpha: 0.0,
            line: 1,
        }
    }

    const TALL: [f64; 4] = [100.0, 100.0, 200.0, 200.0];

    #[test]
    fn labels_follow_the_overlap_and_ignore_rules() {
        let frame = EvalFrame {
            gt: vec![gt(0.0, false), gt(20.0, true)],
            dontcare: vec![[600.0, 100.0, 700.0, 200.0]],
            tracker: vec![],
        };
        let dets = [
            detection(0, 1.0, TALL, 5.0),   // IoU >= 0.25 with the car
            detection(0, 20.0, TALL, 5.0),  // on the van
            detection(0, -40.0, TALL, 1.0), // nothing near
            detection(0, -60.0, [0.0, 100.0, 50.0, 120.0], 1.0), // 20 px tall
            detection(0, -80.0, [610.0, 110.0, 690.0, 190.0], 1.0), // in the DontCare region
        ];
        let refs: Vec<&Detection> = dets.iter().collect();
        let labels =
            label_detections("0000", 0, &frame, &refs, 0.25, &ProtocolParams::default()).unwrap();
        use DetectionLabel::*;
        assert_eq!(
            labels,
            vec![TruePositive, Ignored, FalsePositive, Ignored, Ignored]
        );

        // 2.5 m off the car is below 0.25: a false positive.
        let far = [detection(0, 2.5, TALL, 5.0)];
        let refs: Vec<&Detection> = far.iter().collect();
        let labels =
            label_detections("0000", 0, &frame, &refs, 0.25, &ProtocolParams::default()).unwrap();
        assert_eq!(labels, vec![FalsePositive]);
    }

    #[test]
    fn report_counts_drops_and_checks_the_dump_against_the_detections() {
        // Frame 0: a TP (kept) and an FP (dropped); frame 1: a TP (dropped)
        // and a second car nobody detected.
        let frames = vec![
            EvalFrame {
                gt: vec![gt(0.0, false)],
                ..EvalFrame::default()
            },
            EvalFrame {
                gt: vec![gt(0.0, false), gt(30.0, false)],
                ..EvalFrame::default()
            },
        ];
        let detections = vec![
            detection(0, 0.5, TALL, 7.25),
            detection(0, -40.0, TALL, 0.5),
            detection(1, 0.0, TALL, 6.0),
        ];
        let sequences = [SelectionSequence {
            name: "0007",
            frames: &frames,
            detections: &detections,
            detections_path: PathBuf::from("dets/0007.txt"),
        }];
        let dump = Path::new("dump.csv");
        let text = "seq,frame,det,score,kept,tau_or_lambda\n\
                    0007,0,0,7.25,1,3.5\n0007,0,1,0.5,0,3.5\n0007,1,0,6,0,6.5\n";
        let rows = parse_selection_dump(text, dump).unwrap();
        let params = ProtocolParams::default();
        let r = selection_report(&sequences, &rows, dump, 0.25, &params).unwrap();
        assert_eq!(
            r,
            SelectionReport {
                ground_truth: 3,
                true_positives: 2,
                false_positives: 1,
                ignored: 0,
                tp_dropped: 1,
                fp_dropped: 1,
            }
        );
        assert_eq!(r.fp_removed(), 1.0);
        assert_eq!(r.tp_kept(), 0.5);
        assert_eq!(
            (r.recall_before(), r.recall_after()),
            (2.0 / 3.0, 1.0 / 3.0)
        );

        // A row whose score is not the detection's, a missing row, a row
        // of a frame that is not tracked: errors naming the dump's line.
        for (text, line) in [
            (
                "0007,0,0,7.5,1,3.5\n0007,0,1,0.5,0,3.5\n0007,1,0,6,0,6.5\n",
                2,
            ),
            ("0007,0,0,7.25,1,3.5\n0007,1,0,6,0,6.5\n", 2),
            (
                "0007,0,0,7.25,1,3.5\n0007,0,1,0.5,0,3.5\n0007,1,0,6,0,6.5\n0007,9,0,1,1,1\n",
                5,
            ),
        ] {
            let text = format!("{SELECTION_DUMP_HEADER}\n{text}");
            let rows = parse_selection_dump(&text, dump).unwrap();
            let error = selection_report(&sequences, &rows, dump, 0.25, &params)
                .unwrap_err()
                .to_string();
            assert!(error.starts_with(&format!("dump.csv:{line}:")), "{error}");
        }
    }

    #[test]
    fn malformed_dumps_name_the_line() {
        let dump = Path::new("d.csv");
        for (text, line) in [
            ("seq,frame\n", 1),
            (
                "seq,frame,det,score,kept,tau_or_lambda\n0000,0,0,1.0,2,\n",
                2,
            ),
            (
                "seq,frame,det,score,kept,tau_or_lambda\n0000,0,0,1.0,1,\n0000,x,0,1.0,1,\n",
                3,
            ),
            (
                "seq,frame,det,score,kept,tau_or_lambda\n0000,0,0,nan,1,\n",
                2,
            ),
            ("seq,frame,det,score,kept,tau_or_lambda\n0000,0,0,1.0\n", 2),
        ] {
            let error = parse_selection_dump(text, dump).unwrap_err().to_string();
            assert!(error.starts_with(&format!("d.csv:{line}:")), "{error}");
        }
    }
}
