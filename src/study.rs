//! `formation study`: a mission flown over a grid of laws × guidance rates × link latencies
//! (× jitters × losses, × world files), offline through `simulate`'s link model (milliseconds
//! a cell), or with `over_mavlink` as lockstep flights against the built-in SITL; on every
//! core, one cell per worker. Writes `study.csv` (a row per cell), `study.md` (a table per law
//! and their ratio) and one heat map per law plus the ratio of the first two, per world.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use formation_physics::link_model::LinkFaults;
use formation_physics::world::World;

use crate::daemon::{self, FlyOptions};
use crate::guidance::GuidanceMode;
use crate::mission::Mission;
use crate::record::{TraceWriter, TruthSource};
use crate::report::heatmap::HeatMap;
use crate::report::{write_heatmap, ImageFormat, ReportError};
use crate::simulate::{self, LinkModel, SimulationOptions};
use crate::sitl_world::{start_world_for, SitlOptions};
use crate::summary::Summary;
use crate::sync::lock;

/// The shape error the study marks a cell as failing above, m (the real-link target).
pub const SHAPE_LIMIT_M: f64 = 0.005;
/// The share of the time a rotor may sit at a limit before a cell is marked as failing.
pub const SATURATION_LIMIT: f64 = 0.01;

/// The grid and how to fly it.
#[derive(Debug, Clone)]
pub struct StudyOptions {
    /// The laws compared.
    pub laws: Vec<GuidanceMode>,
    /// Guidance rates, Hz.
    pub rates_hz: Vec<f64>,
    /// One-way latencies, ms (each direction).
    pub latencies_ms: Vec<f64>,
    /// Latency jitters, ms.
    pub jitters_ms: Vec<f64>,
    /// Loss probabilities.
    pub losses: Vec<f64>,
    /// Seed of the link faults.
    pub seed: u64,
    /// Fly each cell in lockstep against the built-in SITL instead of offline.
    pub over_mavlink: bool,
    /// Cells flown at once.
    pub jobs: usize,
    /// The worlds every cell is flown in, the outermost axis. Empty: the exact world alone,
    /// and every output is that of a study without this axis (no world column or facet).
    pub worlds: Vec<StudyWorld>,
}

/// A world of the grid.
#[derive(Debug, Clone)]
pub struct StudyWorld {
    /// How the outputs name it: its file's stem, or [`EXACT_WORLD`].
    pub name: String,
    /// What the vehicles really are and fly in.
    pub world: World,
}

/// The name of the world without a world file (each vehicle its mission's model, perfect
/// estimates, still air), in `--worlds` and in the outputs.
pub const EXACT_WORLD: &str = "exact";

impl StudyWorld {
    /// [`World::exact`], named [`EXACT_WORLD`].
    pub fn exact() -> StudyWorld {
        StudyWorld { name: EXACT_WORLD.to_owned(), world: World::exact() }
    }
}

/// One cell of the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cell {
    /// The law.
    pub law: GuidanceMode,
    /// Guidance rate, Hz.
    pub rate_hz: f64,
    /// One-way latency, ms.
    pub latency_ms: f64,
    /// Jitter, ms.
    pub jitter_ms: f64,
    /// Loss probability.
    pub loss: f64,
    /// Index of its world in [`StudyOptions::worlds`] (0 when that is empty).
    pub world: usize,
}

/// What one cell gave.
#[derive(Debug, Clone)]
pub struct CellResult {
    /// The cell.
    pub cell: Cell,
    /// Largest shape error after t2 (with legs: over each leg's window), m (NaN when the cell
    /// did not finish): the true one
    /// (where the vehicles really were) when the run knew it, as in a world with sensors.
    pub shape_error_max_m: f64,
    /// RMS shape error over the same windows, m, true as the largest is.
    pub shape_error_rms_m: f64,
    /// Worst vehicle's RMS position error, m.
    pub position_error_rms_m: f64,
    /// Worst vehicle's RMS attitude error, deg.
    pub attitude_error_rms_deg: f64,
    /// Worst vehicle's share of the time with a rotor at a limit (offline: every step;
    /// over MAVLink: the SITL's armed steps); `None` with ideal actuators.
    pub rotor_saturation: Option<f64>,
    /// Largest loop-delay estimate of the companion at the end, ms.
    pub delay_estimate_ms: Option<f64>,
    /// `completed`, or what went wrong.
    pub outcome: String,
    /// The flight (or simulation) ran the mission to its end without breaking a bound.
    pub completed: bool,
}

