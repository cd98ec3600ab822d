//! An arbitrary weights file through the loader and, when it loads, one
//! tracker step on a small frame with every sensor present: errors, never
//! panics, aborts or oversized allocations.
#![no_main]

use std::sync::Arc;

use autoselect::pipeline::geometry::Box3d;
use autoselect::sensor::{Calib, Image, ObjectClass};
use autoselect::{Detection, Frame, Model, Tracker};
use libfuzzer_sys::fuzz_target;

const CALIB: Calib = Calib {
    p2: [
        [721.5, 0.0, 609.6, 44.9],
        [0.0, 721.5, 172.9, 0.2],
        [0.0, 0.0, 1.0, 0.003],
    ],
    r0_rect: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    tr_velo_to_cam: [
        [0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, -1.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],
    ],
};

fuzz_target!(|data: &[u8]| {
    let Ok(model) = Model::from_bytes(data.to_vec(), "fuzz.safetensors") else {
        return;
    };
    let Ok(mut tracker) = Tracker::new(Arc::new(model)) else {
        return;
    };
    let class = ObjectClass::parse(tracker_class(&tracker)).unwrap_or(ObjectClass::Car);
    let detections = [(1.0, 20.0), (-3.0, 12.0)].map(|(x, z)| Detection {
        box3d: Box3d {
            x,
            y: 1.6,
            z,
            l: 4.0,
            w: 1.7,
            h: 1.5,
            ry: 0.3,
        },
        score: 5.0,
        class,
        bbox2d: None,
    });
    let pixels = vec![128u8; 3 * 64 * 32];
    let scan: Vec<[f32; 4]> = (0..64)
        .map(|k| [20.0 + k as f32 * 0.01, -1.0, -0.8, 0.5])
        .collect();
    let frame = Frame {
        detections: &detections,
        calibration: Some(&CALIB),
        image: Image::new(64, 32, 3 * 64, &pixels).ok(),
        scan: Some(&scan),
    };
    for _ in 0..2 {
        let _ = tracker.step(&frame);
    }
});

fn tracker_class(tracker: &Tracker) -> &'static str {
    tracker.class().kitti_name()
}
