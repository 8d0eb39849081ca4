//! `formation simulate`: the closed loop offline into a run directory, its trace closed on
//! every path (Ctrl-C and SIGTERM included, exit status 130), the summary printed.

use std::path::Path;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};
use formation::mission::Mission;
use formation::record::{TraceFile, TraceMetadata, TraceRow, TraceSettings, TraceSink, TraceWriter};
use formation::simulate::{self, SimulateError, SimulationOptions};
use formation::summary::{new_run_id, Summary};
use formation_sitl::disturbance::Disturbance;

use super::{load, print_summary, shutdown};
use crate::{cli, out_dir};

/// `simulate MISSION`: 0 done, 130 stopped by a signal (the trace then holds what was
/// simulated), 1 an error.
pub fn run(args: cli::SimulateArgs) -> Result<ExitCode> {
    let mission = load(&args.mission)?;
    let options = simulation_options(&args, &mission)?;
    let trace_rate_hz = args.trace.trace_rate_hz;
    formation::record::check_trace_rate(trace_rate_hz, 1.0 / options.dt_s, "the step rate 1/dt")?;
    let out_dir = out_dir::prepare(args.out.as_deref(), &mission.name, "simulate", args.force)?;
    let out = out_dir.path.clone();

    let run_id = new_run_id();
    let settings = TraceSettings {
        format: args.trace.trace_format.unwrap_or_default(),
        rate_hz: trace_rate_hz,
        wrench: true,
        truth: !options.world.is_exact(),
        networks: mission.has_networks(),
    };
    let started = std::time::Instant::now();
    let mut summary = if args.no_trace {
        simulate::run(&mission, &options, None::<&mut TraceWriter<std::io::Sink>>)
            .inspect_err(|_| out_dir::remove_if_empty(&out_dir))
            .context("simulation failed")?
    } else {
        let metadata = TraceMetadata {
            run_id: run_id.clone(),
            mission: mission.name.clone(),
            source: "simulate".to_owned(),
            guidance: options.guidance.to_string(),
            trace_rate_hz,
        };
        match simulate_traced(&mission, &options, &out, &settings, &metadata)? {
            Ok(summary) => summary,
            Err(interrupted) => {
                eprintln!("error: {interrupted}");
                return Ok(ExitCode::from(130));
            }
        }
    };
    let elapsed = started.elapsed();
    summary.run_id = run_id;
    summary.trace_format = if args.no_trace { "none".to_owned() } else { settings.format.to_string() };
    if let Some(rate_hz) = trace_rate_hz {
        summary.settings.other.insert("trace_rate_hz".to_owned(), serde_json::json!(rate_hz));
    }
    let summary_path = out.join("summary.json");
    std::fs::write(&summary_path, summary.to_json()?).with_context(|| format!("writing {}", summary_path.display()))?;
    print_summary(&summary);
    println!("\nwrote {} in {:.2} s", out.display(), elapsed.as_secs_f64());
    if args.report {
        let written = formation::report::write_report(&out, &formation::report::ReportOptions::default())?;
        println!("report: {} files", written.len());
    }
    Ok(ExitCode::SUCCESS)
}

/// The mission's own settings, overridden by those given on the command line, checked.
fn simulation_options(args: &cli::SimulateArgs, mission: &Mission) -> Result<SimulationOptions> {
    let mut options = SimulationOptions::from_mission(mission);
    options.guidance = args.guidance.unwrap_or(options.guidance);
    options.actuators = args.actuators.unwrap_or(options.actuators);
    options.switching = args.switching.unwrap_or(options.switching);
    options.duration_s = args.duration.unwrap_or(options.duration_s);
    options.check_duration()?;
    if args.no_disturbance {
        options.disturbance = Disturbance::None;
    }
    let ids: Vec<u8> = mission.vehicles.iter().map(|v| v.id).collect();
    options.world = formation::world_file::load_for(args.world.as_deref(), &ids)?;
    options.world_name = args.world.as_ref().map(|path| path.display().to_string());
    let faults = args.link.faults();
    if args.rate_hz.is_some() || !faults.is_perfect() {
        let link = simulate::LinkModel { rate_hz: args.rate_hz.unwrap_or(mission.guidance.rate_hz), faults };
        link.validate(options.dt_s)?;
        options.link = Some(link);
    }
    Ok(options)
}

/// The closed loop with its trace in `out`, closed on every path (a Parquet file is readable
/// only once closed), and a provisional `summary.json` beside it from the start.
/// `Ok(Err(message))` when Ctrl-C or SIGTERM stopped it: the trace then holds the steps
/// simulated so far.
fn simulate_traced(
    mission: &Mission,
    options: &SimulationOptions,
    out: &Path,
    settings: &TraceSettings,
    metadata: &TraceMetadata,
) -> Result<std::result::Result<Summary, String>> {
    let stop = shutdown::flag()?;
    let mut file = TraceFile::create(out, settings, metadata)
        .with_context(|| format!("creating {}", out.join(settings.format.file_name()).display()))?;
    // Replaced at the end; until then what `report` needs to read a killed run's trace.
    let mut provisional = simulate::provisional_summary(mission, options);
    provisional.run_id = metadata.run_id.clone();
    provisional.trace_format = settings.format.to_string();
    if let Some(rate_hz) = metadata.trace_rate_hz {
        provisional.settings.other.insert("trace_rate_hz".to_owned(), serde_json::json!(rate_hz));
    }
    let summary_path = out.join("summary.json");
    std::fs::write(&summary_path, provisional.to_json()?)
        .with_context(|| format!("writing {}", summary_path.display()))?;
    let path = file.path().to_owned();
    let mut trace = Interruptible { inner: &mut file, stop };
    let result = simulate::run(mission, options, Some(&mut trace));
    let closed = file.close().with_context(|| format!("closing {}", path.display()));
    match result {
        Err(SimulateError::Trace(error)) if error.kind() == std::io::ErrorKind::Interrupted => {
            closed?;
            Ok(Err(format!("interrupted; {} holds the {} rows simulated so far", path.display(), file.rows())))
        }
        result => {
            let summary = result.context("simulation failed")?;
            closed?;
            Ok(Ok(summary))
        }
    }
}

/// A trace that fails its next write, with `ErrorKind::Interrupted`, once `stop` is raised:
/// the loop then returns, and the trace is closed.
struct Interruptible<'a> {
    inner: &'a mut TraceFile,
    stop: Arc<AtomicBool>,
}

impl TraceSink for Interruptible<'_> {
    fn write(&mut self, row: &TraceRow<'_>) -> std::io::Result<()> {
        if self.stop.load(Ordering::Relaxed) {
            return Err(std::io::Error::new(std::io::ErrorKind::Interrupted, "interrupted by a signal"));
        }
        self.inner.write(row)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }

    fn close(&mut self) -> std::io::Result<()> {
        self.inner.close()
    }

    fn rows(&self) -> u64 {
        self.inner.rows()
    }
}
