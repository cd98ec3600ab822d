//! The per-frame tracker interface of a KITTI run ([`FrameTracker`]) and
//! its two implementations, chosen by [`TrackerKind`] and built from
//! [`TrackerOptions`] (the CLI's tracker flags): the learned tracker through
//! the library's [`Session`], and the Kalman baseline.

use std::path::{Path, PathBuf};

use thiserror::Error;

use super::{DataLayout, RunError};
use crate::config::{ConfigOverrides, ReportScore, SelectionGates};
use crate::engine::model::Branch;
use crate::engine::selection::SelectionKind;
use crate::kitti::{self, Detection, KittiError, TrackResult};
use crate::sensor::{Calib, Image, ObjectClass, RgbImage};
use crate::session::{Session, Weights};
use crate::tracker::kalman::{KalmanConfig, KalmanError, KalmanTracker, ReportedBox};

/// Everything a tracker may use in one frame.
pub struct SequenceFrame<'a> {
    pub sequence: &'a str,
    pub frame: u32,
    /// The frame's detections of the tracked class, in file order.
    pub detections: &'a [Detection],
    pub calib: &'a Calib,
    /// Where optional per-frame data (velodyne scans, images) live, for
    /// trackers with point or image branches.
    pub data: &'a DataLayout,
}

/// Why one frame of a [`FrameTracker`] failed.
#[derive(Debug, Error)]
pub enum StepError {
    /// A per-frame file (image, LiDAR scan) is unreadable or malformed.
    #[error(transparent)]
    Kitti(#[from] KittiError),
    #[error(transparent)]
    Engine(#[from] crate::error::Error),
    #[error(transparent)]
    Kalman(#[from] KalmanError),
}

/// A sequence's frame loop, run by [`FrameTracker::run_sequence`].
pub type SequenceWork<'a> = dyn FnMut(&mut dyn FrameTracker) -> Result<(), RunError> + Send + 'a;

/// A tracker of one class in one sequence.
pub trait FrameTracker: Send {
    /// Advances one frame; returns the objects reported in it.
    fn step(&mut self, input: &SequenceFrame<'_>) -> Result<Vec<TrackResult>, StepError>;

    /// Runs `work`, the loop over a whole sequence's frames, where this
    /// tracker's steps are cheapest: the learned tracker enters its thread
    /// pool once for the sequence instead of handing every frame to it.
    fn run_sequence(&mut self, work: &mut SequenceWork<'_>) -> Result<(), RunError>;

    /// The latest frame's detection selection, one row a detection in file
    /// order: `(score, kept, tau or lambda)`; `None` for trackers without
    /// a learned selection.
    fn selection(&self) -> Option<Vec<(f64, bool, Option<f32>)>> {
        None
    }

    /// Records every following step to `path` (`autoselect replay`);
    /// trackers that cannot be recorded refuse.
    fn record_to(&mut self, _path: &Path) -> Result<(), RunError> {
        Err(RunError::Usage(
            "--record: this tracker cannot be recorded (only the learned one can)".to_string(),
        ))
    }

    /// Completes the record started by [`FrameTracker::record_to`].
    fn finish_recording(&mut self) -> Result<(), RunError> {
        Ok(())
    }
}

/// The trackers selectable with `--tracker`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum TrackerKind {
    /// AB3DMOT-style 3D Kalman filter baseline.
    Kalman,
    /// The learned AutoSelect + GNN tracker (needs weights).
    Autoselect,
}

/// Run-time overrides of the tracker settings (for the learned tracker the
/// defaults come from the weights' metadata, MODEL.md section 6).
#[derive(Clone, Debug, Default)]
#[cfg_attr(feature = "cli", derive(clap::Args))]
pub struct TrackerFlags {
    /// Frames before a new track is reported (both trackers).
    #[cfg_attr(feature = "cli", arg(long))]
    pub min_hits: Option<u32>,
    /// Missed frames before a track is deleted (both trackers).
    #[cfg_attr(feature = "cli", arg(long))]
    pub max_age: Option<u32>,
    /// autoselect: boxes a tracklet keeps (H).
    #[cfg_attr(feature = "cli", arg(long))]
    pub history: Option<usize>,
    /// autoselect: keep a detection when lambda exceeds this (instance selection).
    #[cfg_attr(feature = "cli", arg(long))]
    pub lambda_threshold: Option<f32>,
    /// autoselect: bird's-eye-view gate of GNN edges, metres.
    #[cfg_attr(feature = "cli", arg(long))]
    pub edge_gate_m: Option<f32>,
    /// autoselect: accept a match when its affinity reaches this.
    #[cfg_attr(feature = "cli", arg(long))]
    pub affinity_threshold: Option<f32>,
    /// Worker threads (0: rayon's global pool, one per core). With more
    /// than one, a seqmap's sequences are tracked at once on a pool they
    /// share; a single learned tracker (`demo`, Python's `Tracker`) gets a
    /// pool of its own. Outputs do not depend on it.
    #[cfg_attr(feature = "cli", arg(long, default_value_t = 0))]
    pub threads: usize,
    /// autoselect (contract v2): what the selection gates, every use of a
    /// detection (`all`) or only the start of a track (`births`).
    #[cfg_attr(feature = "cli", arg(long, value_parser = SelectionGates::NAMES))]
    pub selection_gates: Option<String>,
    /// autoselect (contract v2): the score reported with a track, the
    /// detector's (`detection`) or the learned lambda (`lambda`, instance
    /// selection only).
    #[cfg_attr(feature = "cli", arg(long, value_parser = ReportScore::NAMES))]
    pub report_score: Option<String>,
    /// kalman: report each track's filtered box (AB3DMOT) or the raw
    /// detection box it was matched with this frame (as the learned
    /// tracker does, which has only raw boxes) [default: filtered].
    #[cfg_attr(feature = "cli", arg(long, value_enum))]
    pub report: Option<ReportArg>,
}

/// The reported 3D boxes of `--report`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum ReportArg {
    Raw,
    Filtered,
}

/// Tracker settings from the command line.
#[derive(Clone, Debug, Default)]
pub struct TrackerOptions {
    /// Detections scoring below this are dropped before tracking.
    pub score_threshold: Option<f32>,
    /// Weights file, for learned trackers.
    pub weights: Option<PathBuf>,
    pub flags: TrackerFlags,
}

impl TrackerOptions {
    /// The settings these options change, as the library takes them; a
    /// setting spelled as a word must be one of its names.
    pub fn overrides(&self) -> Result<ConfigOverrides, RunError> {
        let f = &self.flags;
        Ok(ConfigOverrides {
            history: f.history,
            lambda_threshold: f.lambda_threshold,
            score_threshold: self.score_threshold.map(Some),
            edge_gate_m: f.edge_gate_m.map(Some),
            affinity_threshold: f.affinity_threshold,
            min_hits: f.min_hits,
            max_age: f.max_age,
            crop_size: None,
            num_points: None,
            selection_gates: spelled(
                "--selection-gates",
                f.selection_gates.as_deref(),
                SelectionGates::parse,
                &SelectionGates::NAMES,
            )?,
            report_score: spelled(
                "--report-score",
                f.report_score.as_deref(),
                ReportScore::parse,
                &ReportScore::NAMES,
            )?,
        })
    }
}

/// The setting named `name`, if any; an unknown name is refused with the
/// known ones (the CLI's parser admits only those, other callers may not).
fn spelled<T>(
    flag: &str,
    name: Option<&str>,
    parse: fn(&str) -> Option<T>,
    names: &[&str],
) -> Result<Option<T>, RunError> {
    name.map(|name| {
        parse(name).ok_or_else(|| {
            RunError::Usage(format!(
                "{flag} {name:?}: expected one of {}",
                names.join(", ")
            ))
        })
    })
    .transpose()
}

/// The selection of the shipped model a learned tracker of `class` uses
/// without `--weights` (held-out numbers in weights/README.md):
///
/// - Car: instance (lambda reported as the track score), the shipped model
///   that beats the Kalman baseline on the held-out sequences of both folds.
/// - Pedestrian, Cyclist: none. None of the learned files beats Kalman
///   overall (they tie its sAMOTA at IoU 0.25 on fold 1 and fall far below
///   it for Pedestrian on fold 2: for these classes Kalman remains the
///   better tracker). Among the three, `none` has the best MOTA over all
///   tracks (no score threshold, what a run without the evaluator's oracle
///   threshold reports) at IoU 0.25 on both folds' held-out sequences, no
///   id switches, and sAMOTA at IoU 0.25 / 0.5 at most 0.09 point below the
///   best learned file's (default evaluator; at IoU 0.7 on fold 1
///   Pedestrian 6.57 against the instance file's 7.92). The instance file,
///   Car's choice, has the worst MOTA over all tracks of the three at
///   every IoU on both folds, and 402 id switches on fold 2 Pedestrian.
pub fn default_selection(class: ObjectClass) -> SelectionKind {
    match class {
        ObjectClass::Car => SelectionKind::Instance,
        ObjectClass::Pedestrian | ObjectClass::Cyclist => SelectionKind::None,
    }
}

/// The weights a learned tracker of `class` uses without `--weights`:
/// `weights/<class>_<selection>.safetensors` (lower case; the selection of
/// [`default_selection`]: `car_instance`, `pedestrian_none`,
/// `cyclist_none`), when that file exists.
pub fn default_weights(class: ObjectClass) -> PathBuf {
    PathBuf::from("weights").join(format!(
        "{}_{}.safetensors",
        class.kitti_name().to_ascii_lowercase(),
        default_selection(class).name()
    ))
}

impl TrackerKind {
    pub fn name(self) -> &'static str {
        match self {
            TrackerKind::Kalman => "kalman",
            TrackerKind::Autoselect => "autoselect",
        }
    }

    /// The tracker named `name` ([`TrackerKind::name`]).
    pub fn parse(name: &str) -> Option<TrackerKind> {
        [TrackerKind::Kalman, TrackerKind::Autoselect]
            .into_iter()
            .find(|k| k.name() == name)
    }

    /// A fresh tracker for one sequence.
    pub fn build(
        self,
        class: ObjectClass,
        options: &TrackerOptions,
    ) -> Result<Box<dyn FrameTracker>, RunError> {
        match self {
            TrackerKind::Kalman => {
                if let Some(w) = &options.weights {
                    return Err(RunError::Usage(format!(
                        "--weights {}: the kalman tracker has no weights",
                        w.display()
                    )));
                }
                let mut config = KalmanConfig::for_class(class.kitti_name())
                    .ok_or_else(|| {
                        RunError::Usage(format!("no Kalman settings for class {class}"))
                    })?
                    .with_overrides(&options.overrides()?)
                    .map_err(|e| RunError::Usage(format!("--tracker kalman: {e}")))?;
                if options.flags.report == Some(ReportArg::Raw) {
                    config.reported = ReportedBox::Raw;
                }
                Ok(Box::new(KalmanFrameTracker {
                    class,
                    tracker: KalmanTracker::new(config),
                }))
            }
            TrackerKind::Autoselect => {
                if options.flags.report == Some(ReportArg::Filtered) {
                    return Err(RunError::Usage(
                        "--report filtered: the autoselect tracker reports the detection boxes \
                         (it has no filter)"
                            .into(),
                    ));
                }
                let path = match &options.weights {
                    Some(w) => w.clone(),
                    None => {
                        let default = default_weights(class);
                        if !default.is_file() {
                            return Err(RunError::Usage(format!(
                                "--tracker autoselect needs --weights (no {} yet)",
                                default.display()
                            )));
                        }
                        default
                    }
                };
                Ok(Box::new(AutoselectFrameTracker::new(
                    &path, class, options,
                )?))
            }
        }
    }
}

/// The learned tracker behind the per-frame interface, stepped through the
/// library's one driver ([`Session`]): KITTI detections in, reports out;
/// reads the frame's image / velodyne scan when the model has an image /
/// point branch.
struct AutoselectFrameTracker {
    class: ObjectClass,
    session: Session,
    detections: Vec<crate::Detection>,
    image: Option<RgbImage>,
    scan: Vec<[f32; 4]>,
}

impl AutoselectFrameTracker {
    fn new(path: &Path, class: ObjectClass, options: &TrackerOptions) -> Result<Self, RunError> {
        let weights = Weights::read(path)?;
        if ObjectClass::parse(weights.model.class()) != Some(class) {
            return Err(RunError::Usage(format!(
                "--weights {}: the model tracks {}, not {class}",
                path.display(),
                weights.model.class()
            )));
        }
        // A manual score threshold only acts with selection `none` (frame
        // and instance selection ignore it, as the contract says).
        let config = weights
            .model
            .config()
            .with_overrides(&options.overrides()?)
            .map_err(crate::Error::from)?;
        Ok(AutoselectFrameTracker {
            class,
            session: Session::new(weights, config, options.flags.threads)?,
            detections: Vec::new(),
            image: None,
            scan: Vec::new(),
        })
    }
}

impl FrameTracker for AutoselectFrameTracker {
    fn run_sequence(&mut self, work: &mut SequenceWork<'_>) -> Result<(), RunError> {
        Session::in_pool_of(self, |t| &mut t.session, |t| work(t))
    }

    fn step(&mut self, input: &SequenceFrame<'_>) -> Result<Vec<TrackResult>, StepError> {
        self.detections.clear();
        self.detections
            .extend(input.detections.iter().map(kitti::Detection::to_tracker));
        let model = self.session.model();
        let (image_branch, point_branch) = (
            model.has_branch(Branch::Appearance2d),
            model.has_branch(Branch::Appearance3d),
        );
        if image_branch {
            let path = input.data.image(input.sequence, input.frame);
            self.image = Some(kitti::read_png(&path)?);
        }
        if point_branch {
            let path = input.data.velodyne(input.sequence, input.frame);
            self.scan = kitti::read_velodyne(&path)?.points;
        }
        let image = match &self.image {
            Some(img) => Some(Image::from_rgb(img)?),
            None => None,
        };
        let frame = crate::Frame {
            detections: &self.detections,
            calibration: Some(input.calib),
            image,
            scan: point_branch.then_some(&self.scan[..]),
        };
        let out = self.session.step(&frame)?;
        Ok(out
            .tracks()
            .iter()
            .map(|t| TrackResult {
                frame: input.frame,
                track_id: t.id,
                class: self.class,
                bbox2d: t.bbox2d.unwrap_or(input.detections[t.detection].bbox2d),
                box3d: t.box3d,
                score: t.score,
                alpha: Some(input.detections[t.detection].alpha),
            })
            .collect())
    }

    fn selection(&self) -> Option<Vec<(f64, bool, Option<f32>)>> {
        let out = self.session.output()?;
        Some(
            self.detections
                .iter()
                .zip(out.kept())
                .enumerate()
                .map(|(j, (d, &kept))| (d.score, kept, out.selection_value(j)))
                .collect(),
        )
    }

    fn record_to(&mut self, path: &Path) -> Result<(), RunError> {
        Ok(self.session.record_to(path)?)
    }

    fn finish_recording(&mut self) -> Result<(), RunError> {
        self.session.finish_recording()?;
        Ok(())
    }
}

struct KalmanFrameTracker {
    class: ObjectClass,
    tracker: KalmanTracker,
}

impl FrameTracker for KalmanFrameTracker {
    fn run_sequence(&mut self, work: &mut SequenceWork<'_>) -> Result<(), RunError> {
        work(self)
    }

    fn step(&mut self, input: &SequenceFrame<'_>) -> Result<Vec<TrackResult>, StepError> {
        let dets: Vec<crate::Detection> = input
            .detections
            .iter()
            .map(kitti::Detection::to_tracker)
            .collect();
        let reports = self.tracker.step(&dets)?;
        Ok(reports
            .into_iter()
            .map(|r| TrackResult {
                frame: input.frame,
                track_id: r.id,
                class: self.class,
                bbox2d: r.bbox2d.unwrap_or(input.detections[r.detection].bbox2d),
                box3d: r.box3d,
                score: r.score,
                alpha: None,
            })
            .collect())
    }
}
