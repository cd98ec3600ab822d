//! Self-checks of the evaluator on the real KITTI train labels in
//! `../shared/data/kitti`: ground truth written out as tracker results must
//! score perfectly, and each hand-made perturbation must move exactly the
//! counters the protocol says it moves.
//!
//! Without the data these tests skip, except under `CI=true`, where a missing
//! data directory is a failure.

use std::path::{Path, PathBuf};

use autoselect::kitti::eval::{build_sequence, load_split, Criterion, EvalSequence, Evaluator};
use autoselect::kitti::eval::{ClearMetrics, ProtocolParams};
use autoselect::kitti::{self, Label, SeqmapEntry, TrackResult};
use autoselect::pipeline::geometry::Box3d;
use autoselect::sensor::ObjectClass;

fn kitti_dir() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti");
    if dir.join("labels").is_dir() && dir.join("splits/train.seqmap").is_file() {
        return Some(dir);
    }
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!(
            "KITTI data missing at {} (required when CI=true)",
            dir.display()
        );
    }
    eprintln!("skipping: no KITTI data at {}", dir.display());
    None
}

fn train(dir: &Path) -> Vec<SeqmapEntry> {
    kitti::read_seqmap(&dir.join("splits/train.seqmap")).unwrap()
}

fn labels_of(dir: &Path, seq: &str) -> Vec<Label> {
    kitti::read_labels(&dir.join(format!("labels/{seq}.txt"))).unwrap()
}

/// The ground-truth boxes of `class` (not its neighbour, not DontCare) as
/// results lines with a constant score.
fn gt_as_results(labels: &[Label], class: ObjectClass) -> Vec<Label> {
    labels
        .iter()
        .filter(|l| l.kind == class.kitti_name() && l.track_id >= 0)
        .map(|l| Label {
            score: Some(1.0),
            truncated: -1,
            occluded: -1,
            ..l.clone()
        })
        .collect()
}

fn build(dir: &Path, entry: &SeqmapEntry, class: ObjectClass, results: Vec<Label>) -> EvalSequence {
    build_sequence(
        &entry.name,
        entry.devkit_frames(),
        class,
        labels_of(dir, &entry.name),
        Path::new("labels"),
        results,
        Path::new("results"),
    )
    .unwrap()
}

fn eval3d(seqs: &[EvalSequence], class: ObjectClass, iou: f64) -> (ClearMetrics, ClearMetrics) {
    let ev = Evaluator::new(seqs, class, Criterion::Iou3d, ProtocolParams::default()).unwrap();
    let r = ev.evaluate(iou).unwrap();
    (r.all_tracks, r.best)
}

#[test]
fn ground_truth_as_results_scores_perfectly() {
    let Some(dir) = kitti_dir() else { return };
    let split = train(&dir);
    let scratch = crate::common::Scratch::new();
    let out = scratch.dir();
    for class in ObjectClass::ALL {
        // write the ground truth with the results writer, read it back
        let class_dir = out.join(class.kitti_name());
        let mut n_boxes = 0usize;
        for entry in &split {
            let recs: Vec<TrackResult> = gt_as_results(&labels_of(&dir, &entry.name), class)
                .into_iter()
                .map(|l| TrackResult {
                    frame: l.frame,
                    track_id: l.track_id as u64,
                    class,
                    bbox2d: l.bbox2d,
                    box3d: l.box3d,
                    score: 1.0,
                    alpha: Some(l.alpha),
                })
                .collect();
            n_boxes += recs.len();
            kitti::write_results(&class_dir, &entry.name, &recs).unwrap();
        }
        assert!(n_boxes > 0);
        let seqs = load_split(&dir.join("labels"), &class_dir, &split, class).unwrap();
        let criteria = [
            (Criterion::Iou3d, 0.25),
            (Criterion::Iou3d, 0.5),
            (Criterion::Iou3d, 0.7),
            (Criterion::Iou2d, 0.5),
        ];
        for (criterion, iou) in criteria {
            let ev = Evaluator::new(&seqs, class, criterion, ProtocolParams::default()).unwrap();
            let r = ev.evaluate(iou).unwrap();
            let m = &r.best;
            let what = format!("{class} {criterion:?} {iou}");
            assert_eq!(m.mota, 1.0, "{what}");
            assert_eq!(r.samota, 1.0, "{what}");
            assert!((r.amota - 1.0).abs() < 1e-12, "{what}");
            assert!(r.amotp > 0.999_999, "{what}");
            assert_eq!(r.sweep.len(), 40, "{what}");
            assert_eq!((m.fp, m.fn_, m.ids, m.frag), (0, 0, 0, 0), "{what}");
            // every ground-truth box of the class is matched by its copy
            assert_eq!(m.tp, n_boxes, "{what}");
            assert_eq!(m.n_tr, n_boxes, "{what}");
            assert_eq!(m.n_itr, 0, "{what}");
            assert_eq!(m.mt, 1.0, "{what}");
            assert_eq!(m.ml, 0.0, "{what}");
        }
    }
}

