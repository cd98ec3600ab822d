//! A session with a dedicated pool leaves no thread behind when dropped
//! (what `autoselect_tracker_free` relies on). Alone in its test binary, so
//! no other test's threads change the count.

use std::path::Path;

use autoselect::io::record::RecordedFrame;
use autoselect::session::{Session, Weights};

#[cfg(target_os = "linux")]
fn threads() -> usize {
    std::fs::read_dir("/proc/self/task").unwrap().count()
}

#[cfg(target_os = "linux")]
#[test]
fn dropping_a_session_joins_its_pool() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/car_frame.safetensors");
    let before = threads();
    let weights = Weights::read(&path).unwrap();
    let config = weights.model.config().clone();
    let mut session = Session::new(weights, config, 3).unwrap();
    let frame = RecordedFrame {
        calib: Some(autoselect::kitti::scene::kitti_calib()),
        ..RecordedFrame::default()
    };
    session.step_recorded(&frame).unwrap();
    assert_eq!(threads(), before + 3);
    drop(session);
    assert_eq!(threads(), before);
}
