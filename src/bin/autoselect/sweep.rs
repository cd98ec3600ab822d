//! `autoselect sweep`: the manual detection-score threshold search users ran
//! before AutoSelect. Runs a tracker at each score threshold, evaluates each
//! run (AB3DMOT protocol) and prints the best threshold per metric.

use std::path::{Path, PathBuf};
use std::time::Instant;

use autoselect::kitti::eval::{
    build_sequence, EvalReport, EvalSequence, Evaluator, ProtocolParams,
};
use autoselect::kitti::{self, Label, TrackResult};
use autoselect::sensor::ObjectClass;
use indicatif::{ProgressBar, ProgressStyle};

use crate::common::{
    check_ious, iou_key, parse_class, report_json, write_json, CliError, CriterionArg, DataLayout,
    DEFAULT_DATA,
};
use crate::eval::print_reports;
use autoselect::kitti::runner::{
    load_sequence_input, track_sequence, SequenceInput, TrackerFlags, TrackerKind, TrackerOptions,
};

#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// KITTI data directory (detections/, calib/, ...).
    #[arg(long, default_value = DEFAULT_DATA)]
    pub data: PathBuf,
    /// Seqmap [default: DATA/splits/train.seqmap].
    #[arg(long)]
    pub seqmap: Option<PathBuf>,
    /// Ground-truth label directory [default: DATA/labels].
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// Object class: Car, Pedestrian or Cyclist.
    #[arg(long, value_parser = parse_class)]
    pub class: ObjectClass,
    /// The tracker.
    #[arg(long, value_enum, default_value = "kalman")]
    pub tracker: TrackerKind,
    /// Weights file of a learned tracker (unused by kalman).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Detection score thresholds to try (comma-separated or repeated).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    pub thresholds: Vec<f64>,
    /// Overlap threshold of the evaluation.
    #[arg(long, default_value_t = 0.25)]
    pub iou: f64,
    /// Matching criterion: 3d or 2d.
    #[arg(long, value_enum, default_value = "3d")]
    pub criterion: CriterionArg,
    /// Use each track's mean score in every pass of the confidence sweep,
    /// instead of re-averaging it pass after pass as AB3DMOT's evaluate.py
    /// does (which can move a mean by an ulp; default: replicate it).
    #[arg(long)]
    pub stable_means: bool,
    /// Keep each run's results under OUT/score_<threshold>/.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write every run's metrics as JSON: {threshold: {sAMOTA, ...}}.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[command(flatten)]
    pub flags: TrackerFlags,
}

/// Round-trips results through the KITTI text format, so a sweep scores
/// exactly what `track` + `eval` would (values rounded as written).
fn as_results_labels(results: &[TrackResult], name: &Path) -> Result<Vec<Label>, CliError> {
    let mut text = String::with_capacity(results.len() * 160);
    for r in results {
        kitti::push_result_line(&mut text, r);
        text.push('\n');
    }
    Ok(kitti::parse_label_lines(&text, name, true)?)
}

