//! Calibration files (`P2`, `R0_rect`, `Tr_velo_to_cam`).

use super::*;

/// Reads a calibration file. `P2`, `R0_rect` (alias `R_rect`) and
/// `Tr_velo_to_cam` (alias `Tr_velo_cam`) are required; other keys are
/// tolerated and ignored.
pub fn read_calib(path: &Path) -> Result<Calib, KittiError> {
    parse_calib(&read_text(path)?, path)
}

/// Parses the text of a calibration file; `path` is used in error messages.
pub fn parse_calib(text: &str, path: &Path) -> Result<Calib, KittiError> {
    let mut p2: Option<[[f64; 4]; 3]> = None;
    let mut r0: Option<[[f64; 3]; 3]> = None;
    let mut tr: Option<[[f64; 4]; 3]> = None;
    let mut seen = std::collections::HashMap::new();
    for (line, content) in content_lines(text) {
        let Some((key, rest)) = content.split_once(':').or_else(|| content.split_once(' ')) else {
            return Err(KittiError::InvalidValue {
                path: path.to_path_buf(),
                line,
                field: 1,
                name: "key",
                message: format!("expected `KEY: values`, found {content:?}"),
            });
        };
        let key = key.trim();
        let (name, expected): (&'static str, usize) = match key {
            "P2" => ("P2", 12),
            "R0_rect" | "R_rect" => ("R0_rect", 9),
            "Tr_velo_to_cam" | "Tr_velo_cam" => ("Tr_velo_to_cam", 12),
            _ => continue,
        };
        if let Some(first) = seen.insert(name, line) {
            return Err(KittiError::InvalidValue {
                path: path.to_path_buf(),
                line,
                field: 1,
                name: "key",
                message: format!("{name} is given twice (first on line {first})"),
            });
        }
        let values: Vec<&str> = rest.split_whitespace().collect();
        if values.len() != expected {
            return Err(KittiError::FieldCount {
                path: path.to_path_buf(),
                line,
                expected: match expected {
                    9 => "9 (3x3 matrix) value",
                    _ => "12 (3x4 matrix) value",
                },
                found: values.len(),
            });
        }
        let mut nums = Vec::with_capacity(expected);
        for (i, v) in values.iter().enumerate() {
            match v.parse::<f64>() {
                Ok(x) if x.is_finite() => nums.push(x),
                _ => {
                    return Err(KittiError::Parse {
                        path: path.to_path_buf(),
                        line,
                        field: i + 1,
                        name,
                        value: v.to_string(),
                        kind: "a finite number",
                    })
                }
            }
        }
        match name {
            "P2" => {
                let m = to_3x4(&nums);
                if left_determinant(&m) == 0.0 {
                    return Err(KittiError::InvalidValue {
                        path: path.to_path_buf(),
                        line,
                        field: 2,
                        name: "P2",
                        message: "the projection is degenerate (its left 3x3 block is singular)"
                            .to_string(),
                    });
                }
                p2 = Some(m);
            }
            "R0_rect" => {
                let mut m = [[0.0; 3]; 3];
                for (i, v) in nums.iter().enumerate() {
                    m[i / 3][i % 3] = *v;
                }
                r0 = Some(m);
            }
            _ => tr = Some(to_3x4(&nums)),
        }
    }
    let missing = |key| KittiError::MissingCalibKey {
        path: path.to_path_buf(),
        key,
    };
    Ok(Calib {
        p2: p2.ok_or_else(|| missing("P2"))?,
        r0_rect: r0.ok_or_else(|| missing("R0_rect"))?,
        tr_velo_to_cam: tr.ok_or_else(|| missing("Tr_velo_to_cam"))?,
    })
}

fn to_3x4(nums: &[f64]) -> [[f64; 4]; 3] {
    let mut m = [[0.0; 4]; 3];
    for (i, v) in nums.iter().enumerate().take(12) {
        m[i / 4][i % 4] = *v;
    }
    m
}

/// The determinant of the left 3x3 block of a 3x4 projection `K [R | t]`:
/// zero when the matrix cannot project (an all-zero P2, for one).
fn left_determinant(m: &[[f64; 4]; 3]) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}
