//! Tracking KITTI sequences from a data directory (feature `kitti`): the
//! directory layout ([`DataLayout`]), the per-frame tracker interface and
//! its two implementations, one sequence's run ([`track_sequence`], with the
//! selection dump and the record) and a whole seqmap's run writing one
//! results file a sequence ([`track_split`]). The CLI's `track`, `sweep`
//! and `demo` and the Python package's `track_kitti` all go through it.
//!
//! Every tracker is driven the same way: one instance per sequence, stepped
//! once for every frame `0..frame_count` of the seqmap (also frames without
//! detections) with that frame's detections (file order) and the
//! sequence's calibration. The choice is the [`TrackerKind`] enum, built in
//! [`TrackerKind::build`] from [`TrackerOptions`]; `autoselect` is the
//! learned tracker ([`crate::Tracker`]) on a weights file.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use thiserror::Error;

use crate::config::{ConfigOverrides, ReportScore, SelectionGates};
use crate::engine::model::Branch;
use crate::kitti::eval::selection::SELECTION_DUMP_HEADER;
use crate::kitti::eval::EvalError;
use crate::kitti::{self, Detection, KittiError, SeqmapEntry, TrackResult};
use crate::sensor::{Calib, Image, ObjectClass, RgbImage};
use crate::session::{Session, Weights};
use crate::tracker::kalman::{KalmanConfig, KalmanError, KalmanTracker, ReportedBox};