impl CellResult {
    /// Within the real-link targets: shape error and rotor saturation.
    pub fn within_limits(&self) -> bool {
        self.completed
            && self.shape_error_max_m <= SHAPE_LIMIT_M
            && self.rotor_saturation.is_none_or(|s| s <= SATURATION_LIMIT)
    }
}

/// Why a study could not be written.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// An axis of the grid is empty or holds a value out of range.
    #[error("{axis}: {problem}")]
    Grid {
        /// The option.
        axis: &'static str,
        /// What is wrong with it.
        problem: String,
    },
    /// An output file.
    #[error("cannot write {path}")]
    Output {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A figure.
    #[error(transparent)]
    Figure(#[from] ReportError),
}

impl StudyOptions {
    /// Every cell, worlds outermost, then laws, jitters, losses, rates, latencies.
    pub fn cells(&self) -> Vec<Cell> {
        let mut cells = Vec::new();
        for world in 0..self.worlds.len().max(1) {
            for &law in &self.laws {
                for &jitter_ms in &self.jitters_ms {
                    for &loss in &self.losses {
                        for &rate_hz in &self.rates_hz {
                            for &latency_ms in &self.latencies_ms {
                                cells.push(Cell { law, rate_hz, latency_ms, jitter_ms, loss, world });
                            }
                        }
                    }
                }
            }
        }
        cells
    }

    /// The world `cell` is flown in.
    pub fn world(&self, cell: &Cell) -> World {
        self.worlds.get(cell.world).map_or_else(World::exact, |w| w.world.clone())
    }

    /// The name of `cell`'s world, when the grid has a worlds axis.
    pub fn world_name(&self, cell: &Cell) -> Option<&str> {
        self.worlds.get(cell.world).map(|w| w.name.as_str())
    }

    /// Checks every axis against what `mission` can fly.
    pub fn validate(&self, mission: &Mission) -> Result<(), StudyError> {
        let grid = |axis, problem: String| Err(StudyError::Grid { axis, problem });
        let axes: [(&'static str, usize); 5] = [
            ("--guidance", self.laws.len()),
            ("--rates-hz", self.rates_hz.len()),
            ("--latencies-ms", self.latencies_ms.len()),
            ("--jitter-ms", self.jitters_ms.len()),
            ("--loss", self.losses.len()),
        ];
        for (axis, n) in axes {
            if n == 0 {
                return grid(axis, "give at least one value".to_owned());
            }
        }
        for (index, world) in self.worlds.iter().enumerate() {
            if world.name.is_empty() || world.name.contains(|c: char| c == ',' || c == '"' || c.is_control()) {
                let problem =
                    format!("{:?}: a world's name (its file stem) is a study.csv cell, without , or \"", world.name);
                return grid("--worlds", problem);
            }
            if self.worlds[..index].iter().any(|w| w.name == world.name) {
                let problem = format!("two worlds are named {:?} (each needs a file stem of its own)", world.name);
                return grid("--worlds", problem);
            }
        }
        for &rate_hz in &self.rates_hz {
            LinkModel::perfect(rate_hz)
                .validate(mission.simulation.dt_s)
                .or_else(|e| grid("--rates-hz", e.to_string()))?;
        }
        for cell in self.cells() {
            self.faults(&cell).validate().or_else(|e| grid("--latencies-ms/--jitter-ms/--loss", e.to_string()))?;
        }
        Ok(())
    }

    fn faults(&self, cell: &Cell) -> LinkFaults {
        LinkFaults {
            latency_ms: cell.latency_ms,
            jitter_ms: cell.jitter_ms,
            loss_probability: cell.loss,
            seed: self.seed,
            ..LinkFaults::default()
        }
    }
}

/// Flies every cell, `options.jobs` at a time, calling `progress(done, total)` after each;
/// results in the order of [`StudyOptions::cells`]. Over MAVLink each flight's files go to
/// `flights_dir/<cell>/` (its trace and tlog are removed, its summary and links kept).
pub fn run(
    mission: &Mission,
    options: &StudyOptions,
    flights_dir: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<CellResult> {
    let cells = options.cells();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<CellResult>>> = Mutex::new(vec![None; cells.len()]);
    std::thread::scope(|scope| {
        for _ in 0..options.jobs.clamp(1, cells.len().max(1)) {
            scope.spawn(|| loop {
                let index = next.fetch_add(1, Ordering::SeqCst);
                let Some(cell) = cells.get(index) else {
                    break;
                };
                let result = if options.over_mavlink {
                    fly_cell(mission, options, cell, &flights_dir.join(cell_name(options, cell)))
                } else {
                    simulate_cell(mission, options, cell)
                };
                lock(&results)[index] = Some(result);
                progress(done.fetch_add(1, Ordering::SeqCst) + 1, cells.len());
            });
        }
    });
    let results = results.into_inner().unwrap_or_else(|poisoned| poisoned.into_inner());
    results.into_iter().flatten().collect()
}

/// A directory name for a cell, e.g. `discrete-gsmc-100hz-5ms-j0ms-l0`, after its world's
/// name and a `-` when the grid has worlds.
fn cell_name(options: &StudyOptions, cell: &Cell) -> String {
    let world = options.world_name(cell).map_or(String::new(), |name| format!("{name}-"));
    format!("{world}{}-{}hz-{}ms-j{}ms-l{}", cell.law, cell.rate_hz, cell.latency_ms, cell.jitter_ms, cell.loss)
}

/// One cell offline: `simulate` over the link model.
fn simulate_cell(mission: &Mission, options: &StudyOptions, cell: &Cell) -> CellResult {
    let mut sim = SimulationOptions::from_mission(mission);
    sim.guidance = cell.law;
    sim.link = Some(LinkModel { rate_hz: cell.rate_hz, faults: options.faults(cell) });
    sim.world = options.world(cell);
    sim.world_name = options.world_name(cell).map(str::to_owned);
    match simulate::run(mission, &sim, None::<&mut TraceWriter<std::io::Sink>>) {
        Ok(summary) => from_summary(cell, &summary, None, "completed".to_owned()),
        Err(e) => failed(cell, crate::error_chain::chain(&e)),
    }
}

/// One cell as a lockstep flight against the built-in SITL, with the cell's link faults.
fn fly_cell(mission: &Mission, options: &StudyOptions, cell: &Cell, out: &Path) -> CellResult {
    let sitl = SitlOptions {
        lockstep: true,
        disturbance: true,
        link_faults: options.faults(cell),
        world: options.world(cell),
        ..SitlOptions::ephemeral()
    };
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(daemon::NETWORK_WORKER_THREADS)
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(e) => return failed(cell, format!("starting a runtime: {e}")),
    };
    let flown = runtime.block_on(async {
        let (world, endpoints) = start_world_for(mission, &sitl, |_| {}).map_err(|e| crate::error_chain::chain(&e))?;
        // `None` in an exact world, whose telemetry is the truth.
        let truth = world.truth().map(|truth| Arc::new(truth) as Arc<dyn TruthSource>);
        let mut fly = FlyOptions::new(mission, out.to_path_buf());
        fly.lockstep = true;
        fly.rate_hz = cell.rate_hz;
        fly.guidance = cell.law;
        fly.live_status = false;
        fly.cpu_latency_us = None;
        // Cells fly side by side on every core, in lockstep: no cell's loop is to preempt
        // another's.
        fly.rt_priority = None;
        fly.disturbance_label = Some("mission".to_owned());
        fly.actuators_label = Some(mission.simulation.actuators.to_string());
        let report = daemon::run(mission.clone(), endpoints, fly, truth, std::future::pending()).await;
        world.shutdown();
        let stats = world.join().await.map_err(|e| crate::error_chain::chain(&e))?;
        let report = report.map_err(|e| crate::error_chain::chain(&e))?;
        Ok::<_, String>((report, stats))
    });
    let tlog_parts = crate::tlog::later_parts(&out.join("flight.tlog"));
    for bulky in ["trace.csv", "trace.parquet", "flight.tlog"].map(|name| out.join(name)).into_iter().chain(tlog_parts)
    {
        let _ = std::fs::remove_file(bulky);
    }
    match flown {
        Ok((report, stats)) => {
            let saturation = stats.vehicles.iter().map(|v| v.saturation_fraction()).fold(0.0, f64::max);
            let delay = report.links.vehicles.iter().filter_map(|v| v.delay_estimate_ms).reduce(f64::max);
            match &report.summary {
                Some(summary) => {
                    let mut result = from_summary(cell, summary, Some(saturation), report.outcome.to_string());
                    result.delay_estimate_ms = delay;
                    result.completed = report.outcome.exit_code() == 0;
                    result
                }
                None => failed(cell, report.outcome.to_string()),
            }
        }
        Err(e) => failed(cell, e),
    }
}

fn from_summary(cell: &Cell, summary: &Summary, saturation: Option<f64>, outcome: String) -> CellResult {
    let worst = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    let delay = summary
        .settings
        .other
        .get("delay_estimate_ms")
        .and_then(|d| d.as_array())
        .and_then(|d| d.iter().filter_map(serde_json::Value::as_f64).reduce(f64::max));
    // In a world whose estimates are not the truth, the formation's shape is where the
    // vehicles really were; the summary has no true shape error in an exact world.
    CellResult {
        cell: *cell,
        shape_error_max_m: summary.true_shape_error_max_m.or(summary.shape_error_max_m).unwrap_or(f64::NAN),
        shape_error_rms_m: summary.true_shape_error_rms_m.or(summary.shape_error_rms_m).unwrap_or(f64::NAN),
        position_error_rms_m: worst(&summary.position_error_rms_m),
        attitude_error_rms_deg: worst(&summary.attitude_error_rms_deg),
        rotor_saturation: saturation.or_else(|| summary.rotor_saturation_fraction.as_deref().map(worst)),
        delay_estimate_ms: delay,
        outcome,
        completed: true,
    }
}

fn failed(cell: &Cell, outcome: String) -> CellResult {
    CellResult {
        cell: *cell,
        shape_error_max_m: f64::NAN,
        shape_error_rms_m: f64::NAN,
        position_error_rms_m: f64::NAN,
        attitude_error_rms_deg: f64::NAN,
        rotor_saturation: None,
        delay_estimate_ms: None,
        outcome,
        completed: false,
    }
}

/// Writes `study.csv`, `study.md` (the text `markdown` made of the same results) and the heat
/// maps into `out`; returns the paths.
pub fn write(
    out: &Path,
    mission: &Mission,
    options: &StudyOptions,
    results: &[CellResult],
    markdown: &str,
) -> Result<Vec<PathBuf>, StudyError> {
    let output = |path: &Path| {
        let path = path.to_owned();
        move |source| StudyError::Output { path, source }
    };
    std::fs::create_dir_all(out).map_err(output(out))?;
    let csv = out.join("study.csv");
    std::fs::write(&csv, csv_text(options, results)).map_err(output(&csv))?;
    let md = out.join("study.md");
    std::fs::write(&md, markdown).map_err(output(&md))?;
    let mut written = vec![csv, md];
    written.extend(heat_maps(out, mission, options, results)?);
    Ok(written)
}

/// One row per cell, SI units (m, deg, fraction, ms); with a worlds axis, the world's name
/// first.
pub fn csv_text(options: &StudyOptions, results: &[CellResult]) -> String {
    let mut text = String::from(if options.worlds.is_empty() { "" } else { "world," });
    text.push_str("law,rate_hz,latency_ms,jitter_ms,loss,shape_error_max_m,shape_error_rms_m,position_error_rms_m,attitude_error_rms_deg,rotor_saturation,delay_estimate_ms,within_limits,outcome\n");
    let opt = |x: Option<f64>| x.map_or(String::new(), |x| x.to_string());
    for r in results {
        let c = &r.cell;
        if let Some(name) = options.world_name(c) {
            let _ = write!(text, "{name},");
        }
        let _ = writeln!(
            text,
            "{},{},{},{},{},{},{},{},{},{},{},{},\"{}\"",
            c.law,
            c.rate_hz,
            c.latency_ms,
            c.jitter_ms,
            c.loss,
            r.shape_error_max_m,
            r.shape_error_rms_m,
            r.position_error_rms_m,
            r.attitude_error_rms_deg,
            opt(r.rotor_saturation),
            opt(r.delay_estimate_ms),
            r.within_limits(),
            r.outcome.replace('"', "'")
        );
    }
    text
}

/// The (jitter, loss) planes of the grid, each a rates × latencies table per law.
fn planes(options: &StudyOptions) -> Vec<(f64, f64)> {
    options.jitters_ms.iter().flat_map(|&j| options.losses.iter().map(move |&l| (j, l))).collect()
}

/// One rates × latencies table of the outputs: a world and a (jitter, loss) plane.
#[derive(Debug, Clone, Copy)]
struct Facet {
    /// Index into [`StudyOptions::worlds`] (0 without worlds).
    world: usize,
    /// (jitter, ms; loss probability).
    plane: (f64, f64),
}

impl Facet {
    /// Every facet, worlds outermost, as the cells are ordered.
    fn all(options: &StudyOptions) -> Vec<Facet> {
        (0..options.worlds.len().max(1))
            .flat_map(|world| planes(options).into_iter().map(move |plane| Facet { world, plane }))
            .collect()
    }

    fn holds(&self, cell: &Cell) -> bool {
        cell.world == self.world && (cell.jitter_ms, cell.loss) == self.plane
    }

    /// The world's name, when the grid has worlds.
    fn world_name<'a>(&self, options: &'a StudyOptions) -> Option<&'a str> {
        options.worlds.get(self.world).map(|w| w.name.as_str())
    }
}

