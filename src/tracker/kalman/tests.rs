//! The Kalman baseline against hand-worked filter steps and the AB3DMOT
//! lifecycle rules.

use super::filter::{align_heading, wrap_angle, Measurement};
use super::*;
use crate::sensor::ObjectClass;
use std::f64::consts::{PI, TAU};

fn car_at(x: f64, z: f64, ry: f64) -> Detection {
    Detection {
        class: ObjectClass::Car,
        box3d: Box3d {
            x,
            y: 1.7,
            z,
            l: 3.9,
            w: 1.6,
            h: 1.5,
            ry,
        },
        score: 5.0,
        bbox2d: Some([x, z, x + 1.0, z + 1.0]),
    }
}

fn car_config() -> KalmanConfig {
    KalmanConfig::for_class("Car").unwrap()
}

fn ids(reports: &[Track]) -> Vec<u64> {
    reports.iter().map(|r| r.id).collect()
}

/// Raw reports carry the frame's detection box exactly; filtered ones
/// the filter's state, which differs once the filter has history.
#[test]
fn raw_reports_are_the_detection_boxes() {
    let raw_config = KalmanConfig {
        reported: ReportedBox::Raw,
        ..car_config()
    };
    let (mut raw, mut filtered) = (
        KalmanTracker::new(raw_config),
        KalmanTracker::new(car_config()),
    );
    let mut differed = false;
    for f in 0..8 {
        let d = [car_at(0.4 * f as f64 + 0.05 * (f % 2) as f64, 20.0, 0.1)];
        let r = raw.step(&d).unwrap();
        let q = filtered.step(&d).unwrap();
        assert_eq!(ids(&r), ids(&q));
        for (r, q) in r.iter().zip(&q) {
            assert_eq!(r.box3d, d[r.detection].box3d);
            assert_eq!((r.score, r.bbox2d), (q.score, q.bbox2d));
            differed |= q.box3d != r.box3d;
        }
    }
    assert!(differed, "the filtered boxes never left the detections");
}

#[test]
fn published_class_settings() {
    let car = KalmanConfig::for_class("Car").unwrap();
    assert_eq!(car.association, Association::Giou3d { min_giou: -0.2 });
    assert_eq!((car.min_hits, car.max_age), (3, 2));
    let ped = KalmanConfig::for_class("Pedestrian").unwrap();
    assert_eq!(ped.association, Association::Giou3d { min_giou: -0.4 });
    assert_eq!((ped.min_hits, ped.max_age), (1, 4));
    let cyc = KalmanConfig::for_class("Cyclist").unwrap();
    assert_eq!(
        cyc.association,
        Association::CentreDistance { max_dist: 2.0 }
    );
    assert_eq!((cyc.min_hits, cyc.max_age), (3, 4));
    assert_eq!(car.score_threshold, None);
    assert!(KalmanConfig::for_class("Van").is_none());
}

#[test]
fn angle_wrapping_and_heading_alignment() {
    assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
    assert!((wrap_angle(PI) + PI).abs() < 1e-12);
    assert!((wrap_angle(-PI) + PI).abs() < 1e-12);
    assert!((wrap_angle(0.3 - 4.0 * PI) - 0.3).abs() < 1e-12);
    // Within 90 degrees: unchanged.
    assert!((align_heading(0.2, 0.5) - 0.2).abs() < 1e-12);
    // Opposite: flipped by pi.
    assert!((align_heading(0.1, 0.1 + PI - TAU) - (0.1 - PI)).abs() < 1e-12);
    // Across the seam: 3.1 vs -3.1 are 0.083 apart, not 6.2.
    let a = align_heading(3.1, -3.1);
    assert!((a - (-3.1 - (TAU - 6.2))).abs() < 1e-12, "{a}");
}

