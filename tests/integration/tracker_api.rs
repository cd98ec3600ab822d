//! The tracker's contract with its caller: typed errors naming the missing
//! or bad input (and no state change on error), frames without detections,
//! ids unique for the tracker's life and restarting after `reset`,
//! run-time config overrides, and the multi-class router.

use crate::common;

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use crate::common::{calibration, model_tensors, serialize, Rng, Spec};
use autoselect::pipeline::geometry::Box3d;
use autoselect::sensor::Image;
use autoselect::sensor::ObjectClass;
use autoselect::tracker::{Detection, Frame, MultiClassTracker, Tracker};
use autoselect::{Config, Error, Model};

fn model(spec: &Spec, class: &str, seed: u64) -> Arc<Model> {
    let mut meta = common::metadata(spec.selection);
    meta.insert("class".into(), class.into());
    meta.insert("crop_size".into(), "32".into());
    meta.insert("num_points".into(), "16".into());
    let bytes = serialize(&model_tensors(spec, seed), Some(meta));
    Arc::new(Model::from_bytes(bytes, class).unwrap())
}

fn motion_only() -> Spec {
    Spec {
        appearance3d: None,
        appearance2d: None,
        ..Spec::narrow()
    }
}

fn random_detections(rng: &mut Rng, n: usize, class: ObjectClass) -> Vec<Detection> {
    (0..n)
        .map(|_| Detection {
            box3d: Box3d {
                x: rng.uniform_f32(-10.0, 10.0).into(),
                y: 1.6,
                z: rng.uniform_f32(8.0, 40.0).into(),
                l: 4.0,
                w: 1.7,
                h: 1.5,
                ry: rng.uniform_f32(-3.0, 3.0).into(),
            },
            score: rng.uniform_f32(0.0, 12.0).into(),
            class,
            bbox2d: None,
        })
        .collect()
}

fn field(err: Error) -> String {
    match err {
        Error::Input { field, .. } => field,
        other => panic!("expected an input error, got {other}"),
    }
}

#[test]
fn missing_branch_inputs_are_errors_naming_the_field() {
    let tracker_model = model(&Spec::narrow(), "Car", 1);
    let mut tracker = Tracker::new(tracker_model).unwrap();
    let calib = calibration();
    let pixels = vec![0u8; 64 * 48 * 3];
    let image = Image::new(64, 48, 64 * 3, &pixels).unwrap();
    let scan = [[10.0f32, 0.0, -1.0, 0.5]];
    let dets = random_detections(&mut Rng::new(3), 2, ObjectClass::Car);
    let full = Frame {
        detections: &dets,
        calibration: Some(&calib),
        image: Some(image),
        scan: Some(&scan),
    };
    let cases = [
        (
            Frame {
                image: None,
                ..full
            },
            "frame.image",
        ),
        (Frame { scan: None, ..full }, "frame.scan"),
        (
            Frame {
                calibration: None,
                ..full
            },
            "frame.calibration",
        ),
    ];
    for (frame, name) in cases {
        assert_eq!(field(tracker.step(&frame).unwrap_err()), name);
        // Even without detections: the branch's input is still required.
        let empty = Frame {
            detections: &[],
            ..frame
        };
        assert_eq!(field(tracker.step(&empty).unwrap_err()), name);
    }
    assert_eq!(tracker.frames(), 0, "failed steps do not count");
    let tracks = tracker.step(&full).unwrap().tracks().len();
    assert_eq!(
        tracks,
        tracker.tracklets().len(),
        "frame 0 reports every birth"
    );
    assert_eq!(tracker.frames(), 1);
}

#[test]
fn bad_detections_are_errors_and_change_nothing() {
    let mut tracker = Tracker::new(model(&motion_only(), "Car", 2)).unwrap();
    let calib = calibration();
    let mut dets = random_detections(&mut Rng::new(4), 3, ObjectClass::Car);
    let ok = Frame {
        detections: &dets,
        calibration: Some(&calib),
        ..Default::default()
    };
    tracker.step(&ok).unwrap();
    let live: Vec<u64> = tracker.tracklets().map(|t| t.id).collect();
    dets[1].box3d.z = f64::NAN;
    let bad = Frame {
        detections: &dets,
        calibration: Some(&calib),
        ..Default::default()
    };
    assert_eq!(
        field(tracker.step(&bad).unwrap_err()),
        "detections[1].box3d"
    );
    dets[1].box3d.z = 20.0;
    dets[2].class = ObjectClass::Cyclist;
    let wrong = Frame {
        detections: &dets,
        calibration: Some(&calib),
        ..Default::default()
    };
    assert_eq!(
        field(tracker.step(&wrong).unwrap_err()),
        "detections[2].class"
    );
    dets[2].class = ObjectClass::Car;
    dets[0].score = f64::INFINITY;
    let inf = Frame {
        detections: &dets,
        calibration: Some(&calib),
        ..Default::default()
    };
    assert_eq!(
        field(tracker.step(&inf).unwrap_err()),
        "detections[0].score"
    );
    assert_eq!(tracker.frames(), 1);
    let after: Vec<u64> = tracker.tracklets().map(|t| t.id).collect();
    assert_eq!(live, after);
}