/// The result of `law` at `rate` and `latency` in `facet`, if flown.
fn find(results: &[CellResult], law: GuidanceMode, facet: Facet, rate: f64, latency: f64) -> Option<&CellResult> {
    results.iter().find(|r| {
        let c = &r.cell;
        c.law == law && c.rate_hz == rate && c.latency_ms == latency && facet.holds(c)
    })
}

/// The results of `law` in one facet, `[rate][latency]`, as `f(result)`.
fn table(
    options: &StudyOptions,
    results: &[CellResult],
    law: GuidanceMode,
    facet: Facet,
    f: impl Fn(&CellResult) -> f64,
) -> Vec<Vec<f64>> {
    options
        .rates_hz
        .iter()
        .map(|&rate| {
            options
                .latencies_ms
                .iter()
                .map(|&latency| find(results, law, facet, rate, latency).map_or(f64::NAN, &f))
                .collect()
        })
        .collect()
}

/// When the shape error is measured: `t ≥ t2 = 3 s` for one leg; for several, each leg's
/// window from its t2 ([`crate::metrics::leg_windows`]).
fn shape_window(mission: &Mission) -> String {
    let windows = crate::metrics::leg_windows(mission, mission.simulation.duration_s);
    if let [one] = &windows[..] {
        return format!("t ≥ t2 = {} s", one.shape_from_s);
    }
    let froms: Vec<String> =
        windows.iter().enumerate().map(|(k, w)| format!("legs[{k}] from {} s", w.shape_from_s)).collect();
    format!("each leg from its t2 to the next leg's start, with its own shape ({})", froms.join(", "))
}

