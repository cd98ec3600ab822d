//! Seqmap files (`NNNN empty 000000 <frames>`).

use super::*;
use crate::limits;

/// One line of a seqmap: `NNNN empty <first frame> <frame count>`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SeqmapEntry {
    /// Sequence name as written (`0000`); also the base name of its files.
    pub name: String,
    /// Third field (`000000`).
    pub first_frame: u32,
    /// Fourth field: the number of frames of the sequence. The tracker steps
    /// frames `0..frame_count`.
    pub frame_count: u32,
}

impl SeqmapEntry {
    /// The number of frames the KITTI devkit's evaluator allots to this
    /// sequence: `fourth - third + 1` (so one more than [`Self::frame_count`]
    /// for the usual `000000` start). It only enters MODP and the false alarm
    /// rate, through the extra empty frame; kept for parity with the devkit.
    pub fn devkit_frames(&self) -> u32 {
        self.frame_count.saturating_sub(self.first_frame) + 1
    }
}

/// Reads a seqmap file.
pub fn read_seqmap(path: &Path) -> Result<Vec<SeqmapEntry>, KittiError> {
    parse_seqmap(&read_text(path)?, path)
}

/// Parses the text of a seqmap file; `path` is used in error messages.
pub fn parse_seqmap(text: &str, path: &Path) -> Result<Vec<SeqmapEntry>, KittiError> {
    let mut out = Vec::new();
    let mut lines = std::collections::HashMap::new();
    for (line, content) in content_lines(text) {
        let fields: Vec<&str> = content.split_whitespace().collect();
        if fields.len() != 4 {
            return Err(KittiError::FieldCount {
                path: path.to_path_buf(),
                line,
                expected: "4 space-separated (`NNNN empty 000000 <frames>`)",
                found: fields.len(),
            });
        }
        let name = fields[0];
        if name.is_empty() || !name.bytes().all(|b| b.is_ascii_digit()) {
            return Err(KittiError::InvalidValue {
                path: path.to_path_buf(),
                line,
                field: 1,
                name: "sequence",
                message: format!("sequence name {name:?} must be digits (e.g. 0000)"),
            });
        }
        let parse_u32 = |idx: usize, fname: &'static str| {
            fields[idx].parse::<u32>().map_err(|_| KittiError::Parse {
                path: path.to_path_buf(),
                line,
                field: idx + 1,
                name: fname,
                value: fields[idx].to_string(),
                kind: "a non-negative integer",
            })
        };
        let first_frame = parse_u32(2, "first frame")?;
        let frame_count = parse_u32(3, "frame count")?;
        let invalid = |field, name, message| KittiError::InvalidValue {
            path: path.to_path_buf(),
            line,
            field,
            name,
            message,
        };
        if frame_count > limits::MAX_FRAMES {
            return Err(invalid(
                4,
                "frame count",
                format!(
                    "{frame_count} exceeds the limit of {} frames",
                    limits::MAX_FRAMES
                ),
            ));
        }
        if let Some(earlier) = lines.get(name) {
            return Err(invalid(
                1,
                "sequence",
                format!("sequence {name} is already named on line {earlier}"),
            ));
        }
        if out.len() == limits::MAX_SEQUENCES {
            return Err(invalid(
                1,
                "sequence",
                format!("more than {} sequences", limits::MAX_SEQUENCES),
            ));
        }
        lines.insert(name, line);
        out.push(SeqmapEntry {
            name: name.to_string(),
            first_frame,
            frame_count,
        });
    }
    if out.is_empty() {
        return Err(KittiError::EmptySeqmap {
            path: path.to_path_buf(),
        });
    }
    Ok(out)
}
