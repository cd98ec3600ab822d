//! Streaming tracking, frame by frame: the example of `docs/streaming.md`.
//!
//!     cargo run --example stream -- WEIGHTS [KITTI_DIR] [SEQUENCE]
//!
//! Reads one sequence's PointRCNN detections and calibration from a KITTI
//! directory (default `../shared/data/kitti`, sequence `0000`), runs the
//! learned tracker of the weights' class over every frame and prints the
//! reported tracks.

use std::error::Error;
use std::path::PathBuf;
use std::sync::Arc;

use autoselect::kitti;
use autoselect::sensor::ObjectClass;
use autoselect::{Detection, Frame, Model, Tracker};

fn main() -> Result<(), Box<dyn Error>> {
    let mut args = std::env::args().skip(1);
    let weights = args
        .next()
        .ok_or("usage: stream WEIGHTS [KITTI_DIR] [SEQUENCE]")?;
    let root = PathBuf::from(args.next().unwrap_or("../shared/data/kitti".into()));
    let seq = args.next().unwrap_or("0000".into());

    // One model, shareable by many trackers (e.g. one per sequence).
    let model = Arc::new(Model::load(&weights)?);
    let class = ObjectClass::parse(model.class()).ok_or("the weights track an unknown class")?;
    // Settings default to the weights' metadata; override any of them.
    let mut config = model.config().clone();
    config.min_hits = 3;
    let mut tracker = Tracker::with_config(model, config)?;

    let calib = kitti::read_calib(&root.join(format!("calib/{seq}.txt")))?;
    let path = root.join(format!(
        "detections/pointrcnn/{}/{seq}.txt",
        class.kitti_name()
    ));
    let rows = kitti::read_detections(&path)?;
    let last = rows.iter().map(|d| d.frame).max().unwrap_or(0);
    let frames = kitti::group_by_frame(rows, last + 1, &path)?;

    let mut detections = Vec::new(); // reused: steady-state steps do not allocate
    for (f, rows) in frames.iter().enumerate() {
        detections.clear();
        detections.extend(rows.iter().map(|d| Detection {
            box3d: d.box3d,
            score: d.score,
            class: d.class,
            bbox2d: Some(d.bbox2d),
        }));
        let frame = Frame {
            detections: &detections,
            calibration: Some(&calib),
            image: None, // needed only by an appearance2d branch
            scan: None,  // needed only by an appearance3d branch
        };
        let out = tracker.step(&frame)?;
        for t in out.tracks() {
            let b = t.box3d;
            println!(
                "{f} id {} at ({:.2}, {:.2}, {:.2}) score {:.2}",
                t.id, b.x, b.y, b.z, t.score
            );
        }
        let kept = out.kept().iter().filter(|&&k| k).count();
        eprintln!(
            "frame {f}: {kept}/{} detections kept, {} matches, networks {:?}",
            detections.len(),
            out.matches().len(),
            out.timings().model.features
        );
    }
    Ok(())
}
