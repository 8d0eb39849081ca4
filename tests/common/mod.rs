//! Helpers of the `fly` test binary (`tests/fly/`): load a mission, host its vehicles in the
//! built-in SITL on ephemeral loopback ports, fly them with `formation::daemon::run`, and
//! return the report with the SITL's view of its vehicles at the end; and the lock that makes
//! the flights take turns. Bounded waits only.

pub mod scratch;

use std::cell::Cell;
use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use formation::daemon::{self, FlyOptions, FlyReport};
use formation::mission::Mission;
use formation::sitl_world::{start_world_for, SitlOptions};
use formation_sitl::world::{VehicleSnapshot, WorldConfig, WorldStats};
use scratch::Scratch;

/// The machine's CPU, taken by one flight test at a time (see [`alone`]).
static CPU: Mutex<()> = Mutex::new(());

thread_local! {
    /// Whether this test's thread holds [`CPU`], so that [`fly`] can check it does.
    static HOLDS_CPU: Cell<bool> = const { Cell::new(false) };
}

/// The CPU to one test, until dropped.
pub struct Alone {
    _cpu: MutexGuard<'static, ()>,
}

impl Drop for Alone {
    fn drop(&mut self) {
        HOLDS_CPU.with(|holds| holds.set(false));
    }
}

/// Waits until no other flight test of this binary runs, and keeps it so until the guard is
/// dropped: taken first thing by every test, so that its flights (and whatever else it
/// computes meanwhile) do not share the 2 cores with another test's. The test threads of one
/// binary run in parallel, and two real-time flights side by side, or one beside a lockstep
/// flight, miss their 1 kHz deadlines beyond the bounds the tests assert. A test that failed
/// while holding it does not stop the others (the poison is ignored: the lock guards no data).
pub fn alone() -> Alone {
    let cpu = CPU.lock().unwrap_or_else(PoisonError::into_inner);
    HOLDS_CPU.with(|holds| holds.set(true));
    Alone { _cpu: cpu }
}

/// A mission from `config/`.
pub fn mission(name: &str) -> Mission {
    Mission::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join(name)).expect("mission loads")
}

/// A fresh output directory under the target directory, removed when the test passes.
pub fn out_dir(test: &str) -> Scratch {
    Scratch::under(Path::new(env!("CARGO_TARGET_TMPDIR")), test)
}

/// What a flight against the built-in SITL left.
pub struct Flown {
    /// The daemon's report.
    pub report: FlyReport,
    /// The SITL's vehicles at the end (just after the daemon returned).
    pub vehicles: Vec<VehicleSnapshot>,
    /// The SITL's own figures (its largest lag behind real time among them).
    pub world: Option<WorldStats>,
    /// The daemon's output directory (`report.out_dir`), held for its drop, which removes it
    /// when the test passes and names it when the test fails.
    _out: Scratch,
}

impl Flown {
    /// The longest stall of the real-time loop on either side, s: the SITL's largest lag
    /// behind wall time, or the daemon's latest tick. While either is stalled the vehicles'
    /// setpoint streams pause, so they hold their poses (the stale-stream rule) while the
    /// references move on.
    pub fn longest_stall_s(&self) -> f64 {
        let world_lag_s = self.world.as_ref().map_or(0.0, |w| w.max_lag_s);
        world_lag_s.max(self.report.links.tick_lateness_us.max_us * 1e-6)
    }

    /// Asserts a real-time flight's shape error stayed centimetre-level (5 cm), plus an
    /// allowance for stalls of this shared VM (5-35 ms are common): during one the setpoint
    /// streams pause, the vehicles hold their poses while their references move on at up to
    /// ~2 m/s, and each recovers on its own. 2 m per second of the
    /// [longest stall](Self::longest_stall_s).
    pub fn assert_shape_error_within_stall_allowance(&self) {
        let stall_s = self.longest_stall_s();
        let bound_m = 0.05 + 2.0 * stall_s;
        let summary = self.report.summary.as_ref().expect("a summary");
        let shape_m = summary.shape_error_max_m.expect("a shape error");
        assert!(shape_m < bound_m, "shape error {shape_m} m, bound {bound_m} m (longest stall {stall_s} s)");
    }
}

