//! The `autoselect` command-line tool: one subcommand per file.

mod bench;
mod common;
mod demo;
mod eval;
mod plot;
mod replay;
mod selection_report;
mod sweep;
mod track;
mod verify;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "autoselect",
    version,
    about = "AutoSelect + GNN 3D multi-object tracking on the CPU"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Track the built-in synthetic scene with the shipped weights and
    /// compare AutoSelect, no selection and the Kalman baseline.
    Demo(demo::DemoArgs),
    /// Run a tracker over a seqmap's sequences and write KITTI tracking results.
    Track(track::TrackArgs),
    /// Evaluate KITTI tracking results (AB3DMOT 3D-MOT protocol: sAMOTA, AMOTA, CLEAR MOT).
    Eval(eval::EvalArgs),
    /// Run a tracker at several detection score thresholds and evaluate each.
    Sweep(sweep::SweepArgs),
    /// Check the engine against golden cases exported from PyTorch
    /// (exit 0: all within tolerance, 1: some output off, 2: malformed file).
    Verify(verify::Args),
    /// Draw a figure as PNG or SVG: the selection per frame (Fig. 6),
    /// bird's-eye-view tracks, or the confidence sweep.
    Plot(plot::PlotArgs),
    /// Per-stage latency of the engine on synthetic inputs (min/median/max
    /// over repeated runs), optionally as JSON.
    Bench(bench::BenchArgs),
    /// Re-run a record (`--record`) and check every output bit for bit
    /// (exit 0: identical, 1: diverged, 2: unreadable record).
    Replay(replay::ReplayArgs),
    /// The paper's selection measure of a `track --dump-selection` file:
    /// share of false-positive detections removed and recall points lost.
    SelectionReport(selection_report::SelectionReportArgs),
}

fn main() -> ExitCode {
    let outcome = match Cli::parse().command {
        Command::Demo(args) => demo::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Bench(args) => bench::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Replay(args) => replay::run(&args),
        Command::Track(args) => track::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Eval(args) => eval::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Sweep(args) => sweep::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Verify(args) => verify::run(&args),
        Command::Plot(args) => plot::run(&args).map(|()| ExitCode::SUCCESS),
        Command::SelectionReport(args) => selection_report::run(&args).map(|()| ExitCode::SUCCESS),
    };
    outcome.unwrap_or_else(|error| {
        // The messages already carry their causes (file, line, field).
        eprintln!("error: {error}");
        ExitCode::from(2)
    })
}
