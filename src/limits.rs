//! The engine's size limits (MODEL.md section 1: every size is bounded
//! before anything is allocated) and the checks of a value against them.
//! The tracker settings' limits are applied by [`crate::config::Config::validate`],
//! the one validation every entry point runs (metadata, CLI, C, records).
//!
//! Each value is generous for real use (the paper's sizes and the KITTI
//! maxima with a wide margin) yet small enough that the largest allowed
//! model and frame stay within about 100 MB of buffers per worker thread
//! and a few hundred MB per tracker; `docs/limits.md` derives both bounds.

/// H, boxes kept per tracklet. Paper: 5; 64 frames are 6.4 s of KITTI.
pub const MAX_HISTORY: usize = 64;
/// P, points per LiDAR crop. Paper: 512; twice that.
pub const MAX_POINTS: usize = 1024;
/// S, the side of image crops. Paper: 84; 128 keeps a ResNet's activations
/// of the widest allowed model near 100 MB per worker.
pub const MAX_CROP_SIZE: usize = 128;
/// N, detections in one frame. KITTI PointRCNN: at most 19 Car detections
/// a frame; 512 also covers a low-threshold detector in dense traffic.
pub const MAX_DETECTIONS: usize = 512;
/// M, live tracklets of one tracker. Births are bounded by N per frame and
/// deaths by `max_age`; a frame that would exceed this is refused. The
/// assignment's cost matrix at M x N is 8 MB.
pub const MAX_TRACKLETS: usize = 2048;
/// Any layer width (Linear outputs, conv channels, LSTM hidden size) read
/// from a weights file. Paper: PointNet 1024, ResNet-18 512, LSTM 128.
pub const MAX_WIDTH: usize = 1024;
/// Stacked LSTM layers. PyTorch models use 1-2.
pub const MAX_LSTM_LAYERS: usize = 8;
/// GNN layers. GNN3DMOT: 4.
pub const MAX_GNN_LAYERS: usize = 16;
/// ResNet stages and blocks per stage. ResNet-152 has 4 stages with at
/// most 36 blocks; 64 is ample.
pub const MAX_RESNET_STAGES: usize = 8;
pub const MAX_RESNET_BLOCKS: usize = 64;
/// Size of a safetensors file (weights or golden case), read whole into
/// memory. The paper-size model (ResNet-18 branch) is about 50 MB, the
/// shipped models and cases a few hundred KB.
pub const MAX_TENSOR_FILE_BYTES: u64 = 256 << 20;
/// Frames of one sequence (seqmap frame count, record frame count).
/// KITTI's longest tracking sequence has 1,059 frames; a day at 10 Hz is
/// 864,000.
pub const MAX_FRAMES: u32 = 1_000_000;
/// Sequences in one seqmap. KITTI tracking has 50.
pub const MAX_SEQUENCES: usize = 10_000;
/// Worker threads of a dedicated pool. The bound: beyond this a
/// request is refused before any thread starts.
pub const MAX_THREADS: usize = 256;
/// Image width and height in pixels. KITTI: 1242 x 375; 8192 x 8192 RGB
/// is 192 MB.
pub const MAX_IMAGE_SIDE: usize = 8192;
/// LiDAR points in one scan. KITTI HDL-64: about 120,000; 2^21 points are
/// 32 MB.
pub const MAX_SCAN_POINTS: usize = 1 << 21;
/// `min_hits` and `max_age` in frames: far beyond any useful value, small
/// enough that counters never wrap.
pub const MAX_FRAME_COUNTER: u32 = 1_000_000;

/// A size that must lie in `1..=limit`; the message names the limit.
pub fn check_size(value: usize, limit: usize) -> Result<(), String> {
    if value == 0 {
        Err("must be at least 1".to_string())
    } else if value > limit {
        Err(format!("{value} exceeds the limit {limit}"))
    } else {
        Ok(())
    }
}

/// A count that may be 0 but not exceed `limit`.
pub fn check_count(value: usize, limit: usize) -> Result<(), String> {
    if value > limit {
        Err(format!("{value} exceeds the limit {limit}"))
    } else {
        Ok(())
    }
}

/// Worker threads of a dedicated pool (0 = the global pool).
pub fn check_threads(threads: usize) -> Result<(), String> {
    check_count(threads, MAX_THREADS)
}
