//! `autoselect eval`: the KITTI 3D-MOT evaluation (AB3DMOT protocol) of a
//! results directory, as a Table-1 style table and optionally JSON.

use std::path::{Path, PathBuf};
use std::time::Instant;

use autoselect::kitti;
use autoselect::kitti::eval::{
    evaluate_split, format_sweep_csv, format_table, format_threshold_free_table, EvalReport,
    ProtocolParams,
};
use autoselect::sensor::ObjectClass;

use crate::common::{
    check_ious, iou_key, parse_class, report_json, write_json, CliError, CriterionArg, DEFAULT_DATA,
};

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Ground-truth label directory (NNNN.txt in label_02 format)
    /// [default: ../shared/data/kitti/labels].
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// Seqmap of the evaluated sequences
    /// [default: ../shared/data/kitti/splits/train.seqmap].
    #[arg(long)]
    pub seqmap: Option<PathBuf>,
    /// Classes to evaluate (car, pedestrian, cyclist; repeat or comma-separate).
    #[arg(long, value_parser = parse_class, value_delimiter = ',', required = true)]
    pub class: Vec<ObjectClass>,
    /// Overlap thresholds (comma-separated or repeated).
    #[arg(long, value_delimiter = ',', default_values_t = [0.25, 0.5, 0.7])]
    pub iou: Vec<f64>,
    /// Matching criterion: 3d (3D IoU) or 2d (IoU of the image boxes).
    #[arg(long, value_enum, default_value = "3d")]
    pub criterion: CriterionArg,
    /// Use each track's mean score in every pass of the confidence sweep,
    /// instead of re-averaging it pass after pass as AB3DMOT's evaluate.py
    /// does (which can move a mean by an ulp; default: replicate it).
    #[arg(long)]
    pub stable_means: bool,
    /// Also print sMOTA/MOTA/MOTP at every confidence threshold of the sweep.
    #[arg(long)]
    pub curve: bool,
    /// Write the metrics as JSON: {class: {iou: {sAMOTA, AMOTA, ...}}}.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write every row's confidence sweep as CSV for `autoselect plot sweep`:
    /// class,iou,threshold,recall,sMOTA,MOTA,MOTP,FP,FN,IDS.
    #[arg(long)]
    pub curve_csv: Option<PathBuf>,
    /// Also report MOTA at this fixed track-score threshold (one chosen
    /// beforehand, e.g. on training sequences), beside MOTA with no
    /// threshold and at the best threshold found on the evaluated data.
    #[arg(long, allow_hyphen_values = true)]
    pub score_threshold: Option<f64>,
    /// Results directory (NNNN.txt a sequence, KITTI tracking format).
    pub results: PathBuf,
}

pub fn run(args: &EvalArgs) -> Result<(), CliError> {
    check_ious(&args.iou)?;
    let root = PathBuf::from(DEFAULT_DATA);
    let labels = args.labels.clone().unwrap_or_else(|| root.join("labels"));
    let seqmap_path = args
        .seqmap
        .clone()
        .unwrap_or_else(|| root.join("splits/train.seqmap"));
    let seqmap = kitti::read_seqmap(&seqmap_path)?;
    let start = Instant::now();
    let reports = evaluate_split(
        &labels,
        &args.results,
        &seqmap,
        &args.class,
        args.criterion.criterion(),
        ProtocolParams {
            reference_reaveraging: !args.stable_means,
            fixed_score_threshold: args.score_threshold,
            ..ProtocolParams::default()
        },
        &args.iou,
    )?;
    let rows: Vec<(String, EvalReport)> = reports
        .into_iter()
        .map(|r| {
            let label = format!(
                "{} ({} {})",
                r.class,
                args.criterion.name(),
                iou_key(r.min_overlap)
            );
            (label, r)
        })
        .collect();
    let elapsed = start.elapsed().as_secs_f64();
    print_reports(&rows, args.curve);
    println!(
        "evaluated {} sequences, {} class/threshold combinations in {elapsed:.3} s",
        seqmap.len(),
        rows.len()
    );
    if let Some(path) = &args.json {
        let mut root = serde_json::Map::new();
        for (_, r) in &rows {
            let class = r.class.kitti_name().to_ascii_lowercase();
            let entry = root
                .entry(class)
                .or_insert_with(|| serde_json::Value::Object(Default::default()));
            if let serde_json::Value::Object(m) = entry {
                m.insert(iou_key(r.min_overlap), report_json(r));
            }
        }
        write_json(path, &serde_json::Value::Object(root))?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.curve_csv {
        write_curve_csv(path, &rows)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn write_curve_csv(path: &Path, rows: &[(String, EvalReport)]) -> Result<(), CliError> {
    let reports: Vec<&EvalReport> = rows.iter().map(|(_, r)| r).collect();
    std::fs::write(path, format_sweep_csv(&reports)).map_err(|source| CliError::Io {
        path: path.to_path_buf(),
        action: "cannot write",
        source,
    })
}

/// Prints the table, the confidence threshold each row's CLEAR metrics are
/// taken at, and optionally each row's sweep.
pub fn print_reports(rows: &[(String, EvalReport)], curve: bool) {
    let table_rows: Vec<(String, &EvalReport)> = rows.iter().map(|(l, r)| (l.clone(), r)).collect();
    print!("{}", format_table(&table_rows));
    println!("\nWithout the oracle threshold:");
    print!("{}", format_threshold_free_table(&table_rows));
    for (label, r) in rows {
        let m = &r.best;
        println!(
            "{label}: best confidence threshold {:.4} (MOTA {:.2} %); MODA {:.2} %, TP {}, recall {:.2} %, precision {:.2} %, MT {:.2} %, ML {:.2} %",
            r.best_threshold,
            100.0 * m.mota,
            100.0 * m.moda,
            m.tp,
            100.0 * m.recall,
            100.0 * m.precision,
            100.0 * m.mt,
            100.0 * m.ml
        );
        if curve {
            println!("  threshold  recall   sMOTA    MOTA    MOTP     FP     FN   IDS");
            for p in &r.sweep {
                println!(
                    "  {:9.4} {:7.4} {:7.4} {:7.4} {:7.4} {:6} {:6} {:5}",
                    p.threshold,
                    p.recall_level,
                    p.smota,
                    p.metrics.mota,
                    p.metrics.motp,
                    p.metrics.fp,
                    p.metrics.fn_,
                    p.metrics.ids
                );
            }
        }
    }
}