/// `study.md`: per world and plane, the shape error (and rotor saturation) of each law and
/// their ratio.
pub fn markdown(mission: &Mission, options: &StudyOptions, results: &[CellResult]) -> String {
    let mut md = format!(
        "# Study of mission `{}` ({})\n\nShape error max for {}, mm, and in brackets the share of the time a \
         rotor was at a thrust limit. A cell is **bold** when it meets the real-link targets (≤ {} mm, ≤ {} % at a \
         limit); † marks a flight stopped before its end (a safety bound; study.csv's outcome says which). The heat \
         maps frame in red every cell that is not bold, and mark † the same cells. Seed {}.\n",
        mission.name,
        if options.over_mavlink {
            "lockstep flights over MAVLink against the built-in SITL"
        } else {
            "offline, simulate's link model"
        },
        shape_window(mission),
        SHAPE_LIMIT_M * 1e3,
        SATURATION_LIMIT * 100.0,
        options.seed
    );
    if !options.worlds.is_empty() {
        let names: Vec<String> = options.worlds.iter().map(|w| format!("`{}`", w.name)).collect();
        let _ = writeln!(
            md,
            "\nEvery cell is flown in each world: {}. Where a world's estimates are not the truth, the shape error is \
             the true one (where the vehicles really were), not the one their estimates showed.",
            names.join(", ")
        );
    }
    for facet in Facet::all(options) {
        facet_section(&mut md, options, results, facet);
    }
    md
}