/// One predict and one update from a fresh track, against values
/// derived by hand from P0, Q, R (all diagonal, so every coordinate is
/// a scalar or a position/velocity 2x2 problem).
#[test]
fn single_predict_update_by_hand() {
    let z0 = Measurement::from([1.0, 2.0, 3.0, 0.5, 4.0, 1.6, 1.5]);
    let z1 = Measurement::from([2.0, 2.0, 5.0, 0.7, 4.4, 1.6, 1.2]);
    let mut f = Filter::new(&z0);
    f.predict();
    // Velocity 0: the state is unchanged; P = F P0 F^T + Q.
    for k in 0..3 {
        assert_eq!(f.x[k], z0[k]);
        assert!((f.p[(k, k)] - 10_011.0).abs() < 1e-9);
        assert!((f.p[(k, k + 7)] - 10_000.0).abs() < 1e-9);
        assert!((f.p[(k + 7, k + 7)] - 10_000.01).abs() < 1e-9);
    }
    for k in 3..7 {
        assert!((f.p[(k, k)] - 11.0).abs() < 1e-12);
    }
    f.update(&z1).unwrap();
    // Position: S = 10012, gains 10011/10012 (position) and
    // 10000/10012 (velocity).
    for k in 0..3 {
        let innov = z1[k] - z0[k];
        let want_pos = z0[k] + innov * 10_011.0 / 10_012.0;
        let want_vel = innov * 10_000.0 / 10_012.0;
        assert!((f.x[k] - want_pos).abs() < 1e-9);
        assert!((f.x[k + 7] - want_vel).abs() < 1e-9);
        assert!((f.p[(k, k)] - 10_011.0 / 10_012.0).abs() < 1e-6);
        assert!((f.p[(k, k + 7)] - 10_000.0 / 10_012.0).abs() < 1e-6);
        let want_vv = 10_000.01 - 10_000.0 * 10_000.0 / 10_012.0;
        assert!((f.p[(k + 7, k + 7)] - want_vv).abs() < 1e-6);
    }
    // Heading and size: S = 12, gain 11/12, posterior variance 11/12.
    for k in 3..7 {
        let want = z0[k] + (z1[k] - z0[k]) * 11.0 / 12.0;
        assert!((f.x[k] - want).abs() < 1e-12, "state {k}");
        assert!((f.p[(k, k)] - 11.0 / 12.0).abs() < 1e-9);
    }
}

#[test]
fn constant_velocity_object_keeps_one_id() {
    let mut trk = KalmanTracker::new(car_config());
    for f in 0..30 {
        let x = -15.0 + 1.2 * f as f64;
        let r = trk.step(&[car_at(x, 25.0 - 0.3 * f as f64, 0.1)]).unwrap();
        assert_eq!(ids(&r), vec![1], "frame {f}");
        assert!((r[0].box3d.x - x).abs() < 0.5, "frame {f}");
        assert_eq!(r[0].score, 5.0);
        assert_eq!(r[0].detection, 0);
    }
    // The velocity has converged to the true one.
    let v = trk.tracks[0].filter.x;
    assert!(
        (v[7] - 1.2).abs() < 1e-2 && (v[9] + 0.3).abs() < 1e-2,
        "{v:?}"
    );
}

#[test]
fn gap_longer_than_max_age_gives_a_new_id() {
    // Car: max_age 2. Present 0-4, missing 5 (one frame: survives),
    // present 6-8, missing 9 and 10 (two frames: deleted), back at 11.
    let mut trk = KalmanTracker::new(car_config());
    let mut seen = Vec::new();
    for f in 0..16 {
        let dets = if f == 5 || f == 9 || f == 10 {
            vec![]
        } else {
            vec![car_at(0.5 * f as f64, 20.0, 0.0)]
        };
        let r = trk.step(&dets).unwrap();
        if dets.is_empty() {
            assert!(r.is_empty(), "no report without a detection (frame {f})");
        }
        seen.push(ids(&r));
    }
    for f in [0, 1, 2, 3, 4, 6, 7, 8] {
        assert_eq!(seen[f], vec![1], "frame {f}");
    }
    assert_eq!(trk.tracks[0].id, 2);
    // The new track waits for min_hits = 3 (frames 11, 12, then 13).
    assert!(seen[11].is_empty() && seen[12].is_empty());
    assert_eq!(seen[13], vec![2]);
    assert_eq!(seen[15], vec![2]);
}

