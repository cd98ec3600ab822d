//! Shared pieces of the `track`, `eval` and `sweep` subcommands: default
//! paths, the criterion and IoU arguments, and the JSON output of
//! evaluation reports.

use std::path::Path;

use autoselect::kitti::eval::{Criterion, EvalReport, SummaryValue};
use autoselect::kitti::PartialFile;
use autoselect::sensor::ObjectClass;

/// Default data directory (relative to the working directory, i.e. the
/// crate root when run from the repository).
pub const DEFAULT_DATA: &str = "../shared/data/kitti";

/// The subcommands' error type is the runner's: file-level errors carry
/// the file and line from the library.
pub use autoselect::kitti::runner::{DataLayout, RunError as CliError};

/// Parses a class name for clap (`car`, `Car`, ...).
pub fn parse_class(s: &str) -> Result<ObjectClass, String> {
    ObjectClass::parse(s).ok_or_else(|| format!("unknown class {s:?} (car, pedestrian, cyclist)"))
}

/// The criterion switch of `eval` and `sweep`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CriterionArg {
    /// 3D IoU of the boxes (the 3D-MOT protocol).
    #[value(name = "3d")]
    Iou3d,
    /// IoU of the image boxes (2D MOT).
    #[value(name = "2d")]
    Iou2d,
}

impl CriterionArg {
    pub fn criterion(self) -> Criterion {
        match self {
            CriterionArg::Iou3d => Criterion::Iou3d,
            CriterionArg::Iou2d => Criterion::Iou2d,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            CriterionArg::Iou3d => "3D IoU",
            CriterionArg::Iou2d => "2D IoU",
        }
    }
}

/// Validates IoU thresholds given on the command line.
pub fn check_ious(ious: &[f64]) -> Result<(), CliError> {
    if ious.is_empty() {
        return Err(CliError::Usage(
            "at least one --iou threshold is needed".into(),
        ));
    }
    for &t in ious {
        if !(t > 0.0 && t <= 1.0) {
            return Err(CliError::Usage(format!(
                "--iou {t}: an overlap threshold must lie in (0, 1]"
            )));
        }
    }
    Ok(())
}

/// JSON object of one report: the keys and values of
/// [`EvalReport::summary`].
pub fn report_json(r: &EvalReport) -> serde_json::Value {
    let fields = r.summary().into_iter().map(|(key, value)| {
        let value = match value {
            SummaryValue::Fraction(v) => serde_json::json!(v),
            SummaryValue::Count(n) => serde_json::json!(n),
            SummaryValue::Name(name) => serde_json::json!(name),
        };
        (key.to_string(), value)
    });
    serde_json::Value::Object(fields.collect())
}

/// Writes a JSON value to a file (pretty, trailing newline), atomically.
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<(), CliError> {
    let mut text = serde_json::to_string_pretty(value).map_err(|e| CliError::Io {
        path: path.to_path_buf(),
        action: "cannot serialise JSON",
        source: std::io::Error::other(e),
    })?;
    text.push('\n');
    let mut file = PartialFile::create(path)?;
    file.write(text.as_bytes())?;
    Ok(file.finish()?)
}

/// Formats an IoU threshold as a JSON key / row label (`0.25`, `0.5`).
pub fn iou_key(t: f64) -> String {
    format!("{t}")
}