/// Track ids of `Car` trajectories of a sequence none of whose boxes is
/// ignored (truncation 0, occlusion <= 2), with their frames.
fn clean_car_tracks(labels: &[Label]) -> Vec<(i64, Vec<u32>)> {
    let mut ids: Vec<i64> = labels
        .iter()
        .filter(|l| l.kind == "Car")
        .map(|l| l.track_id)
        .collect();
    ids.sort_unstable();
    ids.dedup();
    ids.into_iter()
        .filter_map(|id| {
            let boxes: Vec<&Label> = labels.iter().filter(|l| l.track_id == id).collect();
            let clean = boxes.iter().all(|l| l.truncated == 0 && l.occluded <= 2);
            clean.then(|| (id, boxes.iter().map(|l| l.frame).collect()))
        })
        .collect()
}

struct Case {
    dir: PathBuf,
    split: Vec<SeqmapEntry>,
    /// index in `split` of the perturbed sequence
    k: usize,
    labels: Vec<Label>,
    base: ClearMetrics,
}

impl Case {
    fn new(dir: PathBuf) -> Case {
        let split = train(&dir);
        let k = 0;
        let labels = labels_of(&dir, &split[k].name);
        let seqs: Vec<EvalSequence> = split
            .iter()
            .map(|e| {
                build(
                    &dir,
                    e,
                    ObjectClass::Car,
                    gt_as_results(&labels_of(&dir, &e.name), ObjectClass::Car),
                )
            })
            .collect();
        let (all, best) = eval3d(&seqs, ObjectClass::Car, 0.5);
        assert_eq!(all, best);
        assert_eq!(best.mota, 1.0);
        Case {
            dir,
            split,
            k,
            labels,
            base: best,
        }
    }

    /// Evaluates with the perturbed results of sequence `k`.
    fn run(&self, results: Vec<Label>) -> (ClearMetrics, ClearMetrics) {
        let seqs: Vec<EvalSequence> = self
            .split
            .iter()
            .enumerate()
            .map(|(i, e)| {
                let res = if i == self.k {
                    results.clone()
                } else {
                    gt_as_results(&labels_of(&self.dir, &e.name), ObjectClass::Car)
                };
                build(&self.dir, e, ObjectClass::Car, res)
            })
            .collect();
        eval3d(&seqs, ObjectClass::Car, 0.5)
    }

    fn results(&self) -> Vec<Label> {
        gt_as_results(&self.labels, ObjectClass::Car)
    }
}

fn extra_box(frame: u32, id: i64, bbox2d: [f64; 4]) -> Label {
    Label {
        frame,
        track_id: id,
        kind: "Car".into(),
        truncated: -1,
        occluded: -1,
        alpha: 0.0,
        bbox2d,
        // far from every ground-truth box
        box3d: Box3d {
            x: 400.0,
            y: 1.5,
            z: 400.0,
            l: 4.0,
            w: 1.8,
            h: 1.5,
            ry: 0.0,
        },
        score: Some(1.0),
        line: 0,
    }
}