/// Flies `mission` against a SITL world built by `configure` from the mission's default
/// world (ephemeral ports, peers = the daemon's sockets). The calling test holds [`alone`].
pub fn fly(
    mission: &Mission,
    sitl: SitlOptions,
    options: impl FnOnce(&mut FlyOptions),
    configure: impl FnOnce(&mut WorldConfig),
    test: &str,
) -> Flown {
    assert!(HOLDS_CPU.with(Cell::get), "a flight test holds common::alone() for its whole length");
    let rt = runtime();
    rt.block_on(async {
        let (world, endpoints) = start_world_for(mission, &sitl, configure).unwrap();
        let out = out_dir(test);
        let mut fly_options = FlyOptions::new(mission, out.to_path_buf());
        fly_options.live_status = false;
        fly_options.lockstep = sitl.lockstep;
        // The tests that read the tlog count what was sent frame by frame; those of the
        // decimated default say so.
        fly_options.tlog.policy = formation::tlog::TlogPolicy::Full;
        options(&mut fly_options);
        // A world that is not exact tells the recorder where the vehicles really were.
        let truth = world.truth().map(|t| Arc::new(t) as Arc<dyn formation::record::TruthSource>);
        let flight = daemon::run(mission.clone(), endpoints, fly_options, truth, std::future::pending());
        let report = tokio::time::timeout(Duration::from_secs(120), flight).await.expect("the flight ends").unwrap();
        let vehicles = snapshot_after_the_flight(&world).await;
        world.shutdown();
        let world = world.join().await.ok();
        Flown { report, vehicles, world, _out: out }
    })
}

/// The SITL's vehicles as published after a flight returned: snapshots are published every
/// 10 ms of simulated time, so this waits (at most 2 s) for one taken at least 20 ms after,
/// The runtime the daemon runs on (`formation fly`'s: multi-threaded, its network workers).
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(formation::daemon::NETWORK_WORKER_THREADS)
        .enable_all()
        .build()
        .unwrap()
}

/// with the last command's effect in it.
pub async fn snapshot_after_the_flight(world: &formation_sitl::world::WorldHandle) -> Vec<VehicleSnapshot> {
    let returned_s = world.sim_time_s();
    let deadline = std::time::Instant::now() + Duration::from_secs(2);
    while std::time::Instant::now() < deadline && world.snapshot().first().is_none_or(|v| v.time_s < returned_s + 0.02)
    {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    world.snapshot()
}

/// Asserts every vehicle of `summary` ended within `tolerance_m` of its final position.
pub fn assert_finals_within(summary: &formation::summary::Summary, mission: &Mission, tolerance_m: f64) {
    for (k, (got, want)) in summary.final_position_m.iter().zip(expected_finals(mission)).enumerate() {
        let error = (nalgebra::Vector3::from(*got) - want).norm();
        assert!(error <= tolerance_m, "vehicle {} ends {error} m from its final position", k + 1);
    }
}

/// The formation's final positions: `ř_f + Ď_fg ř_i/f`.
pub fn expected_finals(mission: &Mission) -> Vec<nalgebra::Vector3<f64>> {
    mission
        .vehicles
        .iter()
        .map(|v| mission.legs[0].formation.final_position_m + mission.legs[0].formation.final_attitude * v.offset_m)
        .collect()
}

/// Rows of a closed `trace.parquet` (from its footer; panics when it has none).
pub fn parquet_rows(path: &Path) -> usize {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let builder = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .unwrap_or_else(|e| panic!("{} is not a closed Parquet file: {e}", path.display()));
    builder.metadata().file_metadata().num_rows() as usize
}
