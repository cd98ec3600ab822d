//! `autoselect bench`: per-stage latency of the engine on synthetic inputs,
//! like `trtexec` or `onnxruntime_perf_test`. The network stages run the
//! layers of a weights file (or, with `--paper-size`, seeded random weights
//! of the paper's widths built in memory) the way the forward pass runs
//! them: the batched LSTM on the calling thread, PointNet one object per
//! rayon task, ResNet all crops at once, each layer split over the pool. The frame stages run `Model::forward` whole.
//! Timings are wall-clock: min/median/max over `--runs` after `--warmup`.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use autoselect::engine::gnn::{Gnn, GnnScratch, GEOMETRY_WIDTH};
use autoselect::engine::layers::lstm::{Lstm, LstmScratch};
use autoselect::engine::layers::pointnet::{PointNet, PointNetScratch, POINT_WIDTH};
use autoselect::engine::layers::resnet::{ResNet, ResNetScratch, IMAGE_CHANNELS};
use autoselect::engine::layers::{Linear, Params};
use autoselect::engine::model::BOX3D;
use autoselect::engine::synthetic::{model_bytes, Rng, Spec, SyntheticFrame};
use autoselect::engine::weights::TensorFile;
use autoselect::{Branch, Model, NetworkInputs};
use rayon::prelude::*;

use crate::common::{write_json, CliError};

/// Tracklets of the `lstm` stage, with lengths cycling through `1..=5`.
const LSTM_TRACKLETS: usize = 30;
const LSTM_HISTORY: usize = 5;
/// Objects and points of the `pointnet` stage.
const POINTNET_OBJECTS: usize = 20;
const POINTNET_POINTS: usize = 512;
/// Crop side and crop counts of the `resnet_K` stages.
const CROP: usize = 84;
const RESNET_CROPS: [usize; 3] = [1, 8, 24];
/// Nodes per side of the `gnn` stage.
const GNN_NODES: usize = 20;
/// Tracklets and detections of the frame stages.
const FRAME_OBJECTS: usize = 12;
/// Seed of the paper-size weights and of every synthetic input.
const SEED: u64 = 2024;
/// Every stage's name, in the order they run.
const STAGES: [&str; 8] = [
    "lstm",
    "pointnet",
    "resnet_1",
    "resnet_8",
    "resnet_24",
    "gnn",
    "frame_paper",
    "frame_motion",
];

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// Weights whose layers the network stages run and that `frame_motion`
    /// runs whole (with `--paper-size`, only `frame_motion` uses them).
    #[arg(long, default_value = "weights/car_frame.safetensors")]
    pub weights: PathBuf,
    /// Run the network stages and `frame_paper` on seeded random weights of
    /// the paper's widths (D = 128, ResNet-34, L = 4) built in memory.
    #[arg(long)]
    pub paper_size: bool,
    /// Worker threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Timed runs per stage.
    #[arg(long, default_value_t = 20)]
    pub runs: usize,
    /// Untimed runs per stage before the timed ones.
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// Run only these stages (comma-separated names of the table, e.g.
    /// `resnet_1,gnn`); all by default. A stage the weights have no layers
    /// for is still left out.
    #[arg(long, value_delimiter = ',', value_parser = clap::builder::PossibleValuesParser::new(STAGES))]
    pub stages: Vec<String>,
    /// Also write the timings as JSON:
    /// `{"threads": N, "stages": {"<stage>": {"min_ms", "median_ms", "max_ms", "runs"}}}`.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

impl BenchArgs {
    /// Whether the stage `name` is to run.
    fn wants(&self, name: &str) -> bool {
        self.stages.is_empty() || self.stages.iter().any(|s| s == name)
    }
}

/// Timings of one stage in milliseconds.
struct Timing {
    name: String,
    min: f64,
    median: f64,
    max: f64,
    runs: usize,
}

/// Runs `work` `warmup` times untimed, then `runs` times timed.
fn time(name: &str, warmup: usize, runs: usize, mut work: impl FnMut()) -> Timing {
    for _ in 0..warmup {
        work();
    }
    let mut samples: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            work();
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    Timing {
        name: name.to_string(),
        min: samples[0],
        median: samples[runs / 2],
        max: samples[runs - 1],
        runs,
    }
}