#[test]
fn perturbations_move_exactly_their_counters() {
    let Some(dir) = kitti_dir() else { return };
    let case = Case::new(dir);
    let base = case.base.clone();
    let n_gt = base.n_gt as f64;
    let scored = (base.gt_trajectories - base.ignored_trajectories) as f64;
    let clean = clean_car_tracks(&case.labels);
    assert!(clean.len() >= 2, "need two clean car tracks");

    // 1. drop a whole clean track of L boxes: L TPs become FNs; one
    //    trajectory goes from mostly tracked to mostly lost
    let (drop_id, drop_frames) = clean.iter().max_by_key(|t| t.1.len()).unwrap().clone();
    let l = drop_frames.len();
    let res: Vec<Label> = case
        .results()
        .into_iter()
        .filter(|r| r.track_id != drop_id)
        .collect();
    let (all, m) = case.run(res);
    assert_eq!(all, m);
    assert_eq!(m.tp, base.tp - l);
    assert_eq!(m.fn_, base.fn_ + l);
    assert_eq!((m.fp, m.ids, m.frag), (base.fp, base.ids, base.frag));
    assert_eq!(m.n_gt, base.n_gt);
    assert!((m.mota - (1.0 - l as f64 / n_gt)).abs() < 1e-12);
    assert!((m.ml - 1.0 / scored).abs() < 1e-12);
    assert!((m.mt - (scored - 1.0) / scored).abs() < 1e-12);

    // 2. swap the ids of two clean tracks that coexist, from a frame where
    //    both have been seen: each trajectory gets one ID switch and one
    //    fragmentation, nothing else moves
    let mut pair = None;
    'outer: for (i, a) in clean.iter().enumerate() {
        for b in &clean[i + 1..] {
            let f0 = a.1[0].max(b.1[0]) + 1;
            let after = |t: &(i64, Vec<u32>)| t.1.iter().any(|&f| f >= f0);
            if after(a) && after(b) {
                pair = Some((a.0, b.0, f0));
                break 'outer;
            }
        }
    }
    let (ida, idb, f0) = pair.expect("two coexisting clean tracks");
    let res: Vec<Label> = case
        .results()
        .into_iter()
        .map(|mut r| {
            if r.frame >= f0 {
                if r.track_id == ida {
                    r.track_id = idb;
                } else if r.track_id == idb {
                    r.track_id = ida;
                }
            }
            r
        })
        .collect();
    let (_, m) = case.run(res);
    assert_eq!((m.tp, m.fp, m.fn_), (base.tp, base.fp, base.fn_));
    assert_eq!(m.ids, base.ids + 2);
    assert_eq!(m.frag, base.frag + 2);
    assert!((m.mota - (1.0 - 2.0 / n_gt)).abs() < 1e-12);

    // 3. a box inside a DontCare region (taller than 25 px, so only the
    //    DontCare rule applies) that matches nothing is ignored
    let dc = case
        .labels
        .iter()
        .find(|l| l.kind == "DontCare" && l.bbox2d[3] - l.bbox2d[1] > 30.0)
        .expect("a tall DontCare region");
    let mut res = case.results();
    res.push(extra_box(dc.frame, 100_000, dc.bbox2d));
    let (_, m) = case.run(res);
    assert_eq!(
        (m.tp, m.fp, m.fn_, m.ids, m.frag),
        (base.tp, base.fp, base.fn_, base.ids, base.frag)
    );
    assert_eq!(m.n_itr, base.n_itr + 1);
    assert_eq!(m.n_tr, base.n_tr + 1);
    assert_eq!(m.mota, 1.0);

    // 4. a far-away box outside every DontCare region is one more FP
    let mut res = case.results();
    res.push(extra_box(0, 100_001, [-500.0, -500.0, -300.0, -300.0]));
    let (_, m) = case.run(res);
    assert_eq!(m.fp, base.fp + 1);
    assert_eq!(
        (m.tp, m.fn_, m.ids, m.frag, m.n_itr),
        (base.tp, base.fn_, base.ids, base.frag, base.n_itr)
    );
    assert!((m.mota - (1.0 - 1.0 / n_gt)).abs() < 1e-12);
    assert!((m.moda - (1.0 - 1.0 / n_gt)).abs() < 1e-12);
}

/// Sequences load in parallel, yet with every results file missing the error
/// must name the first sequence of the seqmap, on every run: an error that
/// depends on which thread finished first is not reproducible.
#[test]
fn missing_results_error_names_the_first_sequence_of_the_seqmap() {
    let Some(dir) = kitti_dir() else { return };
    // The sequence with the most labels first: reading it takes longest, so
    // a loader that reports whichever error comes first in time names
    // another sequence.
    let mut split = train(&dir);
    assert!(split.len() > 2);
    let label_bytes = |e: &SeqmapEntry| {
        std::fs::metadata(dir.join(format!("labels/{}.txt", e.name)))
            .unwrap()
            .len()
    };
    split.sort_by_key(|e| std::cmp::Reverse(label_bytes(e)));
    let empty = crate::common::Scratch::new();
    for _ in 0..20 {
        let err = load_split(&dir.join("labels"), empty.dir(), &split, ObjectClass::Car)
            .expect_err("no results files");
        let first = format!("{}.txt", split[0].name);
        assert!(
            err.to_string().contains(&first),
            "error {err} does not name {first}"
        );
    }
}