/// `study.md`'s header row of a rates × latencies table.
fn table_header(md: &mut String, options: &StudyOptions) {
    md.push_str("\n| rate \\ one-way latency |");
    for l in &options.latencies_ms {
        let _ = write!(md, " {l} ms |");
    }
    md.push_str("\n| --- |");
    md.push_str(&" --- |".repeat(options.latencies_ms.len()));
    md.push('\n');
}

/// One facet of `study.md`: a table per law, then the first two laws' ratio.
fn facet_section(md: &mut String, options: &StudyOptions, results: &[CellResult], facet: Facet) {
    let (jitter_ms, loss) = facet.plane;
    match facet.world_name(options) {
        Some(name) => {
            let _ = writeln!(md, "\n## World `{name}`, jitter {jitter_ms} ms, loss {} %", loss * 100.0);
        }
        None => {
            let _ = writeln!(md, "\n## Jitter {jitter_ms} ms, loss {} %", loss * 100.0);
        }
    }
    for &law in &options.laws {
        let _ = writeln!(md, "\n### `{law}`");
        table_header(md, options);
        for rate in &options.rates_hz {
            let _ = write!(md, "| {rate} Hz |");
            for latency in &options.latencies_ms {
                let _ = write!(md, " {} |", cell_text(find(results, law, facet, *rate, *latency)));
            }
            md.push('\n');
        }
    }
    if let [first, second, ..] = options.laws[..] {
        let _ = writeln!(md, "\n### Ratio `{first}` / `{second}`");
        table_header(md, options);
        let a = table(options, results, first, facet, |r| r.shape_error_max_m);
        let b = table(options, results, second, facet, |r| r.shape_error_max_m);
        for (r, rate) in options.rates_hz.iter().enumerate() {
            let _ = write!(md, "| {rate} Hz |");
            for c in 0..options.latencies_ms.len() {
                let _ = write!(md, " {:.1} |", a[r][c] / b[r][c]);
            }
            md.push('\n');
        }
    }
}

