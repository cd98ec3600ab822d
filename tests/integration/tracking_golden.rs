//! The streaming tracker against the PyTorch reference tracker
//! (`tools/reference/reftrack.py` -> `fixtures/tracking/`): a synthetic
//! 36-frame sequence with births, deaths, gaps longer than max_age, every
//! history length, false positives and an empty frame, run with a narrow
//! all-branch model (synthetic images and scans) and a motion-only one.
//! Ids, reported detections, keep masks and matches must agree exactly;
//! reported 2D boxes to 1e-6 px; tau / lambda / affinity within the
//! contract's tolerance. With the all-branch model, every cached tracklet
//! appearance must equal its recomputation from the crops of the
//! tracklet's latest detection, bit for bit.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::common::{close, read_tensors};
use autoselect::engine::model::{BOX2D, BOX3D};
use autoselect::pipeline::geometry::Box3d;
use autoselect::sensor::Image;
use autoselect::sensor::{Calib, ObjectClass};
use autoselect::tracker::{Detection, Frame, Tracker};
use autoselect::{Branch, Model, NetworkInputs, Workspace};

const IMG_W: usize = 1242;
const IMG_H: usize = 375;

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/tracking")
}

/// The synthetic frame of `reftrack.py`'s `image()`, with rows padded to a
/// stride of `3 * IMG_W + 2` bytes.
fn image(f: usize) -> (usize, Vec<u8>) {
    let stride = 3 * IMG_W + 2;
    let mut data = vec![0u8; stride * IMG_H];
    for y in 0..IMG_H {
        for x in 0..IMG_W {
            for c in 0..3 {
                let v = (x * 7 + y * 3 + c * 60 + f * 5 + ((x / 8) ^ (y / 8)) * 13 + (x * y) % 11)
                    % 256;
                data[y * stride + 3 * x + c] = v as u8;
            }
        }
    }
    (stride, data)
}

struct Sequence {
    calib: Calib,
    frames: Vec<Vec<Detection>>,
    scans: Vec<Vec<[f32; 4]>>,
}

fn offsets(v: &[f64]) -> Vec<usize> {
    v.iter().map(|&o| o as usize).collect()
}

fn sequence() -> Sequence {
    let (t, _) = read_tensors(&dir().join("sequence.safetensors"));
    let mat34 = |k: &str| {
        let v = &t[k].1;
        [0, 1, 2].map(|i| [0, 1, 2, 3].map(|j| v[4 * i + j]))
    };
    let r0 = &t["calib.r0_rect"].1;
    let calib = Calib {
        p2: mat34("calib.p2"),
        r0_rect: [0, 1, 2].map(|i| [0, 1, 2].map(|j| r0[3 * i + j])),
        tr_velo_to_cam: mat34("calib.tr_velo_to_cam"),
    };
    let (boxes, scores) = (&t["det.box"].1, &t["det.score"].1);
    let (bbox, has) = (&t["det.bbox2d"].1, &t["det.has_bbox2d"].1);
    let det_off = offsets(&t["det.offsets"].1);
    let frames = det_off
        .windows(2)
        .map(|w| {
            (w[0]..w[1])
                .map(|k| {
                    let b = &boxes[7 * k..7 * k + 7];
                    Detection {
                        box3d: Box3d {
                            x: b[0],
                            y: b[1],
                            z: b[2],
                            l: b[3],
                            w: b[4],
                            h: b[5],
                            ry: b[6],
                        },
                        score: scores[k],
                        class: ObjectClass::Car,
                        bbox2d: (has[k] == 1.0).then(|| [0, 1, 2, 3].map(|c| bbox[4 * k + c])),
                    }
                })
                .collect()
        })
        .collect();
    let points = &t["scan.points"].1;
    let scans = offsets(&t["scan.offsets"].1)
        .windows(2)
        .map(|w| {
            (w[0]..w[1])
                .map(|k| [0, 1, 2, 3].map(|c| points[4 * k + c] as f32))
                .collect()
        })
        .collect();
    Sequence {
        calib,
        frames,
        scans,
    }
}