#[test]
fn ids_are_unique_for_life_and_restart_after_reset() {
    let config = Config {
        min_hits: 1,
        max_age: 1,
        ..model(&motion_only(), "Car", 5).config().clone()
    };
    let mut tracker = Tracker::with_config(model(&motion_only(), "Car", 5), config).unwrap();
    assert_eq!(tracker.config().min_hits, 1);
    let calib = calibration();
    let mut rng = Rng::new(9);
    let mut born = Vec::new();
    let mut last_live: HashSet<u64> = HashSet::new();
    for f in 0..40 {
        // Every fourth frame is empty.
        let n = if f % 4 == 3 { 0 } else { 1 + f % 5 };
        let dets = random_detections(&mut rng, n, ObjectClass::Car);
        let frame = Frame {
            detections: &dets,
            calibration: Some(&calib),
            ..Default::default()
        };
        let out = tracker.step(&frame).unwrap();
        assert_eq!(out.kept().len(), n);
        assert_eq!(out.affinity().len(), out.tracklet_ids().len() * n);
        for t in out.tracks() {
            // min_hits = 1: everything matched or born is reported.
            assert!(out.kept()[t.detection]);
            assert!(
                t.bbox2d.is_some(),
                "projected 2D box without a detector box"
            );
        }
        let reported: HashSet<u64> = out.tracks().iter().map(|t| t.id).collect();
        for &id in &reported {
            if !last_live.contains(&id) {
                born.push(id);
            }
        }
        assert_eq!(reported.len(), out.tracks().len(), "one report per id");
        // min_hits = 1: every kept detection is matched or born, and reported.
        let kept = out.kept().iter().filter(|&&k| k).count();
        assert_eq!(out.tracks().len(), kept);
        last_live = tracker.tracklets().map(|t| t.id).collect();
        // max_age = 1: a tracklet that missed this frame is gone.
        assert!(tracker.tracklets().all(|t| t.misses == 0));
    }
    let unique: HashSet<u64> = born.iter().copied().collect();
    assert_eq!(unique.len(), born.len(), "an id was reused");
    let mut sorted = born.clone();
    sorted.sort_unstable();
    assert_eq!(
        sorted,
        (1..=born.len() as u64).collect::<Vec<_>>(),
        "ids count from 1 without gaps"
    );
    tracker.reset();
    assert_eq!(tracker.frames(), 0);
    let dets = random_detections(&mut rng, 2, ObjectClass::Car);
    let frame = Frame {
        detections: &dets,
        calibration: Some(&calib),
        ..Default::default()
    };
    let ids: Vec<u64> = tracker
        .step(&frame)
        .unwrap()
        .tracks()
        .iter()
        .map(|t| t.id)
        .collect();
    let kept = tracker.output().kept().iter().filter(|&&k| k).count();
    assert_eq!(ids, (1..=kept as u64).collect::<Vec<_>>());
}

#[test]
fn invalid_configs_are_rejected() {
    let m = model(&motion_only(), "Car", 6);
    for (config, name) in [
        (
            Config {
                history: 0,
                ..m.config().clone()
            },
            "config.history",
        ),
        (
            Config {
                affinity_threshold: f32::NAN,
                ..m.config().clone()
            },
            "config.affinity_threshold",
        ),
    ] {
        match Tracker::with_config(m.clone(), config) {
            Err(e) => assert_eq!(field(e), name),
            Ok(_) => panic!("{name} accepted"),
        }
    }
    let mut tracker = Tracker::new(m.clone()).unwrap();
    let calib = calibration();
    let dets = random_detections(&mut Rng::new(8), 3, ObjectClass::Car);
    let frame = Frame {
        detections: &dets,
        calibration: Some(&calib),
        ..Default::default()
    };
    tracker.step(&frame).unwrap();
    let longer = Config {
        history: 7,
        ..m.config().clone()
    };
    assert_eq!(
        field(tracker.set_config(longer.clone()).unwrap_err()),
        "config.history"
    );
    tracker.reset();
    tracker.set_config(longer).unwrap();
    assert_eq!(tracker.config().history, 7);
    for _ in 0..8 {
        tracker.step(&frame).unwrap();
    }
    assert!(tracker.tracklets().all(|t| t.box3d.len() <= 7 * 8));
    let truck = model(&motion_only(), "Truck", 6);
    assert!(matches!(Tracker::new(truck), Err(Error::Input { .. })));
}

