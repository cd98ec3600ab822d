//! autoselect: a pure-CPU, framework-free inference engine for learned 3D
//! multi-object tracking.
//!
//! It runs the AutoSelect detection selector (Weng & Kitani) inside a
//! GNN3DMOT-style tracker. Weights trained in PyTorch are loaded from
//! safetensors files that follow the model contract (MODEL.md); every layer
//! runs as faer matrix kernels with rayon over objects, and outputs are
//! bit-identical at any thread count.
//!
//! The layers, each importing only those above it in this list:
//! - [`error`], [`config`], [`sensor`]: the error type; the tracker
//!   settings and their one validation; classes, calibration, images and
//!   scans as the sensors give them.
//! - [`engine`]: weights, kernels, layers, the model and its forward pass,
//!   AutoSelect, the GNN and the assignment.
//! - [`pipeline`]: geometry, 2D boxes and crops (MODEL.md section 7).
//! - [`tracker`]: the streaming tracker and the Kalman baseline with their
//!   shared AB3DMOT lifecycle.
//! - [`io`]: golden case files and run records.
//! - [`limits`]: every size bound and the one config check.
//! - [`session`]: the one driver every product surface runs the tracker
//!   through (CLI, C, Python, replay).
//! - `ffi` (feature `capi`): the C API (`include/autoselect.h`).
//! - `kitti` (feature `kitti`): KITTI file formats, the 3D-MOT evaluation
//!   and the synthetic demo scene.

pub mod config;
pub mod engine;
pub mod error;
#[cfg(feature = "capi")]
pub mod ffi;
pub mod io;
#[cfg(feature = "kitti")]
pub mod kitti;
pub mod limits;
pub mod pipeline;
pub mod sensor;
pub mod session;
pub mod tracker;

pub use config::{Config, ConfigOverrides, ReportScore, SelectionGates};
pub use engine::model::{Branch, Model, NetworkInputs, StageTimes, Version, Workspace};
pub use engine::selection::SelectionKind;
pub use error::{Error, Result};
pub use tracker::{Detection, Frame, FrameOutput, MultiClassTracker, Track, Tracker};
