//! `formation study`: a mission over a grid of laws × rates × link impairments, with a
//! progress bar on a terminal; the markdown table printed and the files written listed.

use std::process::ExitCode;

use anyhow::Result;

use super::load;
use crate::{cli, out_dir};

/// `study MISSION [grid options]`.
pub fn run(args: cli::StudyArgs) -> Result<ExitCode> {
    use formation::study;
    let mission = load(&args.mission)?;
    let jobs = args.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from));
    let options = study::StudyOptions {
        laws: args.guidance,
        rates_hz: args.rates_hz,
        latencies_ms: args.latencies_ms,
        jitters_ms: args.jitter_ms,
        losses: args.loss,
        seed: args.seed,
        over_mavlink: args.over_mavlink,
        jobs: jobs.max(1),
    };
    options.validate(&mission)?;
    let out = out_dir::prepare(args.out.as_deref(), &mission.name, "study", args.force)?.path;
    let cells = options.cells().len();
    let bar = indicatif::ProgressBar::new(cells as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} cells, {elapsed} ({eta} left)")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let started = std::time::Instant::now();
    let results = study::run(&mission, &options, &out.join("flights"), &|done, _| bar.set_position(done as u64));
    bar.finish_and_clear();
    let markdown = study::markdown(&mission, &options, &results);
    let written = study::write(&out, &mission, &options, &results, &markdown)?;
    println!("{markdown}");
    println!("{cells} cells in {:.1} s; wrote {}", started.elapsed().as_secs_f64(), out.display());
    for path in written {
        println!("{}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}
