//! `autoselect verify`: run the engine on golden cases exported from
//! PyTorch and print, per expected output, the largest error against its
//! tolerance.

use std::path::PathBuf;
use std::process::ExitCode;

use autoselect::io::case::{self, Case};
use autoselect::Model;

use crate::common::CliError;

#[derive(clap::Args)]
pub struct Args {
    /// Weights file (safetensors following MODEL.md).
    #[arg(long)]
    weights: PathBuf,
    /// One or more case files (section 8 of MODEL.md).
    #[arg(long = "case", required = true)]
    cases: Vec<PathBuf>,
}

pub fn run(args: &Args) -> Result<ExitCode, CliError> {
    let model = Model::load(&args.weights)?;
    let mut ws = model.workspace();
    let mut all_passed = true;
    for path in &args.cases {
        let case = Case::load(path)?;
        let report = case::verify(&model, &case, &mut ws)?;
        println!("{}", path.display());
        println!(
            "  {:<22} {:<14} {:>13}  {:<22} result",
            "output", "shape", "max abs err", "tolerance"
        );
        for check in &report.checks {
            let error = if check.tolerance == "exact" {
                format!("{} diff", check.max_abs_error)
            } else {
                format!("{:.3e}", check.max_abs_error)
            };
            println!(
                "  {:<22} {:<14} {:>13}  {:<22} {}",
                check.name,
                format!("{:?}", check.shape),
                error,
                check.tolerance,
                if check.passed { "pass" } else { "FAIL" }
            );
        }
        if report.checks.is_empty() {
            println!("  (the case holds no expected outputs)");
        }
        all_passed &= report.passed();
    }
    println!(
        "{}",
        if all_passed {
            "all outputs within tolerance"
        } else {
            "verification FAILED"
        }
    );
    Ok(if all_passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
