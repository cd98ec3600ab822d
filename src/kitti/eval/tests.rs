//! Unit tests of the protocol rules on hand-made sequences.

use super::clear::{trajectory_outcome, TrackedClass, TrajectoryOutcome};
use super::*;
use std::path::Path;

use crate::kitti::Label;
use crate::pipeline::geometry::Box3d;

pub(super) fn bx(x: f64) -> Box3d {
    Box3d {
        x,
        y: 1.5,
        z: 20.0,
        l: 4.0,
        w: 2.0,
        h: 1.5,
        ry: 0.0,
    }
}

pub(super) fn gt(id: i64, x: f64) -> GtBox {
    GtBox {
        track_id: id,
        neighbour: false,
        truncation: 0,
        occlusion: 0,
        bbox2d: [100.0, 100.0, 200.0, 200.0],
        box3d: bx(x),
    }
}

fn trk(id: i64, x: f64, score: f64) -> TrackerBox {
    TrackerBox {
        track_id: id,
        neighbour: false,
        bbox2d: [100.0, 100.0, 200.0, 200.0],
        box3d: bx(x),
        score,
    }
}

fn seq(frames: Vec<EvalFrame>) -> Vec<EvalSequence> {
    vec![EvalSequence {
        name: "0000".into(),
        frames,
    }]
}

