//! Tracking KITTI sequences from a data directory (feature `kitti`): the
//! directory layout ([`DataLayout`]), the per-frame tracker interface and
//! its two implementations (`trackers`), one sequence's run
//! ([`track_sequence`], with the selection dump and the record) and a whole
//! seqmap's run writing one results file a sequence ([`track_split`];
//! every output complete or absent, through [`PartialFile`]). The CLI's
//! `track`, `sweep` and `demo` and the Python package's `track_kitti` all
//! go through it.
//!
//! Every tracker is driven the same way: one instance per sequence, stepped
//! once for every frame `0..frame_count` of the seqmap (also frames without
//! detections) with that frame's detections (file order) and the
//! sequence's calibration. The choice is the [`TrackerKind`] enum, built in
//! [`TrackerKind::build`] from [`TrackerOptions`]; `autoselect` is the
//! learned tracker ([`crate::Tracker`]) on a weights file.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use thiserror::Error;

mod trackers;

pub use trackers::{
    default_selection, default_weights, FrameTracker, ReportArg, SequenceFrame, StepError,
    TrackerFlags, TrackerKind, TrackerOptions,
};

use crate::kitti::eval::selection::SELECTION_DUMP_HEADER;
use crate::kitti::eval::EvalError;
use crate::kitti::{self, Detection, KittiError, PartialFile, SeqmapEntry, TrackResult};
use crate::sensor::{Calib, ObjectClass};
use crate::session::{run_inside, Pool};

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
    mut dump: Option<&mut (dyn Write + Send)>,
    record: Option<&Path>,
    mut tick: impl FnMut() + Send,
) -> Result<Vec<TrackResult>, RunError> {
    let mut tracker = kind.build(class, options)?;
    if let Some(path) = record {
        tracker.record_to(path)?;
    }
    let mut out = Vec::new();
    tracker.run_sequence(&mut |tracker| {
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
        Ok(())
    })?;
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
    /// Seconds spent in the trackers (reading inputs excluded), summed
    /// over the sequences: with sequences tracked at once, more than the
    /// run's wall time.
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

/// Tracks every sequence of `job` and writes its results file (each
/// written whole, then renamed into place); calls `tick` with the sequence
/// after each frame. The selection dump is written as `<file>.partial` and
/// renamed into place only when every sequence succeeded: a failed run
/// leaves none.
///
/// With more than one worker thread (`--threads` 0, one a core, or 2 and
/// up) the sequences run at once, each tracker on the pool they share;
/// with one, one after the other. Each sequence's tracker is its own, so
/// the outputs are the same either way. A sequence's results file is
/// written by the worker that tracked it, as soon as it is done (the
/// formatting is a fifth of a motion-only run: done at the end on one
/// thread it kept the other idle); the dump rows go into the dump in
/// seqmap order. A failure is reported for the first failing sequence in
/// that order, and the results of every sequence that succeeded are
/// written.
pub fn track_split(
    job: &TrackJob,
    tick: impl FnMut(&SeqmapEntry) + Send,
) -> Result<TrackSummary, RunError> {
    let mut dump = match &job.dump_selection {
        Some(path) => {
            let mut file = PartialFile::create(path)?;
            file.write(format!("{SELECTION_DUMP_HEADER}\n").as_bytes())?;
            Some(file)
        }
        None => None,
    };
    let tick = std::sync::Mutex::new(tick);
    let several = job.sequences.len() > 1;
    let run = |entry: &SeqmapEntry, options: &TrackerOptions| {
        let input = load_sequence_input(&job.data, job.class, entry)?;
        let t0 = Instant::now();
        let mut rows = Vec::new();
        let record = job
            .record
            .as_ref()
            .map(|p| record_path(p, &entry.name, several));
        let results = track_sequence(
            job.kind,
            job.class,
            options,
            &job.data,
            &input,
            dump.is_some()
                .then_some(&mut rows as &mut (dyn Write + Send)),
            record.as_deref(),
            || (tick.lock().unwrap_or_else(|p| p.into_inner()))(entry),
        )?;
        kitti::write_results(&job.out, &entry.name, &results)?;
        Ok(SequenceRun {
            objects: results.len(),
            dump: rows,
            seconds: t0.elapsed().as_secs_f64(),
        })
    };
    let runs: Vec<Result<SequenceRun, RunError>> = match job.options.flags.threads {
        1 => {
            let mut runs = Vec::new();
            for entry in &job.sequences {
                let outcome = run(entry, &job.options);
                let failed = outcome.is_err();
                runs.push(outcome);
                if failed {
                    break;
                }
            }
            runs
        }
        threads => {
            let pool = match threads {
                0 => None,
                n => Some(Pool::new(n)?),
            };
            // The trackers run on the shared pool instead of pools of their own.
            let mut shared = job.options.clone();
            shared.flags.threads = 0;
            run_inside(pool.as_ref(), || {
                longest_first(&job.sequences, |entry| run(entry, &shared))
            })
        }
    };
    let mut summary = TrackSummary {
        sequences: job.sequences.len(),
        ..TrackSummary::default()
    };
    for (entry, outcome) in job.sequences.iter().zip(runs) {
        let SequenceRun {
            objects,
            dump: rows,
            seconds,
        } = outcome?;
        summary.tracking_seconds += seconds;
        summary.objects += objects;
        summary.frames += u64::from(entry.frame_count);
        if let Some(file) = dump.as_mut() {
            file.write(&rows)?;
        }
    }
    if let Some(file) = dump {
        file.finish()?;
    }
    Ok(summary)
}

/// `run` over every sequence on the current pool, each worker taking the
/// longest sequence not yet started (ties in seqmap order), so that no
/// long sequence starts last and runs alone while the other workers idle.
/// The outcomes come back in seqmap order.
fn longest_first<R: Send>(
    sequences: &[SeqmapEntry],
    run: impl Fn(&SeqmapEntry) -> R + Sync,
) -> Vec<R> {
    let mut order: Vec<usize> = (0..sequences.len()).collect();
    order.sort_by_key(|&k| std::cmp::Reverse(sequences[k].frame_count));
    let next = AtomicUsize::new(0);
    let done = Mutex::new(Vec::with_capacity(sequences.len()));
    rayon::scope(|scope| {
        for _ in 0..rayon::current_num_threads().min(sequences.len()) {
            scope.spawn(|_| {
                while let Some(&k) = order.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let outcome = run(&sequences[k]);
                    done.lock()
                        .unwrap_or_else(|poisoned| poisoned.into_inner())
                        .push((k, outcome));
                }
            });
        }
    });
    let mut done = done
        .into_inner()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    done.sort_by_key(|&(k, _)| k);
    done.into_iter().map(|(_, outcome)| outcome).collect()
}

/// One sequence tracked by [`track_split`], its results file written: how
/// many objects that holds, its selection dump rows and how long its
/// frames took.
struct SequenceRun {
    objects: usize,
    dump: Vec<u8>,
    seconds: f64,
}