/// Runs `work(k, scratch)` for every object `k < count`, one rayon task
/// each, with the running worker's scratch (as the forward pass does).
fn per_object<S: Send>(slots: &[Mutex<S>], count: usize, work: impl Fn(usize, &mut S) + Sync) {
    (0..count).into_par_iter().for_each(|k| {
        let slot = rayon::current_thread_index().unwrap_or(0) % slots.len();
        let mut guard = slots[slot].lock().unwrap_or_else(|p| p.into_inner());
        work(k, &mut guard);
    });
}

fn slots<S: Default>() -> Vec<Mutex<S>> {
    (0..rayon::current_num_threads())
        .map(|_| Mutex::default())
        .collect()
}

/// The network stages the weights file has layers for.
fn network_stages(file: &TensorFile, args: &BenchArgs) -> Result<Vec<Timing>, CliError> {
    let (warmup, runs) = (args.warmup, args.runs);
    let mut params = Params::new(file);
    let mut rng = Rng::new(SEED);
    let mut timings = Vec::new();

    if args.wants("lstm") && params.has("motion3d.lstm.weight_ih_l0") {
        let lstm = Lstm::load(&mut params, "motion3d.lstm", BOX3D)?;
        let boxes = rng.vec_f32(LSTM_TRACKLETS * LSTM_HISTORY * BOX3D, -2.0, 2.0);
        let lengths: Vec<usize> = (0..LSTM_TRACKLETS).map(|i| 1 + i % LSTM_HISTORY).collect();
        let mut scratch = LstmScratch::default();
        let mut out = vec![0.0; LSTM_TRACKLETS * lstm.hidden()];
        timings.push(time("lstm", warmup, runs, || {
            lstm.forward(&boxes, &lengths, LSTM_HISTORY, &mut scratch, &mut out)
        }));
    }

    if args.wants("pointnet") && params.has_prefix("appearance3d.") {
        let net = PointNet::load(&mut params, "appearance3d")?;
        let stride = POINTNET_POINTS * POINT_WIDTH;
        let points = rng.vec_f32(POINTNET_OBJECTS * stride, -2.0, 2.0);
        let width = net.outputs();
        let out: Vec<Mutex<Vec<f32>>> = (0..POINTNET_OBJECTS)
            .map(|_| Mutex::new(vec![0.0; width]))
            .collect();
        let scratch = slots::<PointNetScratch>();
        timings.push(time("pointnet", warmup, runs, || {
            per_object(&scratch, POINTNET_OBJECTS, |k, s| {
                let mut row = out[k].lock().unwrap_or_else(|p| p.into_inner());
                net.forward(&points[k * stride..(k + 1) * stride], s, &mut row);
            })
        }));
    }

    let resnets: Vec<usize> = RESNET_CROPS
        .into_iter()
        .filter(|count| args.wants(&format!("resnet_{count}")))
        .collect();
    if !resnets.is_empty() && params.has_prefix("appearance2d.backbone.") {
        let backbone = ResNet::load(&mut params, "appearance2d.backbone", CROP)?;
        let fc = Linear::load(
            &mut params,
            "appearance2d.fc",
            Some(backbone.outputs()),
            true,
        )?;
        let stride = IMAGE_CHANNELS * CROP * CROP;
        let most = resnets[resnets.len() - 1];
        let crops = rng.vec_f32(most * stride, -2.0, 2.0);
        let mut pooled = vec![0.0; most * backbone.outputs()];
        let mut features = vec![0.0; most * fc.outputs()];
        let mut scratch = ResNetScratch::default();
        for count in resnets {
            let name = format!("resnet_{count}");
            timings.push(time(&name, warmup, runs, || {
                let pooled = &mut pooled[..count * backbone.outputs()];
                backbone.forward(&crops[..count * stride], count, CROP, &mut scratch, pooled);
                fc.forward(pooled, count, &mut features[..count * fc.outputs()]);
            }));
        }
    }

    if !args.wants("gnn") {
        return Ok(timings);
    }
    let model = Model::from_file(file)?;
    let width = model.feature_width();
    let gnn = Gnn::load(&mut params, width, model.version())?;
    let tracklets = rng.vec_f32(GNN_NODES * width, -1.0, 1.0);
    let detections = rng.vec_f32(GNN_NODES * width, -1.0, 1.0);
    let edges = vec![true; GNN_NODES * GNN_NODES];
    // A version-2 GNN also reads the pairs' geometric features.
    let geometry = if gnn.uses_geometry() {
        rng.vec_f32(GNN_NODES * GNN_NODES * GEOMETRY_WIDTH, -1.0, 1.0)
    } else {
        Vec::new()
    };
    let mut affinity = vec![0.0; GNN_NODES * GNN_NODES];
    let mut scratch = GnnScratch::default();
    let mut forward = || {
        gnn.forward(
            &tracklets,
            &detections,
            &edges,
            &geometry,
            &mut scratch,
            &mut affinity,
        )
    };
    forward()?;
    timings.push(time("gnn", warmup, runs, || {
        // Checked once above; the same arguments cannot fail here.
        let _ = forward();
    }));
    Ok(timings)
}

