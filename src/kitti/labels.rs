//! Tracking labels and tracking results (`label_02`: 17 space-separated
//! fields, results with an 18th score field), grouped by frame.

use super::*;

/// One line of a KITTI tracking label or results file.
#[derive(Clone, Debug, PartialEq)]
pub struct Label {
    pub frame: u32,
    /// Track id; -1 for `DontCare` regions.
    pub track_id: i64,
    /// The type word exactly as written (`Car`, `Van`, `DontCare`, ...).
    pub kind: String,
    /// Truncation level (0, 1, 2; -1 when unset).
    pub truncated: i64,
    /// Occlusion level (0..3; -1 when unset).
    pub occluded: i64,
    pub alpha: f64,
    /// `[x1, y1, x2, y2]` in pixels.
    pub bbox2d: [f64; 4],
    pub box3d: Box3d,
    /// The 18th field of results files; `None` in 17-field lines.
    pub score: Option<f64>,
    /// 1-based line in the file it was read from.
    pub line: usize,
}

impl Label {
    /// Whether this is a `DontCare` region.
    pub fn is_dontcare(&self) -> bool {
        self.kind.eq_ignore_ascii_case("dontcare")
    }
}

impl FrameRecord for Label {
    fn frame(&self) -> u32 {
        self.frame
    }
    fn line(&self) -> usize {
        self.line
    }
}

/// Reads a ground-truth label file (`label_02`, exactly 17 fields a line).
pub fn read_labels(path: &Path) -> Result<Vec<Label>, KittiError> {
    parse_label_lines(&read_text(path)?, path, false)
}

/// Reads a tracking results file (17 fields, or 18 with the score).
pub fn read_results(path: &Path) -> Result<Vec<Label>, KittiError> {
    parse_label_lines(&read_text(path)?, path, true)
}

/// Parses label (`allow_score = false`: 17 fields) or results
/// (`allow_score = true`: 17 or 18 fields) text; `path` names the source in
/// error messages.
pub fn parse_label_lines(
    text: &str,
    path: &Path,
    allow_score: bool,
) -> Result<Vec<Label>, KittiError> {
    let mut out = Vec::new();
    for (line, content) in content_lines(text) {
        let fields: Vec<&str> = content.split_whitespace().collect();
        let ok = fields.len() == 17 || (allow_score && fields.len() == 18);
        if !ok {
            return Err(KittiError::FieldCount {
                path: path.to_path_buf(),
                line,
                expected: if allow_score {
                    "17 or 18 space-separated"
                } else {
                    "17 space-separated"
                },
                found: fields.len(),
            });
        }
        let f = Fields { path, line, fields };
        let frame = f.frame(0)?;
        let track_id = f.int(1, "track_id")?;
        let kind = f.fields[2].to_string();
        let truncated = f.int(3, "truncated")?;
        let occluded = f.int(4, "occluded")?;
        let alpha = f.f64(5, "alpha")?;
        let bbox2d = f.bbox2d(6)?;
        let box3d = f.box3d(10)?;
        let score = if f.fields.len() == 18 {
            Some(f.f64(17, "score")?)
        } else {
            None
        };
        out.push(Label {
            frame,
            track_id,
            kind,
            truncated,
            occluded,
            alpha,
            bbox2d,
            box3d,
            score,
            line,
        });
    }
    Ok(out)
}

/// Groups records by frame into `frame_count` lists, keeping file order within
/// a frame. A record whose frame is `>= frame_count` is an error naming `path`
/// and its line.
pub fn group_by_frame<T: FrameRecord>(
    records: Vec<T>,
    frame_count: u32,
    path: &Path,
) -> Result<Vec<Vec<T>>, KittiError> {
    let mut frames: Vec<Vec<T>> = (0..frame_count).map(|_| Vec::new()).collect();
    for r in records {
        let frame = r.frame();
        match frames.get_mut(frame as usize) {
            Some(slot) => slot.push(r),
            None => {
                return Err(KittiError::FrameOutOfRange {
                    path: path.to_path_buf(),
                    line: r.line(),
                    frame,
                    frame_count,
                })
            }
        }
    }
    Ok(frames)
}
