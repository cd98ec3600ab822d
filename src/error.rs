//! The engine's error type: every failure of loading a model, reading a
//! golden case or running a frame, each naming the file, tensor, key or input
//! field at fault.

use std::path::PathBuf;

/// What went wrong, with the name of the thing at fault.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{origin}: not a valid safetensors file: {problem}")]
    Format { origin: String, problem: String },
    #[error("{origin}: tensor `{tensor}` has dtype {dtype}, expected {expected}")]
    Dtype {
        origin: String,
        tensor: String,
        dtype: String,
        expected: &'static str,
    },
    #[error("{origin}: missing tensor `{tensor}`")]
    MissingTensor { origin: String, tensor: String },
    #[error("{origin}: unexpected tensor `{tensor}` (not part of the model contract)")]
    UnexpectedTensor { origin: String, tensor: String },
    #[error("{origin}: tensor `{tensor}` has shape {found:?}, expected {expected}")]
    Shape {
        origin: String,
        tensor: String,
        found: Vec<usize>,
        expected: String,
    },
    #[error("{origin}: tensor `{tensor}` holds a non-finite value at flat index {index}")]
    NonFinite {
        origin: String,
        tensor: String,
        index: usize,
    },
    #[error("{origin}: metadata key `{key}`: {problem}")]
    Metadata {
        origin: String,
        key: String,
        problem: String,
    },
    #[error("input `{field}`: {problem}")]
    Input { field: String, problem: String },
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn input(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Input {
            field: field.into(),
            problem: problem.into(),
        }
    }
}

/// A setting refused by [`crate::config::Config::validate`], named as the
/// input field `config.<key>`.
impl From<crate::config::ConfigError> for Error {
    fn from(e: crate::config::ConfigError) -> Self {
        Error::input(format!("config.{}", e.key), e.problem)
    }
}
