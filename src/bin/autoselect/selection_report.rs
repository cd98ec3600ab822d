//! `autoselect selection-report`: the paper's selection measure (share of
//! false-positive detections removed, recall points lost) of a
//! `track --dump-selection` file against the KITTI labels.

use std::path::{Path, PathBuf};

use autoselect::kitti;
use autoselect::kitti::eval::selection::{
    parse_selection_dump, selection_report, SelectionReport, SelectionSequence,
};
use autoselect::kitti::eval::{build_sequence, ProtocolParams};
use autoselect::sensor::ObjectClass;

use crate::common::{parse_class, write_json, CliError, DataLayout, DEFAULT_DATA};

#[derive(clap::Args, Debug)]
pub struct SelectionReportArgs {
    /// KITTI data directory (detections/, labels/) [default: ../shared/data/kitti].
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Seqmap of the tracked sequences: every detection of them must have its
    /// row in the dump [default: <data>/splits/train.seqmap].
    #[arg(long)]
    pub seqmap: Option<PathBuf>,
    /// The tracked class.
    #[arg(long, value_parser = parse_class)]
    pub class: ObjectClass,
    /// 3D IoU a detection needs with a ground-truth box to be a true positive.
    #[arg(long, default_value_t = 0.25)]
    pub iou: f64,
    /// Also write the counts and shares as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// The `track --dump-selection` file.
    pub dump: PathBuf,
}

pub fn run(args: &SelectionReportArgs) -> Result<(), CliError> {
    if !(args.iou > 0.0 && args.iou <= 1.0) {
        return Err(CliError::Usage(format!(
            "--iou {} is outside (0, 1]",
            args.iou
        )));
    }
    let data = DataLayout::new(args.data.as_deref().unwrap_or(Path::new(DEFAULT_DATA)));
    let seqmap_path = args
        .seqmap
        .clone()
        .unwrap_or_else(|| data.root.join("splits/train.seqmap"));
    let seqmap = kitti::read_seqmap(&seqmap_path)?;
    let dump_text = std::fs::read_to_string(&args.dump).map_err(|source| CliError::Io {
        path: args.dump.clone(),
        action: "cannot read",
        source,
    })?;
    let rows = parse_selection_dump(&dump_text, &args.dump)?;
    let mut loaded = Vec::with_capacity(seqmap.len());
    for entry in &seqmap {
        let labels_path = data.root.join("labels").join(format!("{}.txt", entry.name));
        let labels = kitti::read_labels(&labels_path)?;
        let sequence = build_sequence(
            &entry.name,
            entry.devkit_frames(),
            args.class,
            labels,
            &labels_path,
            Vec::new(),
            &labels_path,
        )?;
        let detections_path = data.detections(args.class, &entry.name);
        let detections: Vec<kitti::Detection> = kitti::read_detections(&detections_path)?
            .into_iter()
            .filter(|d| d.class == args.class)
            .collect();
        loaded.push((entry, sequence, detections, detections_path));
    }
    let sequences: Vec<SelectionSequence> = loaded
        .iter()
        .map(|(entry, sequence, detections, path)| {
            // The frames `track` ran (the devkit's count has one more).
            let tracked = (entry.frame_count as usize).min(sequence.frames.len());
            SelectionSequence {
                name: &entry.name,
                frames: &sequence.frames[..tracked],
                detections,
                detections_path: path.clone(),
            }
        })
        .collect();
    let report = selection_report(
        &sequences,
        &rows,
        &args.dump,
        args.iou,
        &ProtocolParams::default(),
    )?;
    print_report(args, &report);
    if let Some(path) = &args.json {
        write_json(path, &report_json(args, &report))?;
    }
    Ok(())
}

fn print_report(args: &SelectionReportArgs, r: &SelectionReport) {
    let pct = |v: f64| 100.0 * v;
    println!(
        "{} selection in {} (3D IoU >= {}): {} TP, {} FP, {} ignored detections; {} ground-truth boxes",
        args.class,
        args.dump.display(),
        args.iou,
        r.true_positives,
        r.false_positives,
        r.ignored,
        r.ground_truth
    );
    println!(
        "FP removed {:.1} % ({} of {}), TP kept {:.1} %, recall {:.1} -> {:.1} ({:.1} points lost)",
        pct(r.fp_removed()),
        r.fp_dropped,
        r.false_positives,
        pct(r.tp_kept()),
        pct(r.recall_before()),
        pct(r.recall_after()),
        pct(r.recall_before() - r.recall_after())
    );
}

fn report_json(args: &SelectionReportArgs, r: &SelectionReport) -> serde_json::Value {
    serde_json::json!({
        "class": args.class.kitti_name(),
        "iou": args.iou,
        "ground_truth": r.ground_truth,
        "true_positives": r.true_positives,
        "false_positives": r.false_positives,
        "ignored": r.ignored,
        "tp_dropped": r.tp_dropped,
        "fp_dropped": r.fp_dropped,
        "fp_removed": r.fp_removed(),
        "tp_kept": r.tp_kept(),
        "recall_before": r.recall_before(),
        "recall_after": r.recall_after(),
    })
}
