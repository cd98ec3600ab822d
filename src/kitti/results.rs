//! The tracking results writer (KITTI tracking format with score).

use super::*;

/// One tracked object to write as a line of a KITTI tracking results file.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackResult {
    pub frame: u32,
    pub track_id: u64,
    pub class: ObjectClass,
    /// `[x1, y1, x2, y2]` in pixels.
    pub bbox2d: [f64; 4],
    pub box3d: Box3d,
    pub score: f64,
    /// Observation angle; `None` derives it from the box
    /// (`rot_y - atan2(x, z)`, wrapped to (-pi, pi]).
    pub alpha: Option<f64>,
}

/// Observation angle of a box: `rot_y - atan2(x, z)` wrapped to (-pi, pi].
pub fn observation_angle(b: &Box3d) -> f64 {
    let mut a = b.ry - b.x.atan2(b.z);
    let two_pi = 2.0 * std::f64::consts::PI;
    if a.is_finite() {
        a -= two_pi * ((a + std::f64::consts::PI) / two_pi).floor();
        if a <= -std::f64::consts::PI {
            a += two_pi;
        }
    }
    a
}

/// Appends one results line (no trailing newline) to `out`:
/// `frame id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rot_y score`.
/// Truncated and occluded are written as `-1 -1`, the devkit's "unset" values
/// for results (`writeLabels.m`; results must leave every field the benchmark
/// does not evaluate at its invalid default). Both writers build a whole
/// file's text, so no line needs a string of its own.
pub fn push_result_line(out: &mut String, r: &TrackResult) {
    let alpha = r.alpha.unwrap_or_else(|| observation_angle(&r.box3d));
    let _ = write!(
        out,
        "{} {} {} -1 -1 ",
        r.frame,
        r.track_id,
        r.class.kitti_name()
    );
    push_fixed6(out, alpha);
    for v in r.numeric_fields() {
        out.push(' ');
        push_fixed6(out, v);
    }
}

/// Appends `v` exactly as `format!("{v:.6}")` writes it: the exact binary
/// value rounded to six decimals, ties to even, with the sign of negative
/// values (also when they round to zero). Six fixed decimals are a scaled
/// integer, which integer arithmetic rounds exactly; the general
/// formatter took most of the time a motion-only run spent writing
/// results. Values of 1e12 and above (no KITTI field comes near) and
/// non-finite ones go through the general formatter.
pub fn push_fixed6(out: &mut String, v: f64) {
    const SCALE: u128 = 1_000_000;
    if !v.is_finite() || v.abs() >= 1e12 {
        let _ = write!(out, "{v:.6}");
        return;
    }
    let bits = v.to_bits();
    let biased = ((bits >> 52) & 0x7ff) as i32;
    let fraction = u128::from(bits & ((1u64 << 52) - 1));
    // v = mantissa * 2^exponent exactly.
    let (mantissa, exponent) = if biased == 0 {
        (fraction, -1074)
    } else {
        (fraction | (1 << 52), biased - 1075)
    };
    let scaled = mantissa * SCALE;
    let micros = if exponent >= 0 {
        // |v| < 1e12, so v * 1e6 < 2^60.
        scaled << exponent
    } else if exponent <= -127 {
        // scaled < 2^73: far below half a unit of the last place.
        0
    } else {
        let shift = -exponent as u32;
        let (quotient, remainder) = (scaled >> shift, scaled & ((1u128 << shift) - 1));
        let half = 1u128 << (shift - 1);
        let up = remainder > half || (remainder == half && quotient & 1 == 1);
        quotient + u128::from(up)
    };
    // Digits from the last, written into the tail of a buffer: the sign,
    // at most 12 integer digits (below 1e12), the point and six decimals.
    let mut text = [0u8; 24];
    let mut at = text.len();
    // At most 1e18 (1e12 and up went to the general formatter).
    let mut rest = micros as u64;
    for place in 0.. {
        if place == 6 {
            at -= 1;
            text[at] = b'.';
        }
        at -= 1;
        text[at] = b'0' + (rest % 10) as u8;
        rest /= 10;
        if rest == 0 && place >= 6 {
            break;
        }
    }
    if bits >> 63 == 1 {
        at -= 1;
        text[at] = b'-';
    }
    // ASCII digits, a point and a sign: always UTF-8.
    if let Ok(text) = std::str::from_utf8(&text[at..]) {
        out.push_str(text);
    }
}

impl TrackResult {
    /// The line's values after alpha, in file order: `x1 y1 x2 y2 h w l x
    /// y z rot_y score`.
    fn numeric_fields(&self) -> [f64; 12] {
        let (c, b) = (&self.bbox2d, &self.box3d);
        [
            c[0], c[1], c[2], c[3], b.h, b.w, b.l, b.x, b.y, b.z, b.ry, self.score,
        ]
    }
}

/// Writes one sequence's results to `dir/<sequence>.txt` (creating `dir`),
/// one line a record in the given order. The file is written as a
/// [`PartialFile`], so an interrupted run never leaves a half-written
/// results file. Non-finite values are refused.
pub fn write_results(
    dir: &Path,
    sequence: &str,
    records: &[TrackResult],
) -> Result<PathBuf, KittiError> {
    let path = dir.join(format!("{sequence}.txt"));
    let mut text = String::with_capacity(records.len() * 160);
    for (index, r) in records.iter().enumerate() {
        if r.numeric_fields().iter().any(|v| !v.is_finite())
            || r.alpha.is_some_and(|a| !a.is_finite())
        {
            return Err(KittiError::InvalidRecord {
                path,
                index,
                message: format!("non-finite value in frame {} track {}", r.frame, r.track_id),
            });
        }
        push_result_line(&mut text, r);
        text.push('\n');
    }
    let mut file = PartialFile::create(&path)?;
    file.write(text.as_bytes())?;
    file.finish()?;
    Ok(path)
}
