//! `autoselect demo`: the README's first command. Runs the shipped weights
//! on the built-in synthetic scene ([`autoselect::kitti::scene`]) and prints the
//! selection statistics, the 3D-MOT evaluation of AutoSelect against the
//! Kalman baseline and against no selection, and the throughput. Needs no
//! file beyond the weights.

use std::path::{Path, PathBuf};
use std::time::Instant;

use autoselect::io::record::{OutputFrame, RecordedDetection, RecordedFrame};
use autoselect::kitti::eval::{self, Criterion, TrackerBox};
use autoselect::kitti::scene::{true_positives, Scene, SceneConfig, SelectionStats};
use autoselect::pipeline::geometry::{project_to_image, Box3d};
use autoselect::sensor::ObjectClass;
use autoselect::session::{Session, Weights};
use indicatif::{ProgressBar, ProgressStyle};

use crate::common::{CliError, DataLayout};
use autoselect::kitti::runner::{
    default_weights, track_sequence, ReportArg, SequenceInput, TrackerFlags, TrackerKind,
    TrackerOptions,
};

#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Weights of the AutoSelect tracker (the default Car model of `track`).
    #[arg(long, default_value_os_t = default_weights(ObjectClass::Car))]
    pub weights: PathBuf,
    /// Weights of the same tracker without selection (skipped when absent).
    #[arg(long, default_value = "weights/car_none.safetensors")]
    pub baseline_weights: PathBuf,
    /// Seed of the synthetic scene.
    #[arg(long, default_value_t = SceneConfig::default().seed)]
    pub seed: u64,
    /// Frames of the scene.
    #[arg(long, default_value_t = SceneConfig::default().frames)]
    pub frames: usize,
    /// Worker threads (0: all cores). Outputs do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Write the AutoSelect run's inputs and outputs to this record file
    /// (see `autoselect replay`).
    #[arg(long)]
    pub record: Option<PathBuf>,
}

/// What one learned-tracker run over the scene gave.
struct Run {
    boxes: Vec<Vec<TrackerBox>>,
    stats: SelectionStats,
    seconds: f64,
}

/// The scene's frame `f` as tracker input (detections and calibration).
fn scene_input(scene: &Scene, f: usize) -> RecordedFrame {
    RecordedFrame {
        detections: scene.frames[f]
            .detections
            .iter()
            .map(RecordedDetection::from)
            .collect(),
        calib: Some(scene.calib.clone()),
        image: None,
        lidar: None,
    }
}

fn tracker_box(id: u64, bbox2d: [f64; 4], box3d: Box3d, score: f64) -> TrackerBox {
    TrackerBox {
        track_id: id as i64,
        neighbour: false,
        bbox2d,
        box3d,
        score,
    }
}

/// A frame's reported tracks for the evaluator; a track without a 2D box
/// gets its projection.
fn tracker_boxes(output: &OutputFrame, scene: &Scene) -> Vec<TrackerBox> {
    output
        .tracks
        .iter()
        .map(|t| {
            let bbox2d = t
                .box2d
                .unwrap_or_else(|| project_to_image(&t.box3d, &scene.calib.p2));
            tracker_box(t.id, bbox2d, t.box3d, t.score)
        })
        .collect()
}

