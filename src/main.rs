//! The `dpisim` command line (DESIGN.md §6): check, run, geometry, profile, feed, replay,
//! fit-relaxation, estimate.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};

use dpisim::case::{self, LoadedCase};
use dpisim::io::OutputDir;
use dpisim::sim::{Schedule, Simulation};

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
        /// Continue the run from the output folder's checkpoint.bin (written with
        /// output.checkpoint_interval_s > 0): the same case; case.end_time_s may be later.
        #[arg(long)]
        resume: bool,
    },
    /// Export, voxelise and picture the case's device geometry.
    Geometry {
        #[command(flatten)]
        case: CaseArgs,
        /// Write the fluid surface as STL (one solid per patch).
        #[arg(long, value_name = "FILE")]
        stl: Option<PathBuf>,
        /// Mesh size of the STL export, mm (default: the case's cell size).
        #[arg(long, value_name = "MM")]
        stl_resolution_mm: Option<f64>,
        /// Write the STL in binary (4x smaller, but one solid: patch names are lost).
        #[arg(long)]
        stl_binary: bool,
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
    /// Publish a profile as live input samples in real time, as a test bench would.
    Feed(FeedArgs),
    /// Publish a finished run's MCAP recording (DIR/run.mcap) again on the live topics.
    Replay(ReplayArgs),
    /// Fit the paper's eq. (1), Q(t) = Q_max [tanh(t/tau*) + e^(-t/tau*) sum a_i sin(w_i t)], to
    /// a flow rate after a sudden constant pressure drop from rest (a run's series.csv); prints
    /// JSON (an object, or an array for several files) and a summary line per file on stderr.
    FitRelaxation(FitRelaxationArgs),
    /// The paper's analytic estimates for the fines (§3.3, Fig. 10, Appendix C): the floor's
    /// boundary layer (eq. 2), the forces on a fine at rest in it, the 1D residence times.
    Estimate {
        #[command(flatten)]
        case: CaseArgs,
        /// Print the report as JSON instead of tables.
        #[arg(long)]
        json: bool,
        /// A run's output folder: its measured values (summary.json) printed beside the estimates.
        #[arg(long)]
        run: Option<PathBuf>,
    },
    /// Run the headline claims of VALIDATION.md that need a full run (cases/validate/claims.toml) and
    /// check each against its tolerance; exits 1 when one fails.
    Validate(ValidateArgs),
}

#[derive(Args)]
struct ValidateArgs {
    /// The claims file.
    #[arg(default_value = "cases/validate/claims.toml")]
    claims: PathBuf,
    /// Only the claims whose name contains this (repeatable).
    #[arg(long)]
    only: Vec<String>,
    /// Print the claims and their commands; run nothing.
    #[arg(long)]
    list: bool,
    /// Runs at once.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Threads per run (default: the cores divided by --jobs).
    #[arg(long)]
    threads: Option<usize>,
    /// The validation folder (a folder per run, validate.json).
    #[arg(long, default_value = "out/validate")]
    out: PathBuf,
    /// Take a run folder that already completed as it is.
    #[arg(long)]
    reuse: bool,
}

#[derive(Args)]
struct FitRelaxationArgs {
    /// Series CSV(s) with a time_s column (e.g. <out>/series.csv).
    #[arg(required = true)]
    series: Vec<PathBuf>,
    /// The column to fit.
    #[arg(long, default_value = "flow_rate_lpm")]
    column: String,
    /// Number of damped sines (0: tanh only).
    #[arg(long, default_value_t = 1)]
    sines: usize,
    /// Time of the step, s: earlier rows are dropped, t is counted from here.
    #[arg(long, default_value_t = 0.0)]
    from_s: f64,
    /// Last time fitted, s (default: the whole series).
    #[arg(long)]
    to_s: Option<f64>,
    /// PNG of the samples with both fits (all files in one figure).
    #[arg(long, value_name = "FILE")]
    png: Option<PathBuf>,
}