/// Errors of a tracking run. File-level errors carry the file and line
/// from the readers.
#[derive(Debug, Error)]
pub enum RunError {
    #[error(transparent)]
    Kitti(#[from] KittiError),
    #[error(transparent)]
    Eval(#[from] EvalError),
    #[error(transparent)]
    Engine(#[from] crate::error::Error),
    #[error("sequence {sequence} frame {frame}: tracker failed: {source}")]
    Tracker {
        sequence: String,
        frame: u32,
        #[source]
        source: Box<StepError>,
    },
    #[error("{}: {action}: {source}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// Options that do not fit together (named as on the command line).
    #[error("{0}")]
    Usage(String),
}

/// The directory layout of a KITTI data directory like `../shared/data/kitti`.
#[derive(Clone, Debug)]
pub struct DataLayout {
    pub root: PathBuf,
}

impl DataLayout {
    pub fn new(root: &Path) -> Self {
        DataLayout {
            root: root.to_path_buf(),
        }
    }
    pub fn detections(&self, class: ObjectClass, seq: &str) -> PathBuf {
        self.root
            .join("detections/pointrcnn")
            .join(class.kitti_name())
            .join(format!("{seq}.txt"))
    }
    pub fn calib(&self, seq: &str) -> PathBuf {
        self.root.join("calib").join(format!("{seq}.txt"))
    }
    /// `velodyne/NNNN/FFFFFF.bin` (optional; absent in the shared data).
    pub fn velodyne(&self, seq: &str, frame: u32) -> PathBuf {
        self.root
            .join("velodyne")
            .join(seq)
            .join(format!("{frame:06}.bin"))
    }
    /// `images/NNNN/FFFFFF.png` (optional).
    pub fn image(&self, seq: &str, frame: u32) -> PathBuf {
        self.root
            .join("images")
            .join(seq)
            .join(format!("{frame:06}.png"))
    }
    pub fn default_seqmap(&self) -> PathBuf {
        self.root.join("splits/train.seqmap")
    }
    pub fn labels(&self) -> PathBuf {
        self.root.join("labels")
    }
}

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

/// A tracker of one class in one sequence.
pub trait FrameTracker {
    /// Advances one frame; returns the objects reported in it.
    fn step(&mut self, input: &SequenceFrame<'_>) -> Result<Vec<TrackResult>, StepError>;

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
    /// autoselect: worker threads of the tracker's own pool (0: rayon's
    /// global pool, one per core). Outputs do not depend on it.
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

/// The weights a learned tracker of `class` uses without `--weights`:
/// `weights/<class>_frame.safetensors` (lower case), when that file exists.
pub fn default_weights(class: ObjectClass) -> PathBuf {
    PathBuf::from("weights").join(format!(
        "{}_frame.safetensors",
        class.kitti_name().to_ascii_lowercase()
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

/// One sequence's inputs, read and grouped by frame.
pub struct SequenceInput {
    pub name: String,
    pub frames: Vec<Vec<Detection>>,
    pub calib: Calib,
}

/// Reads the detections of `class` and the calibration of one sequence.
/// Detections of other classes in the file are skipped; a detection outside
/// the seqmap's frames is an error naming its line.
pub fn load_sequence_input(
    data: &DataLayout,
    class: ObjectClass,
    entry: &kitti::SeqmapEntry,
) -> Result<SequenceInput, RunError> {
    let det_path = data.detections(class, &entry.name);
    let dets: Vec<Detection> = kitti::read_detections(&det_path)?
        .into_iter()
        .filter(|d| d.class == class)
        .collect();
    let frames = kitti::group_by_frame(dets, entry.frame_count, &det_path)?;
    let calib = kitti::read_calib(&data.calib(&entry.name))?;
    Ok(SequenceInput {
        name: entry.name.clone(),
        frames,
        calib,
    })
}

/// Runs a fresh tracker over every frame of one sequence; calls `tick`
/// after each frame. With `dump`, writes each frame's selection rows (see
/// [`SELECTION_DUMP_HEADER`]; `det` counts the class's detections of the frame
/// in file order, `tau_or_lambda` is empty for selection `none`). With
/// `record`, writes the run to that record file (`autoselect replay`).
#[allow(clippy::too_many_arguments)]
pub fn track_sequence(
    kind: TrackerKind,
    class: ObjectClass,
    options: &TrackerOptions,
    data: &DataLayout,
    input: &SequenceInput,
    mut dump: Option<&mut dyn Write>,
    record: Option<&Path>,
    mut tick: impl FnMut(),
) -> Result<Vec<TrackResult>, RunError> {
    let mut tracker = kind.build(class, options)?;
    if let Some(path) = record {
        tracker.record_to(path)?;
    }
    let mut out = Vec::new();
    for (f, dets) in input.frames.iter().enumerate() {
        let frame = f as u32;
        let fi = SequenceFrame {
            sequence: &input.name,
            frame,
            detections: dets,
            calib: &input.calib,
            data,
        };
        let reports = tracker.step(&fi).map_err(|source| RunError::Tracker {
            sequence: input.name.clone(),
            frame,
            source: Box::new(source),
        })?;
        out.extend(reports);
        if let Some(w) = dump.as_mut() {
            let rows = tracker.selection().ok_or_else(|| {
                RunError::Usage(format!(
                    "--dump-selection: the {} tracker has no detection selection",
                    kind.name()
                ))
            })?;
            for (j, (score, kept, value)) in rows.into_iter().enumerate() {
                let value = value.map(|v| v.to_string()).unwrap_or_default();
                writeln!(
                    w,
                    "{},{frame},{j},{score},{},{value}",
                    input.name,
                    u8::from(kept)
                )
                .map_err(|e| RunError::Io {
                    path: PathBuf::from("--dump-selection"),
                    action: "cannot write",
                    source: e,
                })?;
            }
        }
        tick();
    }
    tracker.finish_recording()?;
    Ok(out)
}

/// A run over a seqmap's sequences: what `autoselect track` does.
#[derive(Clone, Debug)]
pub struct TrackJob {
    pub data: DataLayout,
    pub sequences: Vec<SeqmapEntry>,
    pub class: ObjectClass,
    pub kind: TrackerKind,
    pub options: TrackerOptions,
    /// Results directory: one `NNNN.txt` a sequence.
    pub out: PathBuf,
    /// CSV of every detection's selection ([`SELECTION_DUMP_HEADER`]).
    pub dump_selection: Option<PathBuf>,
    /// Record file ([`record_path`] names one a sequence).
    pub record: Option<PathBuf>,
}

/// What a [`track_split`] run did.
#[derive(Clone, Copy, Debug, Default)]
pub struct TrackSummary {
    pub sequences: usize,
    pub frames: u64,
    /// Objects written over all results files.
    pub objects: usize,
    /// Seconds spent in the trackers (reading inputs excluded).
    pub tracking_seconds: f64,
}

/// The record file of one sequence: `base` itself, or with several
/// sequences `base` with `.<seq>` before its extension
/// (`run.rec` -> `run.0000.rec`).
pub fn record_path(base: &Path, sequence: &str, several: bool) -> PathBuf {
    if !several {
        return base.to_path_buf();
    }
    let stem = base.file_stem().unwrap_or_default().to_string_lossy();
    let name = match base.extension() {
        Some(ext) => format!("{stem}.{sequence}.{}", ext.to_string_lossy()),
        None => format!("{stem}.{sequence}"),
    };
    base.with_file_name(name)
}

/// Tracks every sequence of `job` in order and writes its results file
/// (each written whole, then renamed into place); calls `tick` with the
/// sequence after each frame. The selection dump is written as
/// `<file>.partial` and renamed into place only when every sequence
/// succeeded: a failed run leaves none.
pub fn track_split(
    job: &TrackJob,
    mut tick: impl FnMut(&SeqmapEntry),
) -> Result<TrackSummary, RunError> {
    let mut dump = match &job.dump_selection {
        Some(path) => {
            let mut file = PartialFile::create(path)?;
            writeln!(file.writer, "{SELECTION_DUMP_HEADER}")
                .map_err(|e| file.error("cannot write", e))?;
            Some(file)
        }
        None => None,
    };
    let mut summary = TrackSummary {
        sequences: job.sequences.len(),
        ..TrackSummary::default()
    };
    for entry in &job.sequences {
        let input = load_sequence_input(&job.data, job.class, entry)?;
        let t0 = Instant::now();
        let sink = dump.as_mut().map(|f| &mut f.writer as &mut dyn Write);
        let record = job
            .record
            .as_ref()
            .map(|p| record_path(p, &entry.name, job.sequences.len() > 1));
        let results = track_sequence(
            job.kind,
            job.class,
            &job.options,
            &job.data,
            &input,
            sink,
            record.as_deref(),
            || tick(entry),
        );
        summary.tracking_seconds += t0.elapsed().as_secs_f64();
        let results = results?;
        summary.objects += results.len();
        summary.frames += u64::from(entry.frame_count);
        kitti::write_results(&job.out, &entry.name, &results)?;
    }
    if let Some(file) = dump {
        file.finish()?;
    }
    Ok(summary)
}

/// An output written under a temporary name beside its destination and
/// renamed into place only when complete: a failed run leaves no truncated
/// file (the temporary one is removed when dropped unfinished).
struct PartialFile {
    path: PathBuf,
    partial: PathBuf,
    writer: std::io::BufWriter<std::fs::File>,
    done: bool,
}

impl PartialFile {
    /// Creates the file's directory too, as the results writer does.
    fn create(path: &Path) -> Result<Self, RunError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| RunError::Io {
                path: dir.to_path_buf(),
                action: "cannot create directory",
                source,
            })?;
        }
        let mut name = path.file_name().unwrap_or_default().to_os_string();
        name.push(".partial");
        let partial = path.with_file_name(name);
        let file = std::fs::File::create(&partial).map_err(|source| RunError::Io {
            path: partial.clone(),
            action: "cannot create",
            source,
        })?;
        Ok(PartialFile {
            path: path.to_path_buf(),
            partial,
            writer: std::io::BufWriter::new(file),
            done: false,
        })
    }

    fn error(&self, action: &'static str, source: std::io::Error) -> RunError {
        RunError::Io {
            path: self.path.clone(),
            action,
            source,
        }
    }

    fn finish(mut self) -> Result<(), RunError> {
        self.writer
            .flush()
            .map_err(|e| self.error("cannot write", e))?;
        std::fs::rename(&self.partial, &self.path)
            .map_err(|e| self.error("cannot rename into place", e))?;
        self.done = true;
        Ok(())
    }
}

impl Drop for PartialFile {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_file(&self.partial);
        }
    }
}
