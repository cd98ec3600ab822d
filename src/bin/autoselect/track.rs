//! `autoselect track`: runs a tracker over every sequence of a seqmap and
//! writes KITTI tracking results, one `NNNN.txt` a sequence
//! ([`autoselect::kitti::runner::track_split`]).

use std::path::PathBuf;
use std::time::Instant;

use autoselect::kitti;
use autoselect::kitti::runner::{
    track_split, DataLayout, TrackJob, TrackerFlags, TrackerKind, TrackerOptions,
};
use autoselect::sensor::ObjectClass;
use indicatif::{ProgressBar, ProgressStyle};

use crate::common::{parse_class, CliError, DEFAULT_DATA};

#[derive(clap::Args, Debug)]
pub struct TrackArgs {
    /// KITTI data directory (detections/pointrcnn/<Class>/, calib/, optional
    /// velodyne/ and images/).
    #[arg(long, default_value = DEFAULT_DATA)]
    pub data: PathBuf,
    /// Seqmap of the sequences to track [default: DATA/splits/train.seqmap].
    #[arg(long)]
    pub seqmap: Option<PathBuf>,
    /// Object class: Car, Pedestrian or Cyclist.
    #[arg(long, value_parser = parse_class)]
    pub class: ObjectClass,
    /// The tracker.
    #[arg(long, value_enum, default_value = "kalman")]
    pub tracker: TrackerKind,
    /// kalman: drop detections scoring below this before tracking;
    /// autoselect: the manual threshold of `none` selection (frame and
    /// instance selection ignore it, as the model contract says).
    #[arg(long, allow_hyphen_values = true)]
    pub score_threshold: Option<f32>,
    /// Weights file of a learned tracker (autoselect; default, when
    /// present: weights/car_instance.safetensors for Car,
    /// weights/<class>_none.safetensors for Pedestrian and Cyclist, the
    /// model card's defaults). Refused by kalman.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Write the learned selection of every detection to this CSV file:
    /// seq,frame,det,score,kept,tau_or_lambda (autoselect only).
    #[arg(long)]
    pub dump_selection: Option<PathBuf>,
    /// Record the run (inputs, weights SHA-256, config, every output) for
    /// `autoselect replay` (autoselect only). With one sequence this is the
    /// record file; with several, each sequence goes to FILE with `.<seq>`
    /// before its extension (`run.rec` -> `run.0000.rec`).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Output directory for the results files.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub flags: TrackerFlags,
}

pub fn run(args: &TrackArgs) -> Result<(), CliError> {
    let data = DataLayout::new(&args.data);
    let seqmap_path = args.seqmap.clone().unwrap_or_else(|| data.default_seqmap());
    let job = TrackJob {
        sequences: kitti::read_seqmap(&seqmap_path)?,
        data,
        class: args.class,
        kind: args.tracker,
        options: TrackerOptions {
            score_threshold: args.score_threshold,
            weights: args.weights.clone(),
            flags: args.flags.clone(),
        },
        out: args.out.clone(),
        dump_selection: args.dump_selection.clone(),
        record: args.record.clone(),
    };
    let total: u64 = job.sequences.iter().map(|e| u64::from(e.frame_count)).sum();
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:40}] {pos}/{len} frames ({per_sec}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let start = Instant::now();
    let summary = track_split(&job, |entry| {
        bar.set_prefix(format!("{} {}", args.class, entry.name));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let wall = start.elapsed().as_secs_f64();
    println!(
        "{} {}: wrote {} objects for {} sequences to {}",
        args.tracker.name(),
        args.class,
        summary.objects,
        summary.sequences,
        args.out.display()
    );
    println!(
        "throughput: {total} frames in {wall:.3} s = {:.0} frames/s (one tracker alone: {:.0} frames/s)",
        total as f64 / wall.max(1e-9),
        total as f64 / summary.tracking_seconds.max(1e-9)
    );
    Ok(())
}
