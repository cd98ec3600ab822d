//! The Kalman baseline on the real PointRCNN detections of the KITTI train
//! split (shared data, `../shared/data/kitti`): every sequence and class
//! runs without error, reports are well formed, and Car reports mostly sit
//! on ground-truth cars. Fails when the data is missing under CI=true,
//! skips otherwise.

use autoselect::pipeline::geometry::{iou_3d, Box3d};
use autoselect::sensor::ObjectClass;
use autoselect::tracker::kalman::{KalmanConfig, KalmanTracker};
use autoselect::Detection;
use std::collections::{BTreeMap, HashSet};
use std::path::PathBuf;

fn data_root() -> Option<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti");
    if root.join("splits/train.seqmap").exists() {
        return Some(root);
    }
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "KITTI data missing at {}",
        root.display()
    );
    eprintln!("KITTI data missing at {}: skipped", root.display());
    None
}

fn nums(fields: &[&str]) -> Vec<f64> {
    fields
        .iter()
        .map(|s| s.trim().parse().expect("number"))
        .collect()
}

/// `frame -> detections` from `frame, type, x1, y1, x2, y2, score, h, w, l, x, y, z, rot_y, alpha`.
fn detections(path: &PathBuf) -> BTreeMap<usize, Vec<Detection>> {
    let mut out: BTreeMap<usize, Vec<Detection>> = BTreeMap::new();
    let text = std::fs::read_to_string(path).expect("detections");
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 15, "{line}");
        let v = nums(&f[2..14]);
        out.entry(f[0].trim().parse().unwrap())
            .or_default()
            .push(Detection {
                // The Kalman tracker follows one class; which is not read.
                class: ObjectClass::Car,
                bbox2d: Some([v[0], v[1], v[2], v[3]]),
                score: v[4],
                box3d: Box3d {
                    h: v[5],
                    w: v[6],
                    l: v[7],
                    x: v[8],
                    y: v[9],
                    z: v[10],
                    ry: v[11],
                },
            });
    }
    out
}

/// Ground-truth boxes of the given types, by frame.
fn labels(path: &PathBuf, types: &[&str]) -> BTreeMap<usize, Vec<Box3d>> {
    let mut out: BTreeMap<usize, Vec<Box3d>> = BTreeMap::new();
    let text = std::fs::read_to_string(path).expect("labels");
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() < 17 || !types.contains(&f[2]) {
            continue;
        }
        let v = nums(&f[10..17]);
        out.entry(f[0].parse().unwrap()).or_default().push(Box3d {
            h: v[0],
            w: v[1],
            l: v[2],
            x: v[3],
            y: v[4],
            z: v[5],
            ry: v[6],
        });
    }
    out
}

#[test]
fn kalman_runs_on_the_train_split() {
    let Some(root) = data_root() else { return };
    let seqmap = std::fs::read_to_string(root.join("splits/train.seqmap")).unwrap();
    let (mut on_gt, mut car_reports) = (0usize, 0usize);
    let (mut gt_found, mut gt_total) = (0usize, 0usize);
    for line in seqmap.lines().filter(|l| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split_whitespace().collect();
        let (seq, frames): (&str, usize) = (f[0], f[3].parse().unwrap());
        let gt = labels(&root.join(format!("labels/{seq}.txt")), &["Car", "Van"]);
        for class in ["Car", "Pedestrian", "Cyclist"] {
            let dets = detections(&root.join(format!("detections/pointrcnn/{class}/{seq}.txt")));
            let mut tracker = KalmanTracker::new(KalmanConfig::for_class(class).unwrap());
            for frame in 0..frames {
                let d = dets.get(&frame).map(Vec::as_slice).unwrap_or(&[]);
                let reports = tracker
                    .step(d)
                    .unwrap_or_else(|e| panic!("{seq} {class} {frame}: {e}"));
                let ids: HashSet<u64> = reports.iter().map(|r| r.id).collect();
                assert_eq!(
                    ids.len(),
                    reports.len(),
                    "{seq} {class} {frame}: duplicate id"
                );
                let used: HashSet<usize> = reports.iter().map(|r| r.detection).collect();
                assert_eq!(
                    used.len(),
                    reports.len(),
                    "{seq} {class} {frame}: detection reused"
                );
                if class == "Car" {
                    for g in gt.get(&frame).into_iter().flatten() {
                        gt_total += 1;
                        if reports.iter().any(|r| iou_3d(&r.box3d, g) >= 0.25) {
                            gt_found += 1;
                        }
                    }
                }
                for r in &reports {
                    assert_eq!(r.score, d[r.detection].score);
                    assert_eq!(r.bbox2d, d[r.detection].bbox2d);
                    assert!(r.box3d.is_finite());
                    if class == "Car" {
                        car_reports += 1;
                        let empty = Vec::new();
                        let boxes = gt.get(&frame).unwrap_or(&empty);
                        if boxes.iter().any(|g| iou_3d(&r.box3d, g) >= 0.25) {
                            on_gt += 1;
                        }
                    }
                }
            }
        }
    }
    // PointRCNN's Car detections are mostly true positives and the filter
    // stays on them: loose floors, not benchmark numbers (GT Van and
    // occluded or distant cars included, no score threshold).
    let precision = on_gt as f64 / car_reports as f64;
    eprintln!(
        "Car reports on a GT Car/Van (3D IoU >= 0.25): {on_gt} / {car_reports} = {precision:.3}"
    );
    let recall = gt_found as f64 / gt_total as f64;
    eprintln!("GT Car/Van boxes covered by a report: {gt_found} / {gt_total} = {recall:.3}");
    assert!(car_reports > 10_000);
    assert!(precision > 0.7, "precision {precision}");
    assert!(recall > 0.7, "recall {recall}");
}