#[test]
fn multi_class_tracker_routes_detections_by_class() {
    let spec = motion_only();
    let models: HashMap<ObjectClass, Arc<Model>> = ObjectClass::ALL
        .into_iter()
        .zip([11, 12, 13])
        .map(|(c, seed)| (c, model(&spec, c.kitti_name(), seed)))
        .collect();
    let mut multi = MultiClassTracker::new(models.values().cloned()).unwrap();
    assert_eq!(multi.classes().collect::<Vec<_>>(), ObjectClass::ALL);
    let mut alone: HashMap<ObjectClass, Tracker> = models
        .iter()
        .map(|(&c, m)| (c, Tracker::new(m.clone()).unwrap()))
        .collect();
    let calib = calibration();
    let mut rng = Rng::new(21);
    for f in 0..12 {
        let mut dets = Vec::new();
        for (k, class) in ObjectClass::ALL.into_iter().enumerate() {
            dets.extend(random_detections(&mut rng, (f + k) % 4, class));
        }
        // Interleave the classes in the stream.
        let mut order: Vec<usize> = (0..dets.len()).collect();
        order.sort_by_key(|&k| (k * 7) % dets.len().max(1));
        let stream: Vec<Detection> = order.iter().map(|&k| dets[k]).collect();
        let frame = Frame {
            detections: &stream,
            calibration: Some(&calib),
            ..Default::default()
        };
        multi.step(&frame).unwrap();
        for out in multi.outputs() {
            let own: Vec<Detection> = stream
                .iter()
                .copied()
                .filter(|d| d.class == out.class)
                .collect();
            let expect = alone
                .get_mut(&out.class)
                .unwrap()
                .step(&Frame {
                    detections: &own,
                    calibration: Some(&calib),
                    ..Default::default()
                })
                .unwrap();
            assert_eq!(out.output.tracks(), expect.tracks(), "{}", out.class);
            assert_eq!(out.output.matches(), expect.matches());
            assert_eq!(out.stream_index.len(), own.len());
            for (k, &j) in out.stream_index.iter().enumerate() {
                assert_eq!(stream[j], own[k]);
            }
        }
    }
    let twice = [
        models[&ObjectClass::Car].clone(),
        models[&ObjectClass::Car].clone(),
    ];
    assert!(MultiClassTracker::new(twice).is_err());
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/tracking/motion_instance/weights.safetensors");
    let loaded = MultiClassTracker::load([&file]).unwrap();
    assert_eq!(loaded.classes().collect::<Vec<_>>(), [ObjectClass::Car]);
    assert!(MultiClassTracker::load([&file, &file]).is_err());
}

/// A session's steps made from inside `Session::in_pool` (how the KITTI
/// runner drives a sequence: one entry into the pool, no handoff a frame)
/// run on a worker of the session's own pool and report exactly what the
/// same frames stepped one by one from outside report.
#[test]
fn steps_inside_the_pool_match_steps_from_outside() {
    use autoselect::session::{Session, Weights};
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/car_frame.safetensors");
    let calib = calibration();
    let mut rng = Rng::new(21);
    // Detections that persist (small jitter) so tracks form and match.
    let base = random_detections(&mut rng, 6, ObjectClass::Car);
    let frames: Vec<Vec<Detection>> = (0..12)
        .map(|t| {
            base.iter()
                .map(|d| {
                    let mut d = *d;
                    d.box3d.z += 0.3 * t as f64;
                    d
                })
                .collect()
        })
        .collect();
    let session = || {
        let weights = Weights::read(&path).unwrap();
        let config = weights.model.config().clone();
        Session::new(weights, config, 2).unwrap()
    };
    let run = |session: &mut Session| -> Vec<Vec<autoselect::Track>> {
        frames
            .iter()
            .map(|dets| {
                let frame = Frame {
                    detections: dets,
                    calibration: Some(&calib),
                    image: None,
                    scan: None,
                };
                session.step(&frame).unwrap().tracks().to_vec()
            })
            .collect()
    };
    let outside = run(&mut session());
    let inside = session().in_pool(|session| {
        assert_eq!(rayon::current_num_threads(), 2, "the session's pool");
        assert!(rayon::current_thread_index().is_some(), "on a worker");
        run(session)
    });
    assert!(outside.iter().any(|tracks| !tracks.is_empty()));
    assert_eq!(inside, outside);
}