/// A cell of a law's table in `study.md`: shape error, mm, and saturation; bold within the
/// targets, † when stopped; the outcome when it has no shape error.
fn cell_text(result: Option<&CellResult>) -> String {
    match result {
        Some(x) if x.shape_error_max_m.is_finite() => {
            let sat = x.rotor_saturation.map_or(String::new(), |s| format!(" ({:.2} %)", s * 100.0));
            let stopped = if x.completed { "" } else { " †" };
            let value = format!("{:.2}{sat}{stopped}", x.shape_error_max_m * 1e3);
            if x.within_limits() {
                format!("**{value}**")
            } else {
                value
            }
        }
        Some(x) => x.outcome.clone(),
        None => "–".to_owned(),
    }
}

/// One heat map of the shape error per law and facet, and of the first two laws' ratio.
fn heat_maps(
    out: &Path,
    mission: &Mission,
    options: &StudyOptions,
    results: &[CellResult],
) -> Result<Vec<PathBuf>, StudyError> {
    let mut written = Vec::new();
    for facet in Facet::all(options) {
        let world = facet.world_name(options).map_or(String::new(), |name| format!("-{name}"));
        let plane =
            if planes(options).len() > 1 { format!("-j{}ms-l{}", facet.plane.0, facet.plane.1) } else { String::new() };
        written.extend(facet_maps(out, mission, options, results, facet, &format!("{world}{plane}"))?);
    }
    Ok(written)
}