#[test]
fn ids_are_never_reused() {
    let mut trk = KalmanTracker::new(car_config());
    trk.step(&[car_at(0.0, 20.0, 0.0), car_at(10.0, 20.0, 0.0)])
        .unwrap();
    trk.step(&[]).unwrap();
    trk.step(&[]).unwrap();
    assert_eq!(trk.num_tracks(), 0);
    // Frame 3 is past the warm-up, so the new track (hits 1) is not
    // reported yet; its id is the next one, 3.
    assert!(trk.step(&[car_at(0.0, 20.0, 0.0)]).unwrap().is_empty());
    assert_eq!(trk.tracks[0].id, 3);
}

#[test]
fn heading_flip_keeps_the_track_and_follows_the_detection() {
    let mut trk = KalmanTracker::new(car_config());
    for f in 0..10 {
        // From frame 5 the detector reports the opposite heading.
        let ry = if f < 5 { 0.1 } else { 0.1 - PI };
        let r = trk.step(&[car_at(0.0, 20.0 + 0.5 * f as f64, ry)]).unwrap();
        assert_eq!(ids(&r), vec![1], "frame {f}");
        let got = r[0].box3d.ry;
        let off = wrap_angle(got - ry).abs();
        assert!(off < 1e-3, "frame {f}: heading {got} vs {ry}");
    }
}

#[test]
fn heading_near_the_seam_does_not_swing_through_zero() {
    let mut trk = KalmanTracker::new(car_config());
    for f in 0..8 {
        let ry = if f % 2 == 0 { 3.1 } else { -3.1 };
        let r = trk.step(&[car_at(0.0, 20.0, ry)]).unwrap();
        assert_eq!(ids(&r), vec![1]);
        // Within 0.1 rad of pi in angular distance.
        let off = wrap_angle(r[0].box3d.ry - PI).abs();
        assert!(off < 0.1, "frame {f}: {}", r[0].box3d.ry);
    }
}

#[test]
fn two_crossing_objects_keep_their_ids() {
    // A moves +1 m/frame in x, B -1 m/frame, lanes 0.4 m apart in z,
    // so their footprints overlap heavily around frame 10. Detection
    // order alternates so matching cannot lean on it.
    let mut trk = KalmanTracker::new(car_config());
    for f in 0..21 {
        let a = car_at(-10.0 + f as f64, 20.0, 0.0);
        let b = car_at(10.0 - f as f64, 20.4, 0.0);
        let dets = if f % 2 == 0 { vec![a, b] } else { vec![b, a] };
        let r = trk.step(&dets).unwrap();
        assert_eq!(ids(&r), vec![1, 2], "frame {f}");
        // Frame 0 order is [a, b]: id 1 is A.
        let ra = r.iter().find(|r| r.id == 1).unwrap();
        assert!((ra.box3d.x - (-10.0 + f as f64)).abs() < 0.3, "frame {f}");
        assert!((ra.box3d.z - 20.0).abs() < 0.2, "frame {f}");
    }
}

#[test]
fn min_hits_reporting_rule() {
    let mut trk = KalmanTracker::new(car_config());
    // Object P from frame 0; object Q from frame 4.
    let p = |f: usize| car_at(-20.0 + 0.1 * f as f64, 20.0, 0.0);
    let q = |f: usize| car_at(20.0 - 0.1 * f as f64, 30.0, 0.0);
    let mut seen = Vec::new();
    for f in 0..9 {
        let mut dets = vec![p(f)];
        if f >= 4 && f != 7 {
            dets.push(q(f));
        }
        seen.push(ids(&trk.step(&dets).unwrap()));
    }
    // P: frames 0-2 by the warm-up (f < 3), then hits >= 3.
    for (f, frame_ids) in seen.iter().enumerate() {
        assert!(frame_ids.contains(&1), "frame {f}");
    }
    // Q born at 4 (hits 1), 5 (hits 2): not reported; 6 (hits 3): yes;
    // missed at 7: not reported; matched again at 8: reported.
    assert!(!seen[4].contains(&2) && !seen[5].contains(&2));
    assert!(seen[6].contains(&2));
    assert!(!seen[7].contains(&2));
    assert!(seen[8].contains(&2));
}

