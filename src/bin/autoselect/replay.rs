//! `autoselect replay`: re-runs a record's inputs with its weights and
//! config and checks every output bit for bit (exit 0: identical, 1: a
//! divergence, 2: an unreadable or corrupted record or weights mismatch).
//! Prints the SHA-256 of all replayed outputs and the first divergence, if
//! any.

use std::path::PathBuf;
use std::process::ExitCode;

use autoselect::io::record::{first_divergence, OutputFrame, OutputHasher, Record};
use autoselect::io::sha256::hex;
use autoselect::session::{Session, Weights};

use crate::common::CliError;

#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// The record file (written by `demo --record` or `track --record`).
    pub file: PathBuf,
    /// Worker threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Weights to use instead of the path stored in the record; their
    /// SHA-256 must match the record's.
    #[arg(long)]
    pub weights: Option<PathBuf>,
}

pub fn run(args: &ReplayArgs) -> Result<ExitCode, CliError> {
    let bytes = std::fs::read(&args.file).map_err(|source| CliError::Io {
        path: args.file.clone(),
        action: "cannot read",
        source,
    })?;
    let record = Record::parse(&bytes)
        .map_err(|e| CliError::Usage(format!("{}: {e}", args.file.display())))?;
    let settings = &record.settings;
    let path = args
        .weights
        .clone()
        .unwrap_or_else(|| PathBuf::from(&settings.weights_path));
    let weights = Weights::read(&path)?;
    if weights.sha256 != settings.weights_sha256 {
        return Err(CliError::Usage(format!(
            "{}: SHA-256 {} differs from the record's {} (other weights than recorded)",
            path.display(),
            hex(&weights.sha256),
            hex(&settings.weights_sha256)
        )));
    }
    let mut session = Session::new(weights, settings.config.clone(), args.threads)?;
    let mut hasher = OutputHasher::default();
    let mut first = None;
    for (f, (input, expected)) in record.frames.iter().enumerate() {
        let got =
            OutputFrame::from(
                session
                    .step_recorded(input)
                    .map_err(|e| CliError::Tracker {
                        sequence: args.file.display().to_string(),
                        frame: f as u32,
                        source: Box::new(e.into()),
                    })?,
            );
        hasher.add(&got);
        if first.is_none() {
            first = first_divergence(expected, &got).map(|d| (f, d));
        }
    }
    let digest = hasher.finish();
    println!(
        "replayed {} frames of {} (weights {}, threads {})",
        record.frames.len(),
        args.file.display(),
        path.display(),
        if args.threads == 0 {
            rayon::current_num_threads()
        } else {
            args.threads
        }
    );
    if !record.is_checksummed() {
        println!(
            "note: a version-{} record has no checksums over its inputs and config, \
             so a damaged input or config would read as a divergence",
            record.version
        );
    }
    println!("outputs SHA-256: {}", hex(&digest));
    match first {
        None if digest == record.outputs_sha256 => {
            println!("identical: every output matches the record bit for bit");
            Ok(ExitCode::SUCCESS)
        }
        None => {
            println!(
                "DIVERGED: outputs hash differs from the record's {}",
                hex(&record.outputs_sha256)
            );
            Ok(ExitCode::from(1))
        }
        Some((f, d)) => {
            println!("recorded SHA-256: {}", hex(&record.outputs_sha256));
            println!("DIVERGED at frame {f}: {d}");
            Ok(ExitCode::from(1))
        }
    }
}