/// `Model::forward` on a synthetic frame of `FRAME_OBJECTS` tracklets and
/// detections at the model's history, point count and crop size; with
/// `cached`, tracklet appearance comes as cached features (as in tracking).
fn frame_stage(
    name: &str,
    model: &Model,
    cached: bool,
    args: &BenchArgs,
) -> Result<Timing, CliError> {
    let config = model.config().clone();
    let frame = SyntheticFrame::random(
        SEED,
        FRAME_OBJECTS,
        FRAME_OBJECTS,
        config.history,
        config.num_points,
        config.crop_size,
    );
    let features = |branch: Branch| -> Option<Vec<f32>> {
        let &(_, _, width) = model.branches().iter().find(|&&(b, _, _)| b == branch)?;
        cached.then(|| Rng::new(SEED + 1).vec_f32(FRAME_OBJECTS * width, -1.0, 1.0))
    };
    let (appearance3d, appearance2d) = (
        features(Branch::Appearance3d),
        features(Branch::Appearance2d),
    );
    let inputs = NetworkInputs {
        trk_appearance3d: appearance3d.as_deref(),
        trk_appearance2d: appearance2d.as_deref(),
        ..frame.inputs()
    };
    let mut ws = model.workspace();
    model.forward(&inputs, &config, &mut ws)?;
    let mut failure = None;
    let timing = time(name, args.warmup, args.runs, || {
        if let Err(error) = model.forward(&inputs, &config, &mut ws) {
            failure.get_or_insert(error);
        }
    });
    match failure {
        Some(error) => Err(error.into()),
        None => Ok(timing),
    }
}

fn print_table(timings: &[Timing], threads: usize) {
    println!("stage            min ms   median ms      max ms   runs   ({threads} threads)");
    for t in timings {
        println!(
            "{:<12} {:>10.3} {:>11.3} {:>11.3} {:>6}",
            t.name, t.min, t.median, t.max, t.runs
        );
    }
}

fn json(timings: &[Timing], threads: usize) -> serde_json::Value {
    let stages: serde_json::Map<String, serde_json::Value> = timings
        .iter()
        .map(|t| {
            (
                t.name.clone(),
                serde_json::json!({
                    "min_ms": t.min,
                    "median_ms": t.median,
                    "max_ms": t.max,
                    "runs": t.runs,
                }),
            )
        })
        .collect();
    serde_json::json!({ "threads": threads, "stages": stages })
}

fn load(path: &Path) -> Result<TensorFile, CliError> {
    Ok(TensorFile::open(path)?)
}

pub fn run(args: &BenchArgs) -> Result<(), CliError> {
    if args.runs == 0 {
        return Err(CliError::Usage("--runs must be at least 1".to_string()));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build()
        .map_err(|e| CliError::Usage(format!("cannot start {} threads: {e}", args.threads)))?;
    let threads = pool.current_num_threads();
    let weights = load(&args.weights)?;
    let timings = pool.install(|| -> Result<Vec<Timing>, CliError> {
        let mut timings = Vec::new();
        if args.paper_size {
            let paper = model_bytes(&Spec::paper(), SEED);
            let file = TensorFile::from_bytes(paper, "paper-size weights")?;
            timings.extend(network_stages(&file, args)?);
            if args.wants("frame_paper") {
                let model = Model::from_file(&file)?;
                timings.push(frame_stage("frame_paper", &model, true, args)?);
            }
        } else {
            timings.extend(network_stages(&weights, args)?);
        }
        if args.wants("frame_motion") {
            let model = Model::from_file(&weights)?;
            timings.push(frame_stage("frame_motion", &model, false, args)?);
        }
        Ok(timings)
    })?;
    print_table(&timings, threads);
    if let Some(path) = &args.json {
        write_json(path, &json(&timings, threads))?;
    }
    Ok(())
}
