//! One frame through a seeded random model at chosen sizes, for measuring
//! the peak resident memory that `docs/limits.md` bounds:
//!
//!     /usr/bin/time -v cargo run --example peak_memory -- \
//!         THREADS TRACKLETS DETECTIONS HISTORY POINTS CROP RESNET_WIDTH [GNN_WIDTH]
//!
//! The model has every branch: LSTMs of width 128, the
//! synthetic PointNet, and a ResNet whose stem and two single-block stages
//! are RESNET_WIDTH channels wide (1024 is the limit's worst case for the
//! per-thread buffers), then GNN layers of GNN_WIDTH (default 128).
//! Prints the resident memory before the frame and the peak during it
//! (Linux: `VmRSS`, and `VmHWM` after resetting it through
//! `/proc/self/clear_refs`), so building the model does not count.

use std::error::Error;

use autoselect::engine::synthetic::{model_bytes, Spec, SyntheticFrame};
use autoselect::Model;

fn main() -> Result<(), Box<dyn Error>> {
    let usage = "usage: peak_memory THREADS TRACKLETS DETECTIONS HISTORY POINTS CROP \
                 RESNET_WIDTH [GNN_WIDTH]";
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse())
        .collect::<Result<_, _>>()?;
    let &[threads, m, n, history, points, crop, resnet] = args.get(..7).ok_or(usage)? else {
        return Err(usage.into());
    };
    let gnn = args.get(7).copied().unwrap_or(128);
    let spec = Spec {
        motion3d: Some(128),
        appearance3d: Some(1024),
        motion2d: Some(128),
        appearance2d: Some((vec![resnet, resnet], vec![1, 1], 1024)),
        gnn: vec![gnn, gnn],
        edge_hidden: 64,
        selection: "frame",
    };
    let bytes = model_bytes(&spec, 7);
    println!("weights: {} MB", bytes.len() >> 20);
    let model = Model::from_bytes(bytes, "peak_memory")?;
    let mut config = model.config().clone();
    config.history = history;
    config.num_points = points;
    config.crop_size = crop;
    model.validate_config(&config)?;
    let frame = SyntheticFrame::random(1, m, n, history, points, crop);
    let input_floats = frame.trk_points.len()
        + frame.trk_crop.len()
        + frame.det_points.len()
        + frame.det_crop.len()
        + frame.trk_box3d.len();
    println!("inputs: {} MB", (input_floats * 4) >> 20);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let mut ws = model.workspace();
    // Drops the building's peak: from here `VmHWM` is the frame's.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
    let before = status_mb("VmRSS");
    let start = std::time::Instant::now();
    pool.install(|| model.forward(&frame.inputs(), &config, &mut ws))?;
    println!(
        "forward of {m} tracklets and {n} detections on {threads} threads: {:.1} s",
        start.elapsed().as_secs_f64()
    );
    println!(
        "resident before the frame: {before} MB, peak during it: {} MB",
        status_mb("VmHWM")
    );
    Ok(())
}

/// A `/proc/self/status` memory line in MB ("?" where there is none).
fn status_mb(key: &str) -> String {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            let line = s.lines().find(|l| l.starts_with(key))?;
            let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
            Some((kb >> 10).to_string())
        })
        .unwrap_or_else(|| "?".into())
}
