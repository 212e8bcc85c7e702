//! The `dpisim` command line (DESIGN.md §6): check, run, geometry, profile.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::{Args, Parser, Subcommand};

use dpisim::case::{self, LoadedCase};
use dpisim::sim::Schedule;

#[derive(Parser)]
#[command(name = "dpisim", version, about = "Live CFD-DEM simulator of dry powder inhalers")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The case file and its command-line overrides, shared by every verb.
#[derive(Args)]
struct CaseArgs {
    /// Case file (TOML).
    case: PathBuf,
    /// Override a case value: --set drive.profile.q_max_lpm=80 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
}

#[derive(Subcommand)]
enum Command {
    /// Validate a case and print it resolved, every default shown (units in the key names).
    Check {
        #[command(flatten)]
        case: CaseArgs,
    },
    /// Run a case; results go to the output folder (summary.json, series.csv, ...).
    Run {
        #[command(flatten)]
        case: CaseArgs,
        /// Output folder (default: output.dir, or out/<case name>).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Export, voxelise and picture the case's device geometry.
    Geometry {
        #[command(flatten)]
        case: CaseArgs,
        /// Write the fluid surface as STL (one solid per patch).
        #[arg(long, value_name = "FILE")]
        stl: Option<PathBuf>,
        /// Mesh size of the STL export, mm (default: half the case's cell size).
        #[arg(long, value_name = "MM")]
        stl_resolution_mm: Option<f64>,
        /// Voxelise at the case's cell size and print cell counts, volume and patch areas.
        #[arg(long)]
        report: bool,
        /// PNG of three mid-plane sections (with --report; default <case name>_sections.png).
        #[arg(long, value_name = "FILE")]
        png: Option<PathBuf>,
    },
    /// Print and plot the inhalation drive and the dose-protector trigger time.
    Profile {
        #[command(flatten)]
        case: CaseArgs,
        /// PNG of pressure drop and flow rate over time (default <case name>_profile.png).
        #[arg(long, value_name = "FILE")]
        png: Option<PathBuf>,
        /// Number of rows of the printed table.
        #[arg(long, default_value_t = 15)]
        rows: usize,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match dispatch(cli.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn dispatch(command: Command) -> Result<ExitCode> {
    match command {
        Command::Check { case } => {
            let loaded = load(&case)?;
            print!("{}", case::print::resolved_toml(&loaded));
            let schedule = Schedule::for_case(&loaded.case);
            let names: Vec<_> = schedule.stages.iter().map(|s| s.name()).collect();
            println!("\n# ok: {} is valid; stages: {}", loaded.path.display(), names.join(", "));
            Ok(ExitCode::SUCCESS)
        }
        Command::Run { case, out } => run(&load(&case)?, out.as_deref()),
        Command::Geometry { case, stl, stl_resolution_mm, report, png } => {
            geometry(&load(&case)?, stl.as_deref(), stl_resolution_mm, report, png.as_deref())
        }
        Command::Profile { case, png, rows } => profile(&load(&case)?, png.as_deref(), rows),
    }
}

fn load(args: &CaseArgs) -> Result<LoadedCase> {
    Ok(case::load(&args.case, &args.overrides)?)
}

/// Refuses, naming every missing stage, until the stages the case needs exist.
fn run(loaded: &LoadedCase, out: Option<&Path>) -> Result<ExitCode> {
    let schedule = Schedule::for_case(&loaded.case);
    let missing = schedule.missing();
    if !missing.is_empty() {
        eprintln!("dpisim run: cannot run {}: this build lacks stages the case needs:", loaded.path.display());
        for (stage, why) in &missing {
            eprintln!("  - {stage}: {why}");
        }
        eprintln!("nothing was computed and no output was written.");
        return Ok(ExitCode::from(2));
    }
    let dir = out.map(Path::to_path_buf).unwrap_or_else(|| loaded.case.output_dir());
    bail!("no stage combination of this build runs on its own yet (output folder would be {})", dir.display())
}
fn geometry(_l: &LoadedCase, _s: Option<&Path>, _r: Option<f64>, _rep: bool, _p: Option<&Path>) -> Result<ExitCode> { todo!() }
fn profile(_l: &LoadedCase, _p: Option<&Path>, _r: usize) -> Result<ExitCode> { todo!() }