/// Recomputes every live tracklet's appearance from the crops of its
/// latest detection and compares with the tracker's cache, bit for bit.
fn check_cache(
    tracker: &Tracker,
    latest: &HashMap<u64, (Vec<f32>, Vec<f32>)>,
    ws: &mut Workspace,
    frame: usize,
) {
    let model = tracker.model();
    let config = tracker.config();
    let h = config.history;
    let views: Vec<_> = tracker.tracklets().collect();
    let mut len = Vec::new();
    let mut box3d = Vec::new();
    let mut box2d = Vec::new();
    let mut points = Vec::new();
    let mut crops = Vec::new();
    for v in &views {
        let t = v.box3d.len() / BOX3D;
        len.push(t);
        box3d.extend_from_slice(v.box3d);
        box3d.resize(box3d.len() + (h - t) * BOX3D, 0.0);
        box2d.extend_from_slice(v.box2d);
        box2d.resize(box2d.len() + (h - t) * BOX2D, 0.0);
        let (p, c) = &latest[&v.id];
        points.extend_from_slice(p);
        crops.extend_from_slice(c);
    }
    let inputs = NetworkInputs {
        history: h,
        trk_len: &len,
        trk_box3d: &box3d,
        trk_box2d: Some(&box2d),
        trk_points: Some(&points),
        trk_crop: Some(&crops),
        det_box3d: &[],
        det_box2d: Some(&[]),
        det_points: Some(&[]),
        det_crop: Some(&[]),
        num_points: config.num_points,
        crop_size: config.crop_size,
        ..Default::default()
    };
    model.forward(&inputs, config, ws).unwrap();
    let d = model.feature_width();
    for (i, v) in views.iter().enumerate() {
        let row = &ws.trk_features()[i * d..(i + 1) * d];
        for &(branch, start, width) in model.branches() {
            let cached = match branch {
                Branch::Appearance3d => v.appearance3d,
                Branch::Appearance2d => v.appearance2d,
                _ => continue,
            };
            assert_eq!(
                cached,
                &row[start..start + width],
                "frame {frame}, tracklet {}: cached {} differs from recomputation",
                v.id,
                branch.name()
            );
        }
    }
}

fn run(name: &str, with_sensors: bool) {
    run_on(name, with_sensors, sequence());
}

/// The sequence with whole turns added to most yaws: `ry + 2 pi k`,
/// `k` cycling through -2..=2 over the detections (so up to 5 pi).
fn turned_sequence() -> Sequence {
    let mut seq = sequence();
    let dets = seq.frames.iter_mut().flatten();
    for (k, d) in dets.enumerate() {
        d.box3d.ry += std::f64::consts::TAU * ((k % 5) as f64 - 2.0);
    }
    seq
}