/// `dpisim feed`: the profile is a case file (its [drive]), a profile CSV, or a patient preset
/// (healthy_adult, asthma, copd, child).
#[derive(Args)]
struct FeedArgs {
    /// Case file (.toml), profile CSV (.csv) or patient preset name.
    profile: String,
    /// Override a value of a case file (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Publish on zenoh.
    #[arg(long, conflicts_with = "ros2")]
    zenoh: bool,
    /// Publish on ROS 2 over DDS (std_msgs/Float64MultiArray [time_s, value]; loopback only
    /// unless --ros2-any-network).
    #[arg(long)]
    ros2: bool,
    /// DDS domain of --ros2.
    #[arg(long, default_value_t = 0)]
    ros2_domain: u16,
    /// --ros2: do not restrict the participant to 127.0.0.1.
    #[arg(long)]
    ros2_any_network: bool,
    /// The key (default dpisim/<run>/input/<quantity>); with --ros2 the topic (default
    /// /dpisim/input/<quantity>).
    #[arg(long)]
    key: Option<String>,
    /// The <run> of the default key (default: the case name, else "live").
    #[arg(long)]
    run: Option<String>,
    /// flow_rate (L/min) or pressure_drop (Pa); default: the profile's own quantity.
    #[arg(long, value_parser = ["flow_rate", "pressure_drop"])]
    quantity: Option<String>,
    /// Profile seconds per wall second (1 = real time).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Samples per second of profile time.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// Profile seconds to publish (default: the case's end time, else the profile's length).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long = "endpoint", value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Endpoint to listen on (repeatable; default none).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Seconds to wait for a subscriber before the first sample.
    #[arg(long, default_value_t = 10.0)]
    wait_s: f64,
}

#[derive(Args)]
struct ReplayArgs {
    /// Output folder of a finished run that recorded run.mcap ([output.mcap] enabled = true).
    dir: PathBuf,
    /// Simulated seconds per wall second (1: real time, 0.1: ten times slower).
    #[arg(long, default_value_t = 1.0, conflicts_with = "as_fast_as_possible")]
    speed: f64,
    /// Publish every frame at once, no pacing (stream sinks may then drop frames, counted).
    #[arg(long)]
    as_fast_as_possible: bool,
    /// Publish on zenoh (peer mode, keys dpisim/<run>/..., the payloads of a live run).
    #[arg(long)]
    zenoh: bool,
    /// zenoh endpoint to listen on (repeatable; default tcp/127.0.0.1:0).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// zenoh endpoint to connect to (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Run name in the keys (default: the recorded run's).
    #[arg(long)]
    run_name: Option<String>,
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
            // Beyond the schema: the device must build (an STL must be readable, closed and
            // consistently oriented) and so must the drive (a CSV must parse).
            let device = dpisim::geometry::build(&loaded.case.geometry, &loaded.base_dir)?;
            // The probe points must lie in the device's fluid.
            let mut problems = case::Problems::default();
            loaded.case.output.validate_probes("output", &device, &mut problems);
            if !problems.is_empty() {
                return Err(case::CaseError::Invalid { path: loaded.path.clone(), problems }.into());
            }
            dpisim::profile::build(&loaded.case.drive, &loaded.base_dir)?;
            print!("{}", case::print::resolved_toml(&loaded));
            let schedule = Schedule::for_case(&loaded.case);
            let names: Vec<_> = schedule.stages.iter().map(|s| s.name()).collect();
            let c = &loaded.case.carriers;
            if c.enabled {
                let coupled = loaded.case.fluid.enabled.then(|| loaded.case.fluid.dt_max_s / f64::from(c.substeps));
                // Validation already refused a step the materials do not allow.
                if let Ok(ts) = c.time_step(coupled) {
                    println!(
                        "\n# carriers: DEM step {:.4e} s (from {}); Rayleigh time {:.4e} s, Hertz time {:.4e} s at {} m/s (smallest carrier)",
                        ts.dt_s, ts.source, ts.rayleigh_time_s, ts.hertz_time_s, c.max_impact_speed_m_s
                    );
                }
            }
            println!("\n# ok: {} is valid; stages: {}", loaded.path.display(), names.join(", "));
            Ok(ExitCode::SUCCESS)
        }
        Command::Run { case, out, resume } => run(&load(&case)?, out.as_deref(), resume),
        Command::Geometry { case, stl, stl_resolution_mm, stl_binary, report, png } => {
            let stl = stl.map(|path| StlExport { path, resolution_mm: stl_resolution_mm, binary: stl_binary });
            geometry(&load(&case)?, stl.as_ref(), report, png.as_deref())
        }
        Command::Profile { case, png, rows } => profile(&load(&case)?, png.as_deref(), rows),
        Command::Feed(args) => feed(&args),
        Command::Replay(args) => replay(args),
        Command::FitRelaxation(args) => fit_relaxation(&args),
        Command::Estimate { case, json, run } => estimate(&load(&case)?, json, run.as_deref()),
        Command::Validate(args) => validate(&args),
    }
}