fn run_learned(
    label: &str,
    weights: &Path,
    scene: &Scene,
    threads: usize,
    record: Option<&Path>,
) -> Result<Run, CliError> {
    let weights = Weights::read(weights)?;
    let config = weights.model.config().clone();
    let mut session = Session::new(weights, config, threads)?;
    if let Some(path) = record {
        session.record_to(path)?;
    }
    let mut run = Run {
        boxes: Vec::with_capacity(scene.frames.len()),
        stats: SelectionStats::default(),
        seconds: 0.0,
    };
    let total = scene.frames.len();
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template("  {prefix} [{bar:30}] {pos}/{len} frames, {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(label.to_string());
    for (f, frame) in scene.frames.iter().enumerate() {
        let input = scene_input(scene, f);
        let start = Instant::now();
        let output =
            OutputFrame::from(
                session
                    .step_recorded(&input)
                    .map_err(|e| CliError::Tracker {
                        sequence: scene.name.clone(),
                        frame: f as u32,
                        source: Box::new(e.into()),
                    })?,
            );
        run.seconds += start.elapsed().as_secs_f64();
        let boxes: Vec<_> = frame.detections.iter().map(|d| d.box3d).collect();
        run.stats
            .add_frame(&true_positives(&boxes, &frame.gt), &output.keep);
        run.boxes.push(tracker_boxes(&output, scene));
        bar.set_message(format!("{} tracks", output.tracks.len()));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let reported: usize = run.boxes.iter().map(Vec::len).sum();
    println!("  {label}: {total} frames tracked, {reported} boxes reported");
    if let (Some(digest), Some(path)) = (session.finish_recording()?, record) {
        println!(
            "  recorded {total} frames to {} (outputs SHA-256 {})",
            path.display(),
            autoselect::io::sha256::hex(&digest)
        );
    }
    Ok(run)
}

/// The Kalman baseline through the same code path as `track --tracker
/// kalman --report <report>`.
fn run_kalman(scene: &Scene, report: ReportArg) -> Result<Vec<Vec<TrackerBox>>, CliError> {
    let options = TrackerOptions {
        flags: TrackerFlags {
            report: Some(report),
            ..TrackerFlags::default()
        },
        ..TrackerOptions::default()
    };
    let input = SequenceInput {
        name: scene.name.clone(),
        frames: scene.frames.iter().map(|f| f.detections.clone()).collect(),
        calib: scene.calib.clone(),
    };
    let results = track_sequence(
        TrackerKind::Kalman,
        ObjectClass::Car,
        &options,
        &DataLayout::new(Path::new("")),
        &input,
        None,
        None,
        || {},
    )?;
    let mut out: Vec<Vec<TrackerBox>> = vec![Vec::new(); scene.frames.len()];
    for r in results {
        if let Some(frame) = out.get_mut(r.frame as usize) {
            frame.push(tracker_box(r.track_id, r.bbox2d, r.box3d, r.score));
        }
    }
    Ok(out)
}

fn print_stats(label: &str, s: &SelectionStats) {
    let pct = |a: usize, b: usize| 100.0 * a as f64 / b.max(1) as f64;
    println!(
        "  {label}: {} detections ({} true, {} false positives by 3D IoU >= 0.25); \
         removed {} false positives ({:.1}%), lost {} true positives ({:.1}%)",
        s.detections,
        s.true_positives,
        s.false_positives,
        s.fp_removed,
        pct(s.fp_removed, s.false_positives),
        s.tp_lost,
        pct(s.tp_lost, s.true_positives),
    );
}

pub fn run(args: &DemoArgs) -> Result<(), CliError> {
    if args.frames == 0 {
        return Err(CliError::Usage("--frames must be at least 1".into()));
    }
    let config = SceneConfig {
        seed: args.seed,
        frames: args.frames,
        ..SceneConfig::default()
    };
    let scene = Scene::generate(&config);
    let n_det: usize = scene.frames.iter().map(|f| f.detections.len()).sum();
    let n_gt: usize = scene.frames.iter().map(|f| f.gt.len()).sum();
    println!(
        "scene {}: {} frames, {} ground-truth boxes, {} detections (built in, seeded)",
        scene.name,
        scene.frames.len(),
        n_gt,
        n_det
    );

    println!("AutoSelect ({}):", args.weights.display());
    let auto = run_learned(
        "autoselect",
        &args.weights,
        &scene,
        args.threads,
        args.record.as_deref(),
    )?;
    let baseline = if args.baseline_weights.exists() {
        println!("no selection ({}):", args.baseline_weights.display());
        Some(run_learned(
            "no selection",
            &args.baseline_weights,
            &scene,
            args.threads,
            None,
        )?)
    } else {
        println!(
            "no selection: {} not found, row skipped",
            args.baseline_weights.display()
        );
        None
    };
    let kalman = run_kalman(&scene, ReportArg::Filtered)?;
    // The learned tracker reports the detection boxes it matched (MODEL.md
    // section 6): Kalman with the same kind of box tells the boxes apart
    // from the association.
    let kalman_raw = run_kalman(&scene, ReportArg::Raw)?;

    println!("\nselection:");
    print_stats("autoselect", &auto.stats);
    if let Some(b) = &baseline {
        print_stats("no selection", &b.stats);
    }

    let evaluate = |boxes: Vec<Vec<TrackerBox>>| {
        eval::evaluate(
            &[scene.eval_sequence(boxes)],
            ObjectClass::Car,
            Criterion::Iou3d,
            0.25,
        )
    };
    let mut reports = vec![("AutoSelect".to_string(), evaluate(auto.boxes)?)];
    if let Some(b) = baseline {
        reports.push(("No selection".to_string(), evaluate(b.boxes)?));
    }
    reports.push(("Kalman (AB3DMOT)".to_string(), evaluate(kalman)?));
    reports.push(("Kalman, raw boxes".to_string(), evaluate(kalman_raw)?));
    let rows: Vec<(String, &eval::EvalReport)> =
        reports.iter().map(|(l, r)| (l.clone(), r)).collect();
    println!("\n3D MOT on the demo scene (Car, 3D IoU >= 0.25):\n");
    print!("{}", eval::format_table(&rows));

    println!(
        "\nthroughput: {} frames in {:.3} s = {:.0} frames/s (AutoSelect tracker, {} threads)",
        scene.frames.len(),
        auto.seconds,
        scene.frames.len() as f64 / auto.seconds.max(1e-9),
        if args.threads == 0 {
            rayon::current_num_threads()
        } else {
            args.threads
        }
    );
    Ok(())
}
