//! PointRCNN detection files (`detections/pointrcnn/<Class>/NNNN.txt`,
//! 15 comma-separated fields a line).

use super::*;

/// One PointRCNN detection (AB3DMOT detection kit format).
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub frame: u32,
    pub class: ObjectClass,
    /// The detector's 2D box `[x1, y1, x2, y2]` in pixels.
    pub bbox2d: [f64; 4],
    /// Raw (unbounded) detector confidence.
    pub score: f64,
    pub box3d: Box3d,
    /// Observation angle.
    pub alpha: f64,
    /// 1-based line in the file it was read from.
    pub line: usize,
}

impl FrameRecord for Detection {
    fn frame(&self) -> u32 {
        self.frame
    }
    fn line(&self) -> usize {
        self.line
    }
}

/// Reads a PointRCNN detection file: one detection a line, 15 comma-separated
/// fields `frame, type, x1, y1, x2, y2, score, h, w, l, x, y, z, rot_y, alpha`.
pub fn read_detections(path: &Path) -> Result<Vec<Detection>, KittiError> {
    parse_detections(&read_text(path)?, path)
}

/// Parses the text of a detection file; `path` is used in error messages only.
pub fn parse_detections(text: &str, path: &Path) -> Result<Vec<Detection>, KittiError> {
    let mut out = Vec::new();
    for (line, content) in content_lines(text) {
        let fields: Vec<&str> = content.split(',').map(str::trim).collect();
        if fields.len() != 15 {
            return Err(KittiError::FieldCount {
                path: path.to_path_buf(),
                line,
                expected: "15 comma-separated",
                found: fields.len(),
            });
        }
        let f = Fields { path, line, fields };
        let frame = f.frame(0)?;
        let code = f.int(1, "type")?;
        let class =
            ObjectClass::from_detection_code(code).ok_or_else(|| KittiError::InvalidValue {
                path: path.to_path_buf(),
                line,
                field: 2,
                name: "type",
                message: format!("type code {code} is not 1 (Pedestrian), 2 (Car) or 3 (Cyclist)"),
            })?;
        let bbox2d = f.bbox2d(2)?;
        let score = f.f64(6, "score")?;
        let box3d = f.box3d(7)?;
        // What the trackers would refuse, refused here where the file and
        // line are known (labels may carry DontCare's -1 sizes; detections
        // may not).
        for (field, name, value) in [(8, "h", box3d.h), (9, "w", box3d.w), (10, "l", box3d.l)] {
            if value < 0.0 {
                return Err(KittiError::InvalidValue {
                    path: path.to_path_buf(),
                    line,
                    field,
                    name,
                    message: format!("negative box size {value}"),
                });
            }
        }
        let as_f32 = [
            box3d.x, box3d.y, box3d.z, box3d.l, box3d.w, box3d.h, box3d.ry, score,
        ];
        if as_f32.iter().any(|v| !(*v as f32).is_finite()) {
            return Err(KittiError::InvalidValue {
                path: path.to_path_buf(),
                line,
                field: 7,
                name: "score/box",
                message: "a value overflows f32".to_string(),
            });
        }
        let alpha = f.f64(14, "alpha")?;
        out.push(Detection {
            frame,
            class,
            bbox2d,
            score,
            box3d,
            alpha,
            line,
        });
    }
    Ok(out)
}

/// A detection line enters a record as the tracker received it.
impl From<&Detection> for crate::io::record::RecordedDetection {
    fn from(d: &Detection) -> Self {
        crate::io::record::RecordedDetection {
            box3d: d.box3d,
            score: d.score,
            bbox2d: Some(d.bbox2d),
        }
    }
}

impl Detection {
    /// The detection as the tracker takes it (the library's one detection
    /// type), with the detector's 2D box kept for reporting.
    pub fn to_tracker(&self) -> crate::tracker::Detection {
        crate::tracker::Detection {
            box3d: self.box3d,
            score: self.score,
            class: self.class,
            bbox2d: Some(self.bbox2d),
        }
    }
}