fn frame(gt: Vec<GtBox>, tracker: Vec<TrackerBox>) -> EvalFrame {
    EvalFrame {
        gt,
        dontcare: vec![],
        tracker,
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn id_switch_counts_one_ids_and_one_frag() {
    // one object over 4 frames, tracked as id 1, 1, 2, 2
    let s = seq((0..4)
        .map(|f| {
            frame(
                vec![gt(1, 0.0)],
                vec![trk(if f < 2 { 1 } else { 2 }, 0.0, 1.0)],
            )
        })
        .collect());
    let r = evaluate(&s, ObjectClass::Car, Criterion::Iou3d, 0.25).unwrap();
    let m = &r.best;
    assert_eq!((m.tp, m.fp, m.fn_, m.ids, m.frag), (4, 0, 0, 1, 1));
    assert!(close(m.mota, 0.75));
    assert!(close(m.moda, 1.0));
    // 4 matched scores of 1.0 over 4 ground truth -> recall levels
    // 1/40, 2/40, 3/40 (then the scores run out): sums over 40
    assert_eq!(r.sweep.len(), 3);
    assert!(close(r.samota, 3.0 / 40.0));
    assert!(close(r.amota, 3.0 * 0.75 / 40.0));
    assert_eq!(r.best_threshold, 1.0);
    assert!(close(m.mt, 1.0));
}

#[test]
fn gap_then_new_id_is_a_fragmentation_but_no_switch() {
    // devkit rule: a switch needs the previous frame matched
    let s = seq(vec![
        frame(vec![gt(1, 0.0)], vec![trk(1, 0.0, 1.0)]),
        frame(vec![gt(1, 0.0)], vec![]),
        frame(vec![gt(1, 0.0)], vec![trk(2, 0.0, 1.0)]),
    ]);
    let m = evaluate(&s, ObjectClass::Car, Criterion::Iou3d, 0.5)
        .unwrap()
        .best;
    assert_eq!((m.tp, m.fp, m.fn_, m.ids, m.frag), (2, 0, 1, 0, 1));
    assert!(close(m.mota, 1.0 - 1.0 / 3.0));
    // tracked 2 of 3 frames: partly tracked
    assert!(close(m.pt, 1.0));
}

#[test]
fn gap_then_same_id_is_a_fragmentation() {
    let s = seq(vec![
        frame(vec![gt(1, 0.0)], vec![trk(1, 0.0, 1.0)]),
        frame(vec![gt(1, 0.0)], vec![]),
        frame(vec![gt(1, 0.0)], vec![trk(1, 0.0, 1.0)]),
        frame(vec![gt(1, 0.0)], vec![trk(1, 0.0, 1.0)]),
    ]);
    let m = evaluate(&s, ObjectClass::Car, Criterion::Iou3d, 0.5)
        .unwrap()
        .best;
    assert_eq!((m.tp, m.fn_, m.ids, m.frag), (3, 1, 0, 1));
    assert!(close(m.mota, 0.75));
}

#[test]
fn ignore_rules_for_ground_truth_and_tracker_boxes() {
    let far = 100.0;
    let mut occluded = gt(1, 0.0); // matched, ignored TP
    occluded.occlusion = 3;
    let mut truncated = gt(2, 10.0); // unmatched, ignored FN
    truncated.truncation = 1;
    let normal = gt(3, 20.0); // matched TP
    let mut van = gt(4, 30.0); // unmatched neighbour, ignored FN
    van.neighbour = true;
    let mut t_van = trk(12, far, 1.0);
    t_van.neighbour = true;
    let mut t_small = trk(13, far + 10.0, 1.0);
    t_small.bbox2d = [0.0, 0.0, 50.0, 25.0]; // exactly 25 px: ignored
    let mut t_dc = trk(14, far + 20.0, 1.0);
    t_dc.bbox2d = [300.0, 100.0, 400.0, 200.0];
    let t_fp = trk(15, far + 30.0, 1.0);
    let f0 = EvalFrame {
        gt: vec![occluded, truncated, normal, van],
        // covers 60 % of t_dc's box
        dontcare: vec![[340.0, 90.0, 450.0, 210.0]],
        tracker: vec![
            trk(10, 0.0, 1.0),
            trk(11, 20.0, 1.0),
            t_van,
            t_small,
            t_dc,
            t_fp,
        ],
    };
    // a small box that matches counts as a TP
    let mut t_small_match = trk(16, 50.0, 1.0);
    t_small_match.bbox2d = [0.0, 0.0, 50.0, 10.0];
    let f1 = frame(vec![gt(5, 50.0)], vec![t_small_match]);
    let s = seq(vec![f0, f1]);
    let m = evaluate(&s, ObjectClass::Car, Criterion::Iou3d, 0.25)
        .unwrap()
        .all_tracks;
    assert_eq!(m.tp, 3);
    assert_eq!(m.itp, 1);
    assert_eq!(m.fn_, 0);
    assert_eq!(m.ifn, 2);
    assert_eq!(m.fp, 1);
    assert_eq!(m.n_itr, 3);
    assert_eq!(m.n_gt, 2);
    assert_eq!(m.n_igt, 3);
    assert!(close(m.mota, 0.5));
    assert!(close(m.recall, 1.0));
    assert!(close(m.precision, 0.75));
    // trajectories 1, 2, 4 are all ignored; 3 and 5 mostly tracked
    assert_eq!(m.ignored_trajectories, 3);
    assert!(close(m.mt, 1.0));
}

#[test]
fn dontcare_half_coverage_is_not_enough() {
    let mut t = trk(1, 100.0, 1.0);
    t.bbox2d = [0.0, 0.0, 100.0, 100.0];
    let f = EvalFrame {
        gt: vec![gt(1, 0.0)],
        dontcare: vec![[50.0, 0.0, 200.0, 100.0]], // exactly 50 %
        tracker: vec![trk(2, 0.0, 1.0), t],
    };
    let m = evaluate(&seq(vec![f]), ObjectClass::Car, Criterion::Iou3d, 0.25)
        .unwrap()
        .all_tracks;
    assert_eq!((m.tp, m.fp, m.n_itr), (1, 1, 0));
}

#[test]
fn hungarian_maximises_matches_before_overlap() {
    // 2D criterion at 0.5: greedy a-x would leave b unmatched
    let mut a = gt(1, 0.0);
    a.bbox2d = [0.0, 0.0, 10.0, 100.0];
    let mut b = gt(2, 0.0);
    b.bbox2d = [2.0, 0.0, 12.0, 100.0];
    let mut x = trk(1, 0.0, 1.0);
    x.bbox2d = [0.5, 0.0, 10.5, 100.0]; // IoU a 9.5/10.5, b 8.5/11.5
    let mut y = trk(2, 0.0, 1.0);
    y.bbox2d = [-3.0, 0.0, 7.0, 100.0]; // IoU a 7/13, b 5/15 (forbidden)
    let m = evaluate(
        &seq(vec![frame(vec![a, b], vec![x, y])]),
        ObjectClass::Car,
        Criterion::Iou2d,
        0.5,
    )
    .unwrap()
    .all_tracks;
    assert_eq!((m.tp, m.fp, m.fn_), (2, 0, 0));
    assert!(close(m.motp, (7.0 / 13.0 + 8.5 / 11.5) / 2.0));
}

/// A threshold fixed beforehand is applied as given, not searched: below
/// the FP track's mean it keeps everything (MOTA 0, as with no threshold),
/// above the true track's it keeps nothing (MOTA 0, all FN), in between it
/// keeps the true track only (MOTA 1).
#[test]
fn fixed_score_threshold_is_a_pass_of_its_own() {
    let s = seq((0..4)
        .map(|_| frame(vec![gt(1, 0.0)], vec![trk(1, 0.0, 2.0), trk(2, 50.0, 0.5)]))
        .collect());
    for (threshold, tp, fp, fn_, mota) in [
        (0.1, 4, 4, 0, 0.0),
        (1.0, 4, 0, 0, 1.0),
        (3.0, 0, 0, 4, 0.0),
    ] {
        let params = ProtocolParams {
            fixed_score_threshold: Some(threshold),
            ..ProtocolParams::default()
        };
        let r = Evaluator::new(&s, ObjectClass::Car, Criterion::Iou3d, params)
            .unwrap()
            .evaluate(0.25)
            .unwrap();
        let (t, m) = r.at_fixed_threshold.clone().unwrap();
        assert_eq!(t, threshold);
        assert_eq!((m.tp, m.fp, m.fn_), (tp, fp, fn_), "threshold {threshold}");
        assert!(close(m.mota, mota), "threshold {threshold}: {}", m.mota);
        // The oracle's numbers do not depend on it.
        assert_eq!(r.best_threshold, 2.0);
        assert!(close(r.all_tracks.mota, 0.0));
    }
    let nan = ProtocolParams {
        fixed_score_threshold: Some(f64::NAN),
        ..ProtocolParams::default()
    };
    assert!(Evaluator::new(&s, ObjectClass::Car, Criterion::Iou3d, nan).is_err());
}

#[test]
fn low_confidence_track_is_removed_whole_at_the_best_threshold() {
    let s = seq((0..4)
        .map(|_| frame(vec![gt(1, 0.0)], vec![trk(1, 0.0, 2.0), trk(2, 50.0, 0.5)]))
        .collect());
    let r = evaluate(&s, ObjectClass::Car, Criterion::Iou3d, 0.25).unwrap();
    assert_eq!(r.all_tracks.fp, 4);
    assert!(close(r.all_tracks.mota, 0.0));
    assert_eq!(r.best_threshold, 2.0);
    assert_eq!((r.best.tp, r.best.fp, r.best.n_tr), (4, 0, 4));
    assert!(close(r.best.mota, 1.0));
    assert!(close(r.samota, 3.0 / 40.0));
}

#[test]
fn track_confidence_is_the_mean_of_its_boxes() {
    // track 1 scores 1 and 3 (mean 2); track 2 (a FP) scores 1.5 twice:
    // the sweep at threshold 2 keeps track 1 whole and drops track 2
    let s = seq(vec![
        frame(vec![gt(1, 0.0)], vec![trk(1, 0.0, 1.0), trk(2, 50.0, 1.5)]),
        frame(vec![gt(1, 0.0)], vec![trk(1, 0.0, 3.0), trk(2, 50.0, 1.5)]),
    ]);
    let r = evaluate(&s, ObjectClass::Car, Criterion::Iou3d, 0.25).unwrap();
    assert_eq!(r.best_threshold, 2.0);
    assert_eq!((r.best.tp, r.best.fp), (2, 0));
}

/// Two objects over 7 frames; track 2 scores 5.0, track 1 scores `s`.
fn drift_case(s: f64) -> EvalReport {
    let sq = seq((0..7)
        .map(|_| {
            frame(
                vec![gt(1, 0.0), gt(2, 10.0)],
                vec![trk(1, 0.0, s), trk(2, 10.0, 5.0)],
            )
        })
        .collect());
    evaluate(&sq, ObjectClass::Car, Criterion::Iou3d, 0.25).unwrap()
}

#[test]
fn re_averaged_means_decide_the_track_at_its_own_threshold() {
    // 14 matched scores over 14 GT: every score makes a recall level,
    // 13 thresholds: 5.0 six times, then track 1's mean seven times.
    // Seven times 0.021 sums to a mean of 0.020999999999999998; seven
    // copies of that re-average to 0.020999999999999994 (and stay
    // there), below the threshold: the reference drops track 1 at its
    // own thresholds, so every pass has MOTA 1/2.
    let r = drift_case(0.021);
    assert_eq!(r.sweep.len(), 13);
    assert_eq!(r.sweep[6].threshold, 0.020999999999999998);
    assert_eq!(r.sweep[6].metrics.tp, 7);
    assert!(close(r.amota, 13.0 * 0.5 / 40.0));
    assert_eq!(r.best_threshold, 5.0);
    assert!(close(r.best.mota, 0.5));
    // without the re-averaging, track 1 survives its thresholds
    let sq = seq((0..7)
        .map(|_| {
            frame(
                vec![gt(1, 0.0), gt(2, 10.0)],
                vec![trk(1, 0.0, 0.021), trk(2, 10.0, 5.0)],
            )
        })
        .collect());
    let params = ProtocolParams {
        reference_reaveraging: false,
        ..ProtocolParams::default()
    };
    let r = Evaluator::new(&sq, ObjectClass::Car, Criterion::Iou3d, params)
        .unwrap()
        .evaluate(0.25)
        .unwrap();
    assert_eq!(r.sweep[6].metrics.tp, 14);
    assert!(close(r.amota, (6.0 * 0.5 + 7.0) / 40.0));
    assert_eq!(r.best_threshold, 0.020999999999999998);
    // 0.3 re-averages to itself: track 1 survives its thresholds
    let r = drift_case(0.3);
    assert_eq!(r.sweep[6].metrics.tp, 14);
    assert!(close(r.amota, (6.0 * 0.5 + 7.0) / 40.0));
    assert_eq!(r.best_threshold, 0.3);
    assert!(close(r.best.mota, 1.0));
}

#[test]
fn no_ground_truth_is_an_error() {
    let s = seq(vec![frame(vec![], vec![trk(1, 0.0, 1.0)])]);
    assert!(matches!(
        evaluate(&s, ObjectClass::Car, Criterion::Iou3d, 0.25),
        Err(EvalError::NoGroundTruth { .. })
    ));
    let s = seq(vec![frame(vec![gt(1, 0.0)], vec![])]);
    assert!(matches!(
        evaluate(&s, ObjectClass::Car, Criterion::Iou3d, 0.0),
        Err(EvalError::InvalidConfig(_))
    ));
    // nothing tracked: MOTA 0, sAMOTA 0, no thresholds
    let r = evaluate(&s, ObjectClass::Car, Criterion::Iou3d, 0.25).unwrap();
    assert_eq!(r.best.fn_, 1);
    assert!(r.sweep.is_empty());
    assert_eq!(r.samota, 0.0);
    assert_eq!(r.best_threshold, ALL_TRACKS_THRESHOLD);
}

#[test]
fn thresholds_one_per_recall_level() {
    // 80 GT, 80 distinct scores: every second score starts a level
    let scores: Vec<f64> = (1..=80).map(f64::from).collect();
    let (t, r) = sample_thresholds(&scores, 80, 41);
    let expect: Vec<f64> = (1..=40).map(|k| f64::from(80 - (2 * k - 1))).collect();
    assert_eq!(t, expect);
    assert_eq!(r.len(), 40);
    assert!(close(r[0], 0.025) && close(r[39], 1.0));
    // 160 GT, 40 scores: recall reaches 0.25, every fourth score
    let scores: Vec<f64> = (1..=40).map(f64::from).collect();
    let (t, r) = sample_thresholds(&scores, 160, 41);
    assert_eq!(
        t,
        vec![37.0, 33.0, 29.0, 25.0, 21.0, 17.0, 13.0, 9.0, 5.0, 1.0]
    );
    assert!(close(r[9], 0.25));
    assert!(sample_thresholds(&[], 10, 41).0.is_empty());
}

#[test]
fn trajectory_rules() {
    let o = |v: &[(i64, bool)]| trajectory_outcome(v);
    // a switch between two matched frames, then the new id holds
    assert_eq!(
        o(&[(1, false), (2, false), (2, false)]),
        TrajectoryOutcome::Scored {
            ids: 1,
            frag: 1,
            class: TrackedClass::Mostly
        }
    );
    // first matched only in the last frame: counted as a fragmentation
    assert_eq!(
        o(&[
            (-1, false),
            (-1, false),
            (-1, false),
            (-1, false),
            (5, false)
        ]),
        TrajectoryOutcome::Scored {
            ids: 0,
            frag: 1,
            class: TrackedClass::Partly
        }
    );
    // an ignored frame resets the last id: no switch across it
    assert_eq!(
        o(&[(1, false), (1, true), (2, false), (2, false)]),
        TrajectoryOutcome::Scored {
            ids: 0,
            frag: 0,
            class: TrackedClass::Mostly
        }
    );
    assert_eq!(o(&[(1, true), (-1, true)]), TrajectoryOutcome::Ignored);
}

fn label(frame: u32, id: i64, kind: &str, line: usize) -> Label {
    Label {
        frame,
        track_id: id,
        kind: kind.into(),
        truncated: 0,
        occluded: 0,
        alpha: 0.0,
        bbox2d: [0.0, 0.0, 10.0, 40.0],
        box3d: bx(0.0),
        score: Some(1.0),
        line,
    }
}

#[test]
fn building_filters_classes_and_reports_bad_records() {
    let labels = vec![
        label(0, 1, "Car", 1),
        label(0, 2, "Van", 2),
        label(0, 3, "Pedestrian", 3),
        label(0, -1, "DontCare", 4),
        label(1, -1, "Car", 5),
    ];
    let results = vec![
        label(0, 1, "Car", 1),
        label(0, 9, "Cyclist", 2),
        label(1, 1, "Car", 3),
    ];
    let s = build_sequence(
        "0000",
        2,
        ObjectClass::Car,
        labels.clone(),
        Path::new("gt.txt"),
        results.clone(),
        Path::new("res.txt"),
    )
    .unwrap();
    assert_eq!(s.frames[0].gt.len(), 2);
    assert!(s.frames[0].gt[1].neighbour);
    assert_eq!(s.frames[0].dontcare.len(), 1);
    assert!(s.frames[1].gt.is_empty());
    assert_eq!(s.frames[0].tracker.len(), 1);
    assert_eq!(s.frames[1].tracker.len(), 1);
    let mut dup = results.clone();
    dup.push(label(1, 1, "Car", 4));
    let e = build_sequence(
        "0000",
        2,
        ObjectClass::Car,
        labels.clone(),
        Path::new("gt.txt"),
        dup,
        Path::new("res.txt"),
    )
    .unwrap_err();
    assert!(e.to_string().starts_with("res.txt:4: track id 1"), "{e}");
    let e = build_sequence(
        "0000",
        1,
        ObjectClass::Car,
        labels,
        Path::new("gt.txt"),
        results,
        Path::new("res.txt"),
    )
    .unwrap_err();
    assert!(e.to_string().starts_with("res.txt:3: frame 1"), "{e}");
}

#[test]
fn table_has_percentages_and_counts() {
    let s = seq((0..4)
        .map(|f| {
            frame(
                vec![gt(1, 0.0)],
                vec![trk(if f < 2 { 1 } else { 2 }, 0.0, 1.0)],
            )
        })
        .collect());
    let r = evaluate(&s, ObjectClass::Car, Criterion::Iou3d, 0.25).unwrap();
    let t = format_table(&[("Kalman".into(), &r)]);
    assert!(t.contains("| Kalman | 7.50 | 5.62 |"), "{t}");
    assert!(t.contains("| 75.00 |"), "{t}");
    assert!(t.trim_end().ends_with("| 1 | 1 | 0 | 0 |"), "{t}");
}
