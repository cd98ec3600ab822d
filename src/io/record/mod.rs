//! Record and replay: a versioned binary file holding a tracker run's exact
//! input stream (detections, calibration, image, LiDAR per frame), the
//! weights' SHA-256 and path, the run-time config, and every output
//! (reported tracks, selection, affinity, matches). A replay re-runs the
//! inputs and compares every output bit for bit. From version 3 the header
//! and every frame end with a SHA-256 of their bytes, so a damaged input or
//! config reads as a corrupted record, never as a divergence of the engine. The layout is specified in
//! `docs/record-format.md`; this module is its only reader (`decode`) and
//! writer (`encode`), `diff` names the first divergence.
//!
//! Values are stored as their IEEE-754 bits, so a decoded record compares
//! exactly. Reading never panics: a truncated or corrupted file gives a
//! [`RecordError`] naming the byte offset and, inside a frame, the frame.

use crate::config::Config;
use crate::pipeline::geometry::Box3d;
use crate::sensor::{Calib, PointCloud, RgbImage};
use crate::tracker::{Frame, FrameOutput};

mod decode;
mod diff;
mod encode;
#[cfg(test)]
mod tests;

pub use diff::{first_divergence, Divergence};
pub use encode::{encode_output, OutputHasher, RecordWriter};

/// The first eight bytes of every record.
pub const MAGIC: &[u8; 8] = b"ASRECORD";
/// The format version this module writes. It also reads versions 1 (whose
/// config lacks `selection_gates` and `report_score`: the defaults) and 2,
/// neither of which carries the header and frame checksums.
pub const VERSION: u32 = 3;
/// The first version whose header and frames carry their own SHA-256.
const FIRST_CHECKSUMMED_VERSION: u32 = 3;
const FRAME_TAG: u8 = b'F';
const END_TAG: u8 = b'E';

/// What a run was started with.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSettings {
    /// SHA-256 of the weights file's bytes.
    pub weights_sha256: [u8; 32],
    /// Where the weights were read from (informational; replay may override).
    pub weights_path: String,
    /// The effective tracker config (the weights' defaults with overrides).
    pub config: Config,
}

/// One detection as the tracker received it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecordedDetection {
    pub box3d: Box3d,
    pub score: f64,
    /// The detector's own 2D box `[x1, y1, x2, y2]`, if it gave one.
    pub bbox2d: Option<[f64; 4]>,
}

/// One frame's input.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordedFrame {
    pub detections: Vec<RecordedDetection>,
    pub calib: Option<Calib>,
    pub image: Option<RgbImage>,
    pub lidar: Option<PointCloud>,
}

impl RecordedFrame {
    /// A copy of what a tracker step was given.
    pub fn from_frame(frame: &Frame) -> Self {
        RecordedFrame {
            detections: frame
                .detections
                .iter()
                .map(|d| RecordedDetection {
                    box3d: d.box3d,
                    score: d.score,
                    bbox2d: d.bbox2d,
                })
                .collect(),
            calib: frame.calibration.cloned(),
            image: frame.image.map(|image| {
                // A record holds whole rows; the borrowed view may stop
                // after the last row's pixels, past which nothing is read.
                let mut data = image.data().to_vec();
                data.resize(image.height() * image.stride(), 0);
                RgbImage {
                    width: image.width(),
                    height: image.height(),
                    stride: image.stride(),
                    data,
                }
            }),
            lidar: frame.scan.map(|points| PointCloud {
                points: points.to_vec(),
            }),
        }
    }
}

/// One reported track.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutputTrack {
    pub id: u64,
    pub box3d: Box3d,
    pub score: f64,
    /// `[x1, y1, x2, y2]` in pixels, if known.
    pub box2d: Option<[f64; 4]>,
    /// Index of the detection reported (matched or born) this frame.
    pub detection: u32,
}

/// Everything a tracker step returned that the replay checks.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OutputFrame {
    pub tracks: Vec<OutputTrack>,
    /// Per detection (N of them): kept by the selection.
    pub keep: Vec<bool>,
    /// tau of frame-level selection.
    pub tau: Option<f32>,
    /// lambda per detection of instance-level selection (else empty).
    pub lambda: Vec<f32>,
    /// Ids of the M tracklets that entered this frame's association (the
    /// rows of `affinity`).
    pub tracklet_ids: Vec<u64>,
    /// `[M, N]` affinity, row-major.
    pub affinity: Vec<f32>,
    /// Accepted `(tracklet id, detection index)` pairs.
    pub matches: Vec<(u64, u32)>,
}

impl From<&FrameOutput> for OutputFrame {
    /// Everything of a [`crate::tracker::Tracker::step`] output except the
    /// timings.
    fn from(o: &FrameOutput) -> Self {
        OutputFrame {
            tracks: o
                .tracks()
                .iter()
                .map(|t| OutputTrack {
                    id: t.id,
                    box3d: t.box3d,
                    score: t.score,
                    box2d: t.bbox2d,
                    detection: len32(t.detection),
                })
                .collect(),
            keep: o.kept().to_vec(),
            tau: o.tau(),
            lambda: o.lambda().to_vec(),
            tracklet_ids: o.tracklet_ids().to_vec(),
            affinity: o.affinity().to_vec(),
            matches: o.matches().iter().map(|&(id, j)| (id, len32(j))).collect(),
        }
    }
}

/// A decoded record.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    /// The format version the file was written in.
    pub version: u32,
    pub settings: RunSettings,
    pub frames: Vec<(RecordedFrame, OutputFrame)>,
    /// SHA-256 of all encoded outputs, as stored in the file.
    pub outputs_sha256: [u8; 32],
}

impl Record {
    /// Whether the header and every frame were checked against their own
    /// SHA-256 (version 3 on). Without them a damaged input or config can
    /// only show up as a divergence on replay.
    pub fn is_checksummed(&self) -> bool {
        self.version >= FIRST_CHECKSUMMED_VERSION
    }
}

/// Why a record could not be read.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("corrupted record at byte offset {offset}{}: {problem}", frame_note(*.frame))]
pub struct RecordError {
    /// Byte offset in the file where reading failed.
    pub offset: usize,
    /// The frame being read, if any.
    pub frame: Option<usize>,
    pub problem: String,
}

fn frame_note(frame: Option<usize>) -> String {
    frame.map(|f| format!(" (frame {f})")).unwrap_or_default()
}

/// Saturates at `u32::MAX`; the writer refuses anything that large.
fn len32(v: usize) -> u32 {
    u32::try_from(v).unwrap_or(u32::MAX)
}