/// `dpisim validate`: runs the claims, prints the table, writes validate.json.
fn validate(args: &ValidateArgs) -> Result<ExitCode> {
    use dpisim::validate;
    let (file, base) = validate::load(&args.claims)?;
    let claims: Vec<validate::Claim> =
        file.claim.into_iter().filter(|c| args.only.is_empty() || args.only.iter().any(|o| c.name.contains(o.as_str()))).collect();
    if claims.is_empty() {
        anyhow::bail!("{}: no claim's name contains any of {:?}", args.claims.display(), args.only);
    }
    if args.list {
        for c in &claims {
            println!("{:<28} {}    # {}", c.name, validate::command_line(&base.join(&c.case), &c.set), c.claim);
        }
        return Ok(ExitCode::SUCCESS);
    }
    let jobs = args.jobs.max(1);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = args.threads.unwrap_or((cores / jobs).max(1));
    let opts = validate::Options { exe: std::env::current_exe()?, out: args.out.clone(), jobs, threads, reuse: args.reuse };
    let results = validate::run(&claims, &base, &opts)?;
    let json = args.out.join("validate.json");
    std::fs::write(&json, serde_json::to_string_pretty(&results)?).with_context(|| json.display().to_string())?;
    println!("{:<28} {:>12} {:>12} {:>9} {:>9}  result", "claim", "measured", "reference", "error", "tolerance");
    for r in &results {
        let value = r.measured.map_or_else(|| "-".to_string(), |v| format!("{v:.6}"));
        let err = r.relative_error.map_or_else(|| "-".to_string(), |e| format!("{:+.2} %", 100.0 * e));
        let verdict = match (&r.error, r.passed) {
            (Some(e), _) => format!("FAIL: {e}"),
            (None, true) => "ok".to_string(),
            (None, false) => "FAIL: outside the tolerance".to_string(),
        };
        println!("{:<28} {value:>12} {:>12} {err:>9} {:>8.1}%  {verdict}", r.name, r.reference, 100.0 * r.tolerance);
    }
    let failed = results.iter().filter(|r| !r.passed).count();
    println!("{} of {} claims hold; results in {}", results.len() - failed, results.len(), json.display());
    Ok(if failed == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// `dpisim fit-relaxation`: eq. (1) fitted to each series.
fn fit_relaxation(args: &FitRelaxationArgs) -> Result<ExitCode> {
    use dpisim::observe::relaxation;
    let to_s = args.to_s.unwrap_or(f64::INFINITY);
    let mut results = vec![];
    for path in &args.series {
        let (t, q) = relaxation::read_series(path, &args.column, args.from_s, to_s)?;
        let fit = relaxation::fit(&t, &q, args.sines).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let e = &fit.eq1;
        let sines: Vec<String> =
            e.frequencies_hz.iter().zip(&e.amplitudes).map(|(f, a)| format!("{f:.0} Hz (a = {a:.3})")).collect();
        eprintln!(
            "{}: tau* = {:.3} ms, Q_max = {:.3} (eq. 1, {} sine(s){}{}; rms {:.2} % of Q_max); tanh only: tau* = {:.3} ms, Q_max = {:.3} (rms {:.2} %); {} samples, t {:.4}-{:.4} s",
            path.display(),
            e.tau_s * 1e3,
            e.q_max,
            e.omegas_rad_s.len(),
            if sines.is_empty() { "" } else { ": " },
            sines.join(", "),
            100.0 * e.rms_residual_rel,
            fit.tanh_only.tau_s * 1e3,
            fit.tanh_only.q_max,
            100.0 * fit.tanh_only.rms_residual_rel,
            fit.samples,
            args.from_s + fit.t_first_s,
            args.from_s + fit.t_last_s,
        );
        let mut json = serde_json::to_value(&fit)?;
        json["series"] = serde_json::json!(path.display().to_string());
        json["column"] = serde_json::json!(args.column);
        json["from_s"] = serde_json::json!(args.from_s);
        json["to_s"] = serde_json::json!(args.to_s);
        json["model"] = serde_json::json!("Q(t) = Q_max [tanh(t/tau) + exp(-t/tau) sum_i a_i sin(w_i t)], t from from_s (eq. 1 of Ponzini et al. 2021)");
        results.push((path.clone(), t, q, fit, json));
    }
    if let Some(png) = &args.png {
        let runs: Vec<_> = results
            .iter()
            .map(|(path, t, q, fit, _)| relaxation::PlotRun {
                label: path.parent().and_then(|p| p.file_name()).unwrap_or(path.as_os_str()).to_string_lossy().into_owned(),
                t,
                q,
                fit,
            })
            .collect();
        relaxation::write_plot_png(&runs, &args.column, png)?;
        eprintln!("plot: {}", png.display());
    }
    let jsons: Vec<_> = results.into_iter().map(|r| r.4).collect();
    let out = if jsons.len() == 1 { jsons.into_iter().next().unwrap_or_default() } else { serde_json::Value::Array(jsons) };
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

/// The drive `dpisim feed` publishes, with the run name and duration a case gives.
fn feed_drive(args: &FeedArgs) -> Result<(dpisim::profile::Drive, Option<String>, Option<f64>)> {
    use dpisim::profile::{self, DriveConfig, DriveMode, PatientConfig, PatientPreset, ProfileConfig};
    let path = Path::new(&args.profile);
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    if ext == "toml" {
        let loaded = case::load(path, &args.overrides)?;
        if matches!(loaded.case.drive.profile, ProfileConfig::Live(_)) {
            anyhow::bail!("{}: drive.profile.kind = \"live\" has no samples to feed; give a case with a profile", path.display());
        }
        let drive = profile::build(&loaded.case.drive, &loaded.base_dir)?;
        return Ok((drive, Some(loaded.case.case.name.clone()), Some(loaded.case.case.end_time_s)));
    }
    if !args.overrides.is_empty() {
        anyhow::bail!("--set applies to a case file only, not to {}", args.profile);
    }
    if ext == "csv" {
        let series = profile::read_csv(path, None)?;
        let description = format!("time series {}", path.display());
        return Ok((profile::Drive::new(profile::Profile::Series(series), default_device(), description), None, None));
    }
    let preset: PatientPreset = serde_json::from_value(serde_json::Value::String(args.profile.clone())).map_err(|_| {
        anyhow::anyhow!("{}: expected a case file (.toml), a profile CSV (.csv) or a patient preset (healthy_adult, asthma, copd, child)", args.profile)
    })?;
    let cfg = DriveConfig {
        mode: DriveMode::Flow,
        profile: ProfileConfig::Patient(PatientConfig { preset, pif_lpm: None, t_peak_s: None, volume_l: None }),
        ..DriveConfig::default()
    };
    Ok((profile::build(&cfg, Path::new("."))?, None, None))
}

fn default_device() -> dpisim::profile::DeviceModel {
    let d = dpisim::profile::DeviceConfig::default();
    dpisim::profile::DeviceModel { resistance_kpa05_min_per_l: d.resistance_kpa05_min_per_l, inertance_pa_s2_per_m3: d.inertance_pa_s2_per_m3 }
}

/// Publishes a profile as live samples (`io::live::feed`).
#[cfg(feature = "zenoh")]
fn feed(args: &FeedArgs) -> Result<ExitCode> {
    use dpisim::profile::Quantity;
    if !args.zenoh && !args.ros2 {
        anyhow::bail!("dpisim feed: choose a transport: --zenoh or --ros2");
    }
    for (name, v) in [("--speed", args.speed), ("--rate-hz", args.rate_hz)] {
        if !(v.is_finite() && v > 0.0) {
            anyhow::bail!("{name}: expected a finite value > 0, found {v}");
        }
    }
    if !(args.wait_s.is_finite() && args.wait_s >= 0.0) {
        anyhow::bail!("--wait-s: expected a finite value >= 0, found {}", args.wait_s);
    }
    let (drive, case_name, case_end_s) = feed_drive(args)?;
    let quantity = match args.quantity.as_deref() {
        Some("flow_rate") => Quantity::FlowRate,
        Some(_) => Quantity::PressureDrop,
        None => drive.native_quantity(),
    };
    let duration_s = args.duration_s.or(case_end_s).unwrap_or_else(|| drive.suggested_duration_s());
    if !(duration_s.is_finite() && duration_s > 0.0) {
        anyhow::bail!("--duration-s: expected a finite value > 0, found {duration_s}");
    }
    let topic = if quantity == Quantity::FlowRate { "flow_rate" } else { "pressure_drop" };
    let run = args.run.clone().or(case_name).unwrap_or_else(|| "live".into());
    let key = match (&args.key, args.ros2) {
        (Some(key), _) => key.clone(),
        (None, true) => format!("/dpisim/input/{topic}"),
        (None, false) => format!("dpisim/{run}/input/{topic}"),
    };
    let opts = dpisim::io::live::feed::FeedOptions {
        key: key.clone(),
        quantity,
        speed: args.speed,
        rate_hz: args.rate_hz,
        duration_s,
        session: dpisim::case::ZenohConfig { enabled: true, listen: args.listen.clone(), connect: args.connect.clone(), ..Default::default() },
        wait_for_subscriber: std::time::Duration::from_secs_f64(args.wait_s),
    };
    eprintln!("dpisim feed: {} as {} on {key}, {duration_s} s at {} Hz, speed {}", drive.description(), quantity.name(), args.rate_hz, args.speed);
    let report = if args.ros2 { feed_ros2(&drive, &opts, args)? } else { dpisim::io::live::feed::feed(&drive, &opts)? };
    if !report.subscriber_matched {
        eprintln!("dpisim feed: warning: no subscriber matched {key} within {} s; the samples went out to nobody", args.wait_s);
    }
    let json = serde_json::json!({ "key": key, "samples": report.samples, "wall_time_s": report.wall_time_s, "subscriber_matched": report.subscriber_matched });
    println!("{json}");
    Ok(ExitCode::SUCCESS)
}

#[cfg(all(feature = "zenoh", feature = "ros2"))]
fn feed_ros2(drive: &dpisim::profile::Drive, opts: &dpisim::io::live::feed::FeedOptions, args: &FeedArgs) -> Result<dpisim::io::live::feed::FeedReport> {
    let cfg = dpisim::case::Ros2Config { domain_id: args.ros2_domain, loopback_only: !args.ros2_any_network, ..Default::default() };
    Ok(dpisim::io::live::feed::feed_ros2(drive, opts, &cfg)?)
}

#[cfg(all(feature = "zenoh", not(feature = "ros2")))]
fn feed_ros2(_: &dpisim::profile::Drive, _: &dpisim::io::live::feed::FeedOptions, _: &FeedArgs) -> Result<dpisim::io::live::feed::FeedReport> {
    anyhow::bail!("dpisim feed --ros2: not in this build (built without the `ros2` cargo feature)")
}

#[cfg(not(feature = "zenoh"))]
fn feed(args: &FeedArgs) -> Result<ExitCode> {
    // A bad profile is still named first.
    feed_drive(args)?;
    anyhow::bail!("dpisim feed: not in this build (built without the `zenoh` cargo feature)")
}

/// Reads DIR/run.mcap whole (refusing a truncated or corrupt file before publishing anything),
/// then publishes its frames paced by simulated time; prints a JSON report.
fn replay(args: ReplayArgs) -> Result<ExitCode> {
    use dpisim::io::replay::{self, Pace};
    let pace = if args.as_fast_as_possible { Pace::AsFastAsPossible } else { Pace::Speed(args.speed) };
    if !(args.speed.is_finite() && args.speed > 0.0) {
        anyhow::bail!("--speed: expected a number > 0, found {}", args.speed);
    }
    if !args.zenoh {
        anyhow::bail!("nothing to publish on: give --zenoh (the sink this build replays to)");
    }
    let recording = replay::read(&args.dir)?;
    let run_name = args.run_name.unwrap_or_else(|| recording.run_name.clone());
    let mut cfg = dpisim::case::ZenohConfig { enabled: true, connect: args.connect, ..Default::default() };
    if !args.listen.is_empty() {
        cfg.listen = args.listen;
    }
    let mut sinks = replay::zenoh_sinks(&cfg, &run_name)?;
    eprintln!("dpisim replay: {} ({} frames, {} messages) as dpisim/{run_name}", recording.path.display(), recording.frames.len(), recording.messages);
    let report = replay::replay(&recording.frames, &mut sinks, pace);
    let stats = sinks.finish();
    let errors: u64 = stats.iter().map(|s| s.write_errors).sum();
    let sinks: Vec<_> = stats
        .iter()
        .map(|s| serde_json::json!({"sink": s.name, "frames_sent": s.frames_sent, "frames_dropped": s.frames_dropped,
            "write_errors": s.write_errors, "first_error": s.first_error}))
        .collect();
    let achieved = if report.wall_s > 0.0 { report.sim_span_s / report.wall_s } else { f64::INFINITY };
    let out = serde_json::json!({
        "recording": recording.path, "run_name": run_name, "case_name": recording.case_name,
        "frames": report.frames, "messages": recording.messages, "sim_span_s": report.sim_span_s,
        "wall_s": report.wall_s, "speed": if args.as_fast_as_possible { serde_json::Value::Null } else { args.speed.into() },
        "achieved_speed": if achieved.is_finite() { achieved.into() } else { serde_json::Value::Null }, "sinks": sinks,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    if errors > 0 {
        eprintln!("dpisim replay: {errors} frame(s) could not be published (see first_error)");
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

fn load(args: &CaseArgs) -> Result<LoadedCase> {
    Ok(case::load(&args.case, &args.overrides)?)
}

/// Runs a case.
fn run(loaded: &LoadedCase, out: Option<&Path>, resume: bool) -> Result<ExitCode> {
    let mut sim = Simulation::new(&loaded.case, &loaded.base_dir)?;
    let dir = out.map(Path::to_path_buf).unwrap_or_else(|| loaded.case.output_dir());
    let out = OutputDir::create(&dir)?;
    let names: Vec<_> = sim.schedule().stages.iter().map(|s| s.name()).collect();
    eprintln!("dpisim run: {} (stages: {}) -> {}", loaded.case.case.name, names.join(", "), dir.display());
    if resume {
        sim.resume(&out)?;
        eprintln!("dpisim run: resumed from {} at t = {} s", out.file(dpisim::sim::checkpoint::FILE).display(), sim.clock.time_s);
    }
    // Ctrl-C (or SIGTERM, SIGHUP): a clean stop at the next output row, with summary.json and a
    // checkpoint when they are on; a second one ends the process at once.
    let signalled = std::sync::atomic::AtomicBool::new(false);
    let handler = ctrlc::set_handler(move || {
        if signalled.swap(true, std::sync::atomic::Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("dpisim run: stopping at the next output row (signal again to quit at once)");
        dpisim::sim::request_stop();
    });
    if let Err(e) = handler {
        eprintln!("warning: no signal handler ({e}): Ctrl-C ends the run at once, without summary.json");
    }
    let bar = progress(&mut sim);
    let summary = sim.run(&out);
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    let summary = summary?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    // The shell's code for a run ended by a signal (128 + SIGINT), after a clean stop.
    let by_signal = summary.get("stop_reason").is_some_and(|r| r == "signal");
    Ok(if by_signal { ExitCode::from(130) } else { ExitCode::SUCCESS })
}

/// The progress of `dpisim run` on stderr: a bar with the simulated time, flow rate, pressure drop
/// and fluid steps on a terminal; otherwise (a log file) a line every `DPISIM_PROGRESS_S` seconds
/// of wall time (default 60) with the same and an estimate of the time left at the run's mean
/// pace so far (a fluid step shrinks as the flow speeds up, so the estimate is low on a ramp).
fn progress(sim: &mut Simulation) -> Option<indicatif::ProgressBar> {
    use std::io::IsTerminal;
    let started = std::time::Instant::now();
    let status = |p: &dpisim::sim::RowProgress| {
        let steps = if p.fluid_steps > 0 { format!(", {} fluid steps", p.fluid_steps) } else { String::new() };
        format!(
            "t {:.4} of {} s, Q {:.2} L/min, dp {:.0} Pa{steps}",
            p.time_s,
            p.end_time_s,
            dpisim::profile::m3_s_to_lpm(p.flow_rate_m3_s),
            p.pressure_drop_pa
        )
    };
    if std::io::stderr().is_terminal() {
        let bar = indicatif::ProgressBar::new(1);
        // ETA before the message, which is cut to the terminal's width.
        let style = indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:20}] {percent:>3}% ETA {eta} {wide_msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> ");
        bar.set_style(style);
        let shown = bar.clone();
        sim.on_row(Box::new(move |p| {
            shown.set_length(p.last_row.max(1));
            shown.set_position(p.row);
            shown.set_message(status(p));
        }));
        Some(bar)
    } else {
        let every_s = std::env::var("DPISIM_PROGRESS_S").ok().and_then(|v| v.parse::<f64>().ok()).filter(|v| *v > 0.0).unwrap_or(60.0);
        let mut next_line_s = every_s;
        let mut first: Option<(f64, f64)> = None;
        sim.on_row(Box::new(move |p| {
            let wall = started.elapsed().as_secs_f64();
            let (t0, w0) = *first.get_or_insert((p.time_s, wall));
            if wall < next_line_s || p.row == p.last_row {
                return;
            }
            next_line_s = wall + every_s;
            let left = if p.time_s > t0 {
                format!(", about {:.0} s left at this pace", (wall - w0) * (p.end_time_s - p.time_s) / (p.time_s - t0))
            } else {
                String::new()
            };
            eprintln!("dpisim run: {} ({:.1} %), wall {wall:.0} s{left}", status(p), 100.0 * p.time_s / p.end_time_s);
        }));
        None
    }
}

/// Prints the drive over time (both quantities, the other one through the device model), the
/// dose-protector trigger time, and plots it.
fn profile(loaded: &LoadedCase, png: Option<&Path>, rows: usize) -> Result<ExitCode> {
    if matches!(loaded.case.drive.profile, dpisim::profile::ProfileConfig::Live(_)) {
        anyhow::bail!("{}: drive.profile.kind = \"live\": the profile arrives while the run goes; nothing to tabulate", loaded.path.display());
    }
    let drive = dpisim::profile::build(&loaded.case.drive, &loaded.base_dir)?;
    let t_end = drive.suggested_duration_s();
    let threshold_pa = loaded.case.dose_protector.trigger_pressure_drop_pa;
    let trigger = drive.trigger_time_s(threshold_pa, t_end);
    println!("# {}", drive.description());
    println!("# native quantity: {:?}; the other from dp = (R Q)^2 + I dQ/dt, R = {} kPa^0.5 min/L, I = {} Pa s^2/m^3",
        drive.native_quantity(), drive.device().resistance_kpa05_min_per_l, drive.device().inertance_pa_s2_per_m3);
    println!("{:>10} {:>18} {:>16}", "time_s", "pressure_drop_kpa", "flow_rate_lpm");
    for (t, dp_pa, q_lpm) in dpisim::profile::table(&drive, t_end, rows.max(2)) {
        println!("{t:>10.4} {:>18.4} {q_lpm:>16.3}", dp_pa / 1000.0);
    }
    match trigger {
        Some(t) => println!("dose protector trigger ({threshold_pa} Pa) reached at t = {:.2} ms", t * 1e3),
        None => println!("dose protector trigger ({threshold_pa} Pa) not reached within {t_end} s"),
    }
    let png = png.map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from(format!("{}_profile.png", loaded.case.case.name)));
    dpisim::profile::write_plot_png(&drive, t_end, Some((threshold_pa, trigger)), &png)?;
    println!("plot: {}", png.display());
    Ok(ExitCode::SUCCESS)
}

/// Prints the analytic estimates of `dpisim::observe::estimate` as tables, or as JSON.
fn estimate(loaded: &LoadedCase, json: bool, run: Option<&Path>) -> Result<ExitCode> {
    if matches!(loaded.case.drive.profile, dpisim::profile::ProfileConfig::Live(_)) {
        anyhow::bail!("{}: drive.profile.kind = \"live\": the profile arrives while the run goes; nothing to estimate", loaded.path.display());
    }
    let mut drive = dpisim::profile::build(&loaded.case.drive, &loaded.base_dir)?;
    drive.extend_horizon(loaded.case.case.end_time_s.max(drive.suggested_duration_s()));
    let r = dpisim::observe::estimate::estimate(&loaded.case, &drive);
    let beside = match run {
        Some(dir) => {
            let path = dir.join("summary.json");
            let text = std::fs::read_to_string(&path).with_context(|| format!("--run: {}", path.display()))?;
            let summary: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("--run: {} is not JSON", path.display()))?;
            Some(dpisim::observe::estimate::beside_run(&r, &summary, loaded.case.geometry.cell_size_mm))
        }
        None => None,
    };
    if json {
        let mut value = serde_json::to_value(&r)?;
        if let Some(beside) = &beside {
            value["beside_run"] = serde_json::to_value(beside)?;
        }
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(ExitCode::SUCCESS);
    }
    let ms = |t: Option<f64>| t.map_or_else(|| "-".to_string(), |t| format!("{:.1}", t * 1e3));
    println!("# {} ({}): {}", r.case_name, r.device, r.drive);
    println!("# air {} kg/m^3, {} Pa s; fine d = {} um, {} kg/m^3; |g| = {} m/s^2 ({} m/s^2 into the floor)",
        r.air_density_kg_m3, r.air_viscosity_pa_s, r.fine_diameter_um, r.fine_density_kg_m3, r.gravity_m_s2, r.gravity_into_floor_m_s2);
    println!("dose protector: {}, trigger {} Pa reached at {} ms (paper's experiments: 45 ms)",
        if r.dose_protector_enabled { "on" } else { "off" }, r.trigger_pressure_drop_pa, ms(r.trigger_time_s));
    if let Some(rig) = &r.rig {
        println!();
        println!("## Boundary layer on the chamber floor at the cup centre (eq. 2), v_inf = Q / ({} x {} x {} mm^2), x = {} mm",
            rig.inlet_count, rig.inlet_width_mm, rig.inlet_height_mm, rig.floor_length_mm);
        println!("{:>10} {:>10} {:>10} {:>10} {:>12}", "t_ms", "Q_lpm", "v_inf_m_s", "Re_x", "delta_um");
        let layer = |label: String, l: &dpisim::observe::estimate::LayerRow| {
            let delta = l.thickness_um.map_or_else(|| "inf".to_string(), |d| format!("{d:.0}"));
            println!("{label:>10} {:>10.2} {:>10.2} {:>10.0} {delta:>12}", l.flow_rate_lpm, l.free_stream_m_s, l.reynolds_x);
        };
        for l in &rig.boundary_layer {
            layer(format!("{:.1}", l.time_s * 1e3), l);
        }
        layer("plateau".to_string(), &rig.plateau);
        layer("paper w".to_string(), &rig.plateau_paper_inlet_width);
        println!("(plateau at t = {} s; 'paper w': the paper's 1.5 mm inlet width on the rig's other dimensions; paper: ~{} um at 60 L/min)",
            rig.plateau.time_s, rig.paper.boundary_layer_60lpm_um);
        println!();
        println!("## A fine at rest on the cup's top (Fig. 10 d): drag 1.7009 * 3 pi mu d v(d/2), lift 0.576 rho G^2 d^4, weight {:.3e} N",
            rig.fine_at_rest.first().map_or(0.0, |f| f.weight_n));
        println!("{:>10} {:>12} {:>12} {:>12} {:>12} {:>10} {:>10} {:>6}", "t_ms", "v(d/2)_m_s", "G_1_s", "drag_N", "lift_N", "drag/W", "lift/W", "lifts");
        for f in &rig.fine_at_rest {
            println!("{:>10.1} {:>12.4} {:>12.0} {:>12.3e} {:>12.3e} {:>10.1} {:>10.3} {:>6}", f.time_s * 1e3, f.speed_at_centre_m_s,
                f.wall_shear_rate_1_s, f.drag_n, f.lift_n, f.drag_over_weight, f.lift_over_weight, if f.air_lifts_it { "yes" } else { "no" });
        }
        println!("drag exceeds the weight from {} ms; lift exceeds it from {} ms (adhesion not estimated)",
            ms(rig.drag_exceeds_weight_from_s), ms(rig.lift_exceeds_weight_from_s));
        println!();
        println!("## 1D residence time to the outlet {} mm above the floor (Appendix C), Schiller-Naumann drag, tau_p = {:.1} us",
            rig.outlet_height_mm, rig.fine_relaxation_time_s * 1e6);
        println!("{:>6} {:>18} {:>10} {:>10} {:>10} {:>10} {:>10}  paper", "v_inf", "release", "t_rel_ms", "exit_ms", "exit_bl_ms", "resid_ms", "delay_ms");
        for row in &rig.residence {
            let release = match row.release {
                dpisim::observe::estimate::Release::InhalationStart => "t = 0",
                dpisim::observe::estimate::Release::ProtectorOpening => "protector opens",
            };
            let mark = if row.is_case_release { "*" } else { " " };
            println!("{:>6} {:>17}{mark} {:>10.1} {:>10} {:>10} {:>10} {:>10}  {}", format!("x{}", row.attenuation), release,
                row.release_time_s * 1e3, ms(row.exit_time_s), ms(row.exit_time_with_boundary_layer_s),
                ms(row.residence_time_with_boundary_layer_s), row.boundary_layer_delay_ms.map_or_else(|| "-".to_string(), |d| format!("{d:.2}")), row.paper);
        }
        let p = &rig.paper;
        println!("(* the case's own release; exit times from the start of the inhalation. Paper: measured emission peak {}-{} ms with the protector, simulated ~{} ms without)",
            p.measured_emission_peak_with_protector_ms[0], p.measured_emission_peak_with_protector_ms[1], p.simulated_emission_peak_without_protector_ms);
    }
    if let (Some(rows), Some(dir)) = (&beside, run) {
        println!();
        println!("## Beside the run in {} (summary.json)", dir.display());
        println!("{:<48} {:>5} {:>10} {:>10}  note", "quantity", "unit", "estimate", "simulated");
        let value = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.1}"));
        for b in rows {
            println!("{:<48} {:>5} {:>10} {:>10}  {}", b.quantity, b.unit, value(b.estimate), value(b.simulated), b.note);
        }
    }
    println!();
    for what in &r.not_estimated {
        println!("not estimated: {what}");
    }
    Ok(ExitCode::SUCCESS)
}

/// Exports the device surface as STL and/or voxelises it at the case's cell size, printing the
/// report and writing the three mid-plane sections as PNG.
/// What `dpisim geometry --stl` writes.
struct StlExport {
    path: PathBuf,
    resolution_mm: Option<f64>,
    binary: bool,
}

fn geometry(loaded: &LoadedCase, stl: Option<&StlExport>, report: bool, png: Option<&Path>) -> Result<ExitCode> {
    if stl.is_none() && !report && png.is_none() {
        anyhow::bail!("nothing to do: give --stl FILE, --report and/or --png FILE");
    }
    let cfg = &loaded.case.geometry;
    let device = dpisim::geometry::build(cfg, &loaded.base_dir)?;
    if let Some(export) = stl {
        let resolution_mm = export.resolution_mm.unwrap_or(cfg.cell_size_mm);
        if !(resolution_mm.is_finite() && resolution_mm > 0.0) {
            anyhow::bail!("--stl-resolution-mm: expected a value > 0, found {resolution_mm}");
        }
        let started = std::time::Instant::now();
        let mesh = device.surface_mesh(resolution_mm * 1e-3)?;
        if export.binary {
            mesh.write_binary(&export.path)?;
        } else {
            mesh.write_ascii_multi_solid(&export.path)?;
        }
        println!("stl: {} ({} triangles, mesh size {resolution_mm} mm, metres, {:.1} s)",
            export.path.display(), mesh.triangles.len(), started.elapsed().as_secs_f64());
    }
    if report || png.is_some() {
        let started = std::time::Instant::now();
        let voxels = device.voxelise(cfg.cell_size_mm * 1e-3)?;
        let elapsed = started.elapsed().as_secs_f64();
        if report {
            print!("{}", voxels.report());
            println!("voxelised in {elapsed:.2} s");
        }
        let png = png.map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from(format!("{}_sections.png", loaded.case.case.name)));
        voxels.write_sections_png(&png)?;
        println!("sections: {}", png.display());
    }
    Ok(ExitCode::SUCCESS)
}
