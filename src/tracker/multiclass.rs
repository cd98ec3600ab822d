//! One tracker per class over one detection stream, as AB3DMOT runs KITTI:
//! each frame's detections are routed by class to that class's tracker
//! (each with its own weights), in file order; detections of a class with
//! no tracker are ignored. Ids are per class (each tracker counts from 1).

use std::sync::Arc;

use super::{Detection, Frame, FrameOutput, Tracker};
use crate::engine::model::Model;
use crate::error::{Error, Result};
use crate::sensor::ObjectClass;

/// The latest outputs of one class's tracker, with detection indices
/// mapped back to the whole stream.
#[derive(Debug)]
pub struct ClassFrameOutput<'a> {
    pub class: ObjectClass,
    /// The class tracker's outputs; its detection indices count only this
    /// class's detections (see `stream_index`).
    pub output: &'a FrameOutput,
    /// `stream_index[k]` is the index in the whole frame of the class's
    /// k-th detection.
    pub stream_index: &'a [usize],
}

struct Lane {
    tracker: Tracker,
    detections: Vec<Detection>,
    stream_index: Vec<usize>,
}

/// Per-class trackers driven together.
pub struct MultiClassTracker {
    lanes: Vec<Lane>,
}

impl MultiClassTracker {
    /// One tracker per model, each following its model's class (two
    /// models of one class are an error).
    pub fn new(models: impl IntoIterator<Item = Arc<Model>>) -> Result<Self> {
        let mut lanes: Vec<Lane> = Vec::new();
        for model in models {
            let tracker = Tracker::new(model)?;
            Self::add_lane(&mut lanes, tracker)?;
        }
        Ok(MultiClassTracker { lanes })
    }

    /// One tracker per weights file (each with the file's default
    /// settings).
    pub fn load<P: AsRef<std::path::Path>>(paths: impl IntoIterator<Item = P>) -> Result<Self> {
        let mut models = Vec::new();
        for path in paths {
            models.push(Arc::new(Model::load(path)?));
        }
        Self::new(models)
    }

    /// From trackers configured by the caller.
    pub fn from_trackers(trackers: impl IntoIterator<Item = Tracker>) -> Result<Self> {
        let mut lanes = Vec::new();
        for tracker in trackers {
            Self::add_lane(&mut lanes, tracker)?;
        }
        Ok(MultiClassTracker { lanes })
    }

    fn add_lane(lanes: &mut Vec<Lane>, tracker: Tracker) -> Result<()> {
        if lanes.iter().any(|l| l.tracker.class() == tracker.class()) {
            return Err(Error::input(
                "models",
                format!("two trackers for class {}", tracker.class().kitti_name()),
            ));
        }
        lanes.push(Lane {
            tracker,
            detections: Vec::new(),
            stream_index: Vec::new(),
        });
        lanes.sort_by_key(|l| l.tracker.class());
        Ok(())
    }

    pub fn classes(&self) -> impl Iterator<Item = ObjectClass> + '_ {
        self.lanes.iter().map(|l| l.tracker.class())
    }

    pub fn tracker(&self, class: ObjectClass) -> Option<&Tracker> {
        self.lanes
            .iter()
            .find(|l| l.tracker.class() == class)
            .map(|l| &l.tracker)
    }

    /// Starts a new sequence in every tracker.
    pub fn reset(&mut self) {
        for lane in &mut self.lanes {
            lane.tracker.reset();
        }
    }

    /// Routes the frame's detections by class and steps every tracker
    /// (also those that got no detection). Stops at the first error; the
    /// trackers stepped before it keep their new state.
    pub fn step(&mut self, frame: &Frame) -> Result<()> {
        for lane in &mut self.lanes {
            let class = lane.tracker.class();
            lane.detections.clear();
            lane.stream_index.clear();
            for (j, d) in frame.detections.iter().enumerate() {
                if d.class == class {
                    lane.detections.push(*d);
                    lane.stream_index.push(j);
                }
            }
            let sub = Frame {
                detections: &lane.detections,
                ..*frame
            };
            lane.tracker.step(&sub)?;
        }
        Ok(())
    }

    /// The latest outputs, one per class (in class order).
    pub fn outputs(&self) -> impl Iterator<Item = ClassFrameOutput<'_>> + '_ {
        self.lanes.iter().map(|l| ClassFrameOutput {
            class: l.tracker.class(),
            output: l.tracker.output(),
            stream_index: &l.stream_index,
        })
    }
}