/// [`heat_maps`] of one facet; `suffix` ends each file's name.
fn facet_maps(
    out: &Path,
    mission: &Mission,
    options: &StudyOptions,
    results: &[CellResult],
    facet: Facet,
    suffix: &str,
) -> Result<Vec<PathBuf>, StudyError> {
    let rows: Vec<String> = options.rates_hz.iter().map(|r| format!("{r} Hz")).collect();
    let columns: Vec<String> = options.latencies_ms.iter().map(|l| format!("{l} ms")).collect();
    let how = match facet.world_name(options) {
        Some(name) => {
            format!("{}, world {name}", if options.over_mavlink { "lockstep over MAVLink" } else { "offline" })
        }
        None => (if options.over_mavlink { "lockstep over MAVLink" } else { "offline" }).to_owned(),
    };
    let (jitter_ms, loss) = facet.plane;
    let map = |title: String, values, unit: &str, scale| HeatMap {
        title,
        row_axis: "guidance rate".to_owned(),
        column_axis: "one-way link latency (each direction)".to_owned(),
        rows: rows.clone(),
        columns: columns.clone(),
        values,
        unit: unit.to_owned(),
        scale,
        framed: Vec::new(),
        framed_means: String::new(),
        daggered: Vec::new(),
        dagger_means: String::new(),
        missing: "failed".to_owned(),
    };
    let mut written = Vec::new();
    for &law in &options.laws {
        let values = table(options, results, law, facet, |r| r.shape_error_max_m * 1e3);
        let title = format!(
            "{}: shape error max, mm — {law}, {how}, jitter {jitter_ms} ms, loss {} %",
            mission.name,
            loss * 100.0
        );
        // As study.md: framed where the cell is not bold, † where it is.
        let flag = |f: fn(&CellResult) -> bool| {
            table(options, results, law, facet, |r| f64::from(u8::from(f(r))))
                .iter()
                .map(|row| row.iter().map(|&x| x != 0.0).collect())
                .collect()
        };
        let heat_map = HeatMap {
            framed: flag(|r| !r.within_limits()),
            framed_means: format!(
                "misses the real-link targets (shape error > {} mm, > {} % of the time at a rotor limit, or \
                 stopped): not bold in study.md",
                SHAPE_LIMIT_M * 1e3,
                SATURATION_LIMIT * 100.0
            ),
            daggered: flag(|r| !r.completed && r.shape_error_max_m.is_finite()),
            dagger_means: "stopped before its end (a safety bound; study.csv's outcome says which)".to_owned(),
            ..map(title, values, "mm", (0.1, 1000.0))
        };
        let path = out.join(format!("study-{law}{suffix}.png"));
        write_heatmap(&heat_map, &path, ImageFormat::Png)?;
        written.push(path);
    }
    if let [first, second, ..] = options.laws[..] {
        let a = table(options, results, first, facet, |r| r.shape_error_max_m);
        let b = table(options, results, second, facet, |r| r.shape_error_max_m);
        let ratio = a.iter().zip(&b).map(|(a, b)| a.iter().zip(b).map(|(a, b)| a / b).collect()).collect();
        let title = format!("{}: shape error ratio {first} / {second}, {how}", mission.name);
        let path = out.join(format!("study-ratio{suffix}.png"));
        write_heatmap(&map(title, ratio, "×", (0.1, 1000.0)), &path, ImageFormat::Png)?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mission(name: &str) -> Mission {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join(name);
        Mission::load(&path).expect("the mission loads")
    }

    #[test]
    fn study_md_names_the_shape_window_of_one_leg_or_of_each() {
        assert_eq!(shape_window(&mission("paper.toml")), "t ≥ t2 = 3 s");
        assert_eq!(
            shape_window(&mission("tour.toml")),
            "each leg from its t2 to the next leg's start, with its own shape (legs[0] from 6 s, legs[1] from 17 s, \
             legs[2] from 24 s)"
        );
    }
}