#[test]
fn warm_up_reports_new_tracks_in_the_first_frames() {
    let mut trk = KalmanTracker::new(car_config());
    trk.step(&[]).unwrap();
    // Frame 1 < min_hits: a track born now is reported at once.
    let r = trk.step(&[car_at(0.0, 20.0, 0.0)]).unwrap();
    assert_eq!(ids(&r), vec![1]);
    let r = trk.step(&[car_at(0.0, 20.0, 0.0)]).unwrap();
    assert_eq!(ids(&r), vec![1]); // frame 2, hits 2: still warm-up
                                  // Frame 3, a second object is born: hits 1 and no warm-up.
    let r = trk
        .step(&[car_at(0.0, 20.0, 0.0), car_at(9.0, 20.0, 0.0)])
        .unwrap();
    assert_eq!(ids(&r), vec![1]);
}

#[test]
fn centre_distance_association() {
    let mut trk = KalmanTracker::new(KalmanConfig::for_class("Cyclist").unwrap());
    trk.step(&[car_at(0.0, 20.0, 0.0)]).unwrap();
    // 1.5 m away: matched (<= 2 m).
    let r = trk.step(&[car_at(1.5, 20.0, 0.0)]).unwrap();
    assert_eq!(ids(&r), vec![1]);
    // The filter predicts ~1.5 m further (x ~ 3); a detection at x = 6
    // is ~3 m from the prediction: a new track (id 2), 1 missed.
    let r = trk.step(&[car_at(6.0, 20.0, 0.0)]).unwrap();
    assert_eq!(ids(&r), vec![2]);
    assert_eq!(trk.num_tracks(), 2);
}

#[test]
fn score_threshold_drops_detections() {
    let mut cfg = car_config();
    cfg.score_threshold = Some(1.0);
    let mut trk = KalmanTracker::new(cfg);
    let mut low = car_at(10.0, 20.0, 0.0);
    low.score = 0.5;
    let r = trk.step(&[low, car_at(0.0, 20.0, 0.0)]).unwrap();
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].detection, 1);
    assert_eq!(trk.num_tracks(), 1);
}

#[test]
fn non_finite_detection_is_an_error_naming_it() {
    let mut trk = KalmanTracker::new(car_config());
    let mut bad = car_at(0.0, 20.0, 0.0);
    bad.box3d.h = f64::NAN;
    let err = trk.step(&[car_at(5.0, 20.0, 0.0), bad]).unwrap_err();
    assert_eq!(err, KalmanError::InvalidDetection { index: 1 });
    let mut bad = car_at(0.0, 20.0, 0.0);
    bad.score = f64::INFINITY;
    let err = trk.step(&[bad]).unwrap_err();
    assert_eq!(err, KalmanError::InvalidDetection { index: 0 });
    assert!(err.to_string().contains("detection 0"));
}

#[test]
fn extreme_but_finite_detections_do_not_panic() {
    let mut trk = KalmanTracker::new(car_config());
    let mut huge = car_at(1e308, 20.0, 0.0);
    huge.box3d.l = 1e308;
    for _ in 0..4 {
        let _ = trk.step(&[huge, car_at(0.0, 0.0, 1e300)]);
    }
    let mut trk = KalmanTracker::new(KalmanConfig::for_class("Cyclist").unwrap());
    for _ in 0..4 {
        let _ = trk.step(&[huge, huge]);
    }
}