pub fn run(args: &SweepArgs) -> Result<(), CliError> {
    check_ious(&[args.iou])?;
    if args.thresholds.iter().any(|t| !t.is_finite()) {
        return Err(CliError::Usage(
            "--thresholds must be finite numbers".into(),
        ));
    }
    let data = DataLayout::new(&args.data);
    let seqmap_path = args.seqmap.clone().unwrap_or_else(|| data.default_seqmap());
    let labels_dir = args.labels.clone().unwrap_or_else(|| data.labels());
    let seqmap = kitti::read_seqmap(&seqmap_path)?;
    let inputs: Vec<SequenceInput> = seqmap
        .iter()
        .map(|e| load_sequence_input(&data, args.class, e))
        .collect::<Result<_, _>>()?;
    let gts: Vec<(PathBuf, Vec<Label>)> = seqmap
        .iter()
        .map(|e| {
            let p = labels_dir.join(format!("{}.txt", e.name));
            let l = kitti::read_labels(&p)?;
            Ok((p, l))
        })
        .collect::<Result<_, CliError>>()?;

    let frames: u64 = seqmap.iter().map(|e| u64::from(e.frame_count)).sum();
    let bar = ProgressBar::new(frames * args.thresholds.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} frames ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let start = Instant::now();
    let mut rows: Vec<(String, EvalReport)> = Vec::new();
    for &thr in &args.thresholds {
        bar.set_prefix(format!("score >= {thr}"));
        let options = TrackerOptions {
            score_threshold: Some(thr as f32),
            weights: args.weights.clone(),
            flags: args.flags.clone(),
        };
        let mut seqs: Vec<EvalSequence> = Vec::with_capacity(seqmap.len());
        for ((entry, input), (gt_path, gt)) in seqmap.iter().zip(&inputs).zip(&gts) {
            let results = track_sequence(
                args.tracker,
                args.class,
                &options,
                &data,
                input,
                None,
                None,
                || bar.inc(1),
            )?;
            let virtual_path = match &args.out {
                Some(out) => {
                    let dir = out.join(format!("score_{thr}"));
                    kitti::write_results(&dir, &entry.name, &results)?
                }
                None => PathBuf::from(format!("<sweep score {thr}>/{}.txt", entry.name)),
            };
            let labels = as_results_labels(&results, &virtual_path)?;
            seqs.push(build_sequence(
                &entry.name,
                entry.devkit_frames(),
                args.class,
                gt.clone(),
                gt_path,
                labels,
                &virtual_path,
            )?);
        }
        let report = Evaluator::new(
            &seqs,
            args.class,
            args.criterion.criterion(),
            ProtocolParams {
                reference_reaveraging: !args.stable_means,
                ..ProtocolParams::default()
            },
        )?
        .evaluate(args.iou)?;
        rows.push((format!("{} score >= {thr}", args.tracker.name()), report));
    }
    bar.finish_and_clear();
    println!(
        "{} {} ({} {}), {} score thresholds, {:.1} s",
        args.tracker.name(),
        args.class,
        args.criterion.name(),
        iou_key(args.iou),
        args.thresholds.len(),
        start.elapsed().as_secs_f64()
    );
    print_reports(&rows, false);
    println!();
    print_best(&rows, args);
    if let Some(path) = &args.json {
        let mut root = serde_json::Map::new();
        for (&thr, (_, r)) in args.thresholds.iter().zip(&rows) {
            root.insert(format!("{thr}"), report_json(r));
        }
        write_json(path, &serde_json::Value::Object(root))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Prints, for each metric, the score threshold that does best on it
/// (first such threshold on ties).
fn print_best(rows: &[(String, EvalReport)], args: &SweepArgs) {
    type Metric = (&'static str, bool, fn(&EvalReport) -> f64);
    let metrics: [Metric; 9] = [
        ("sAMOTA", true, |r| r.samota),
        ("AMOTA", true, |r| r.amota),
        ("AMOTP", true, |r| r.amotp),
        ("MOTA", true, |r| r.best.mota),
        ("MOTP", true, |r| r.best.motp),
        ("IDS", false, |r| r.best.ids as f64),
        ("FRAG", false, |r| r.best.frag as f64),
        ("FP", false, |r| r.best.fp as f64),
        ("FN", false, |r| r.best.fn_ as f64),
    ];
    println!("best score threshold per metric:");
    for (name, higher, get) in metrics {
        let mut best: Option<(f64, f64)> = None;
        for (&thr, (_, r)) in args.thresholds.iter().zip(rows) {
            let v = get(r);
            let better = match best {
                None => true,
                Some((_, b)) => {
                    if higher {
                        v > b
                    } else {
                        v < b
                    }
                }
            };
            if better {
                best = Some((thr, v));
            }
        }
        if let Some((thr, v)) = best {
            let shown = if matches!(name, "IDS" | "FRAG" | "FP" | "FN") {
                format!("{v:.0}")
            } else {
                format!("{:.2} %", 100.0 * v)
            };
            println!("  {name:7} {shown:>10}  at score >= {thr}");
        }
    }
}
