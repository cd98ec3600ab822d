//! KITTI tracking I/O: everything that reads or writes the files of the KITTI
//! multi-object tracking benchmark and of the AB3DMOT detection kit.
//!
//! This module owns:
//! - PointRCNN detection files (`detections/pointrcnn/<Class>/NNNN.txt`,
//!   15 comma-separated fields a line) -> [`Detection`];
//! - tracking labels and tracking results (`label_02` format, 17
//!   space-separated fields, results with an 18th score field) -> [`Label`];
//! - calibration files (`P2`, `R0_rect`, `Tr_velo_to_cam`) -> [`Calib`];
//! - velodyne scans (`.bin`, float32 little endian x, y, z, r) -> [`PointCloud`];
//! - PNG images, converted to RGB8 -> [`RgbImage`];
//! - seqmap files (`NNNN empty 000000 <frames>`) -> [`SeqmapEntry`];
//! - grouping of detections / labels by frame ([`group_by_frame`]);
//! - the tracking results writer ([`write_results`], [`push_result_line`]);
//! - the 3D-MOT evaluation ([`eval`]) and the demo's synthetic scene ([`scene`]);
//! - trackers run over a data directory, one results file a sequence
//!   ([`runner`]: what `autoselect track` does).
//!
//! Every reader is total: malformed input gives a [`KittiError`] that names
//! the file, the 1-based line and, where it applies, the field; nothing here
//! panics on any input.

use std::fmt::Write as _;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::pipeline::geometry::Box3d;
use crate::sensor::{Calib, ObjectClass, PointCloud, RgbImage};

/// Errors of the KITTI readers and the results writer. Each names the file
/// and, for text formats, the 1-based line (and field, where one is at fault).
#[derive(Debug, Error)]
pub enum KittiError {
    /// The file could not be opened, read or written.
    #[error("{}: {action}: {source}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// A line has the wrong number of fields.
    #[error("{}:{line}: expected {expected} fields, found {found}", path.display())]
    FieldCount {
        path: PathBuf,
        line: usize,
        expected: &'static str,
        found: usize,
    },
    /// A field does not parse as the type it must have.
    #[error("{}:{line}: field {field} ({name}): cannot parse {value:?} as {kind}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        field: usize,
        name: &'static str,
        value: String,
        kind: &'static str,
    },
    /// A field parses but its value is not allowed.
    #[error("{}:{line}: field {field} ({name}): {message}", path.display())]
    InvalidValue {
        path: PathBuf,
        line: usize,
        field: usize,
        name: &'static str,
        message: String,
    },
    /// A record's frame index lies outside the frames of its sequence.
    #[error("{}:{line}: frame {frame} is outside the sequence's {frame_count} frames (0..{frame_count})", path.display())]
    FrameOutOfRange {
        path: PathBuf,
        line: usize,
        frame: u32,
        frame_count: u32,
    },
    /// A seqmap without a single sequence (a run over it would report
    /// success having done nothing).
    #[error("{}: the seqmap names no sequence", path.display())]
    EmptySeqmap { path: PathBuf },
    /// A calibration file lacks a required matrix.
    #[error("{}: calibration key {key} is missing", path.display())]
    MissingCalibKey { path: PathBuf, key: &'static str },
    /// A velodyne scan whose byte length is not a multiple of 16.
    #[error("{}: velodyne scan has {len} bytes, not a multiple of 16 (4 x float32 a point)", path.display())]
    VelodyneLength { path: PathBuf, len: usize },
    /// A scan or image past the engine's limits (`docs/limits.md`).
    #[error("{}: {what} exceeds the limit of {limit}", path.display())]
    TooLarge {
        path: PathBuf,
        what: &'static str,
        limit: String,
    },
    /// The PNG decoder rejected the file.
    #[error("{}: PNG decoding failed: {message}", path.display())]
    Png { path: PathBuf, message: String },
    /// A writer input that cannot be written in the KITTI format.
    #[error("{}: cannot write record {index}: {message}", path.display())]
    InvalidRecord {
        path: PathBuf,
        index: usize,
        message: String,
    },
}

fn io_err(path: &Path, action: &'static str, source: std::io::Error) -> KittiError {
    KittiError::Io {
        path: path.to_path_buf(),
        action,
        source,
    }
}

fn read_text(path: &Path) -> Result<String, KittiError> {
    std::fs::read_to_string(path).map_err(|e| io_err(path, "cannot read", e))
}

/// Anything that belongs to one frame of a sequence and remembers the line it
/// was read from (for error messages).
pub trait FrameRecord {
    /// 0-based frame index.
    fn frame(&self) -> u32;
    /// 1-based line of the file the record was read from.
    fn line(&self) -> usize;
}

// ---------------------------------------------------------------------------
// Field parsing helpers
// ---------------------------------------------------------------------------