fn run_on(name: &str, with_sensors: bool, seq: Sequence) {
    let model = Arc::new(Model::load(dir().join(name).join("weights.safetensors")).unwrap());
    let appearance =
        model.has_branch(Branch::Appearance3d) || model.has_branch(Branch::Appearance2d);
    let (e, _) = read_tensors(&dir().join(name).join("expected.safetensors"));
    let out_off = offsets(&e["out.offsets"].1);
    let trk_off = offsets(&e["out.trk_offsets"].1);
    let aff_off = offsets(&e["out.aff_offsets"].1);
    let matches: Vec<[usize; 3]> = e["out.match"]
        .1
        .chunks_exact(3)
        .map(|m| [m[0] as usize, m[1] as usize, m[2] as usize])
        .collect();
    let mut tracker = Tracker::new(model.clone()).unwrap();
    let mut ws = model.workspace();
    let mut latest: HashMap<u64, (Vec<f32>, Vec<f32>)> = HashMap::new();
    let mut next_id = 1u64;
    let (mut det_base, mut reported) = (0, 0);
    for (f, (dets, scan)) in seq.frames.iter().zip(&seq.scans).enumerate() {
        let (stride, pixels) = image(f);
        let frame = Frame {
            detections: dets,
            calibration: Some(&seq.calib),
            image: with_sensors.then(|| Image::new(IMG_W, IMG_H, stride, &pixels).unwrap()),
            scan: with_sensors.then_some(&scan[..]),
        };
        let out = tracker.step(&frame).unwrap();
        let n = dets.len();

        let keep: Vec<bool> = e["out.keep"].1[det_base..det_base + n]
            .iter()
            .map(|&k| k == 1.0)
            .collect();
        assert_eq!(out.kept(), &keep[..], "frame {f}: keep");
        if let Some(tau) = e.get("out.tau") {
            let tau_f = out.tau().expect("frame selection gives tau");
            assert!(
                close(tau_f.into(), tau.1[f]),
                "frame {f}: tau {tau_f} vs {}",
                tau.1[f]
            );
        } else {
            let want = &e["out.lambda"].1[det_base..det_base + n];
            for (j, (&l, &w)) in out.lambda().iter().zip(want).enumerate() {
                assert!(close(l.into(), w), "frame {f}, det {j}: lambda {l} vs {w}");
            }
            assert_eq!(out.lambda().len(), n);
        }
        let ids: Vec<u64> = e["out.trk_ids"].1[trk_off[f]..trk_off[f + 1]]
            .iter()
            .map(|&v| v as u64)
            .collect();
        assert_eq!(out.tracklet_ids(), &ids[..], "frame {f}: tracklets");
        let want_aff = &e["out.affinity"].1[aff_off[f]..aff_off[f + 1]];
        assert_eq!(
            out.affinity().len(),
            want_aff.len(),
            "frame {f}: affinity size"
        );
        for (k, (&a, &w)) in out.affinity().iter().zip(want_aff).enumerate() {
            assert!(close(a.into(), w), "frame {f}: affinity[{k}] {a} vs {w}");
        }
        let want_matches: Vec<(u64, usize)> = matches
            .iter()
            .filter(|m| m[0] == f)
            .map(|m| (m[1] as u64, m[2]))
            .collect();
        assert_eq!(out.matches(), &want_matches[..], "frame {f}: matches");

        let tracks = out.tracks();
        assert_eq!(
            tracks.len(),
            out_off[f + 1] - out_off[f],
            "frame {f}: reports"
        );
        for (t, r) in tracks.iter().zip(out_off[f]..out_off[f + 1]) {
            let (id, j) = (e["out.id"].1[r] as u64, e["out.det"].1[r] as usize);
            assert_eq!((t.id, t.detection), (id, j), "frame {f}: report");
            assert_eq!(t.box3d, dets[j].box3d);
            match e.get("out.score") {
                // Version 2 writes the reported score (lambda_j with report_score = lambda).
                Some(score) => assert!(
                    close(t.score, score.1[r]),
                    "frame {f}: reported score {} vs {}",
                    t.score,
                    score.1[r]
                ),
                None => assert_eq!(t.score, dets[j].score),
            }
            let bbox = t.bbox2d.expect("calibrated frames report a 2D box");
            for (c, &b) in bbox.iter().enumerate() {
                let want = e["out.bbox2d"].1[4 * r + c];
                assert!((b - want).abs() <= 1e-6, "frame {f}: bbox2d {b} vs {want}");
            }
            if let Some(own) = dets[j].bbox2d {
                assert_eq!(bbox, own, "the detector's 2D box is reported as given");
            }
        }
        reported += tracks.len();

        if appearance {
            let p = tracker.config().num_points * 4;
            let s = tracker.config().crop_size;
            let c = 3 * s * s;
            let crops_of = |j: usize| {
                let pts = tracker.detection_points();
                let img = tracker.detection_crops();
                (
                    pts.get(j * p..(j + 1) * p).unwrap_or(&[]).to_vec(),
                    img.get(j * c..(j + 1) * c).unwrap_or(&[]).to_vec(),
                )
            };
            let matched: Vec<usize> = tracker.output().matches().iter().map(|m| m.1).collect();
            for &(id, j) in tracker.output().matches() {
                latest.insert(id, crops_of(j));
            }
            for j in (0..n).filter(|&j| keep[j] && !matched.contains(&j)) {
                latest.insert(next_id, crops_of(j));
                next_id += 1;
            }
            check_cache(&tracker, &latest, &mut ws, f);
        }
        det_base += n;
    }
    assert_eq!(reported, e["out.id"].1.len());
    assert_eq!(det_base, e["out.keep"].1.len());
}

#[test]
fn all_branch_model_reproduces_the_reference_tracker() {
    run("all_branches_frame", true);
}

#[test]
fn motion_only_model_reproduces_the_reference_tracker() {
    run("motion_instance", false);
}

/// Version 2: geometric edge features on every layer and births gating
/// (dropped detections continue tracklets but never start one).
#[test]
fn births_gated_geometric_model_reproduces_the_reference_tracker() {
    run("v2_motion_frame_births", false);
}

/// Version 2: instance selection reporting lambda as the track score.
#[test]
fn lambda_reporting_model_reproduces_the_reference_tracker() {
    run("v2_motion_instance_lambda", false);
}

/// MODEL.md section 2: the same physical boxes given with whole turns added
/// to theta track exactly as the reference did on the original ones, through
/// every branch (projected 2D boxes, point and image crops, both motion
/// branches) and the geometric edge features.
#[test]
fn whole_turns_of_theta_change_nothing() {
    run_on("all_branches_frame", true, turned_sequence());
    run_on("v2_motion_frame_births", false, turned_sequence());
}