struct Fields<'a> {
    path: &'a Path,
    line: usize,
    fields: Vec<&'a str>,
}

impl<'a> Fields<'a> {
    /// `[x1, y1, x2, y2]` from four consecutive fields.
    fn bbox2d(&self, first: usize) -> Result<[f64; 4], KittiError> {
        Ok([
            self.f64(first, "x1")?,
            self.f64(first + 1, "y1")?,
            self.f64(first + 2, "x2")?,
            self.f64(first + 3, "y2")?,
        ])
    }

    /// A 3D box from the seven consecutive fields `h w l x y z rot_y`
    /// (the order of both KITTI detections and labels).
    fn box3d(&self, first: usize) -> Result<Box3d, KittiError> {
        Ok(Box3d {
            h: self.f64(first, "h")?,
            w: self.f64(first + 1, "w")?,
            l: self.f64(first + 2, "l")?,
            x: self.f64(first + 3, "x")?,
            y: self.f64(first + 4, "y")?,
            z: self.f64(first + 5, "z")?,
            ry: self.f64(first + 6, "rot_y")?,
        })
    }

    fn f64(&self, idx: usize, name: &'static str) -> Result<f64, KittiError> {
        let raw = self.fields[idx];
        if let Some(v) = short_decimal(raw) {
            return Ok(v);
        }
        match raw.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(KittiError::InvalidValue {
                path: self.path.to_path_buf(),
                line: self.line,
                field: idx + 1,
                name,
                message: format!("{raw:?} is not a finite number"),
            }),
            Err(_) => Err(self.parse_err(idx, name, "a number")),
        }
    }

    /// An integer written as an integer or as an integral float (`3`, `3.0`),
    /// as the devkit's `int(float(x))` accepts.
    fn int(&self, idx: usize, name: &'static str) -> Result<i64, KittiError> {
        let raw = self.fields[idx];
        if let Ok(v) = raw.parse::<i64>() {
            return Ok(v);
        }
        match raw.parse::<f64>() {
            Ok(v) if v.is_finite() && v.fract() == 0.0 && v.abs() < 9.0e15 => Ok(v as i64),
            _ => Err(self.parse_err(idx, name, "an integer")),
        }
    }

    fn frame(&self, idx: usize) -> Result<u32, KittiError> {
        let v = self.int(idx, "frame")?;
        u32::try_from(v).map_err(|_| KittiError::InvalidValue {
            path: self.path.to_path_buf(),
            line: self.line,
            field: idx + 1,
            name: "frame",
            message: format!("frame index {v} must be a non-negative integer below 2^32"),
        })
    }

    fn parse_err(&self, idx: usize, name: &'static str, kind: &'static str) -> KittiError {
        KittiError::Parse {
            path: self.path.to_path_buf(),
            line: self.line,
            field: idx + 1,
            name,
            value: self.fields[idx].to_string(),
            kind,
        }
    }
}

/// A plain decimal (`[-+]digits[.digits]`, no exponent) of at most 15
/// significant digits, read as `str::parse` reads it: its digits are an
/// integer below 2^53 and a power of ten up to 10^22 is exact in f64, so
/// one division is the correctly rounded value (Clinger's fast path, the
/// one `str::parse` takes for these). `None` for anything else, which the
/// caller parses in full. Detection files are all such numbers, and
/// parsing them was most of the time spent reading a sequence.
fn short_decimal(raw: &str) -> Option<f64> {
    const POWERS: [f64; 16] = [
        1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15,
    ];
    let bytes = raw.as_bytes();
    let (negative, digits) = match bytes.first()? {
        b'-' => (true, &bytes[1..]),
        b'+' => (false, &bytes[1..]),
        _ => (false, bytes),
    };
    let (mut mantissa, mut count, mut decimals, mut point) = (0u64, 0usize, 0usize, false);
    for &b in digits {
        match b {
            b'0'..=b'9' => {
                mantissa = mantissa * 10 + u64::from(b - b'0');
                count += 1;
                decimals += usize::from(point);
            }
            b'.' if !point => point = true,
            _ => return None,
        }
        if count > 15 {
            return None;
        }
    }
    if count == 0 {
        return None;
    }
    let magnitude = mantissa as f64 / POWERS[decimals];
    Some(if negative { -magnitude } else { magnitude })
}

/// Non-empty lines of a text file with their 1-based line numbers.
fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty())
}

mod calib;
mod detections;
pub mod eval;
mod labels;
mod partial;
mod results;
pub mod runner;
pub mod scene;
mod sensors;
mod seqmap;
#[cfg(test)]
mod tests;

pub use calib::*;
pub use detections::*;
pub use labels::*;
pub use partial::PartialFile;
pub use results::*;
pub use sensors::*;
pub use seqmap::*;
