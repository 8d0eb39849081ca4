//! Command-line interface (clap derive): `simulate`, `check`, `report`, and the flight and
//! SITL commands. Parsing only; the work is done by the library.

use std::path::PathBuf;
use std::str::FromStr;

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use clap::{Parser, Subcommand, ValueEnum};
use formation::daemon::operator::OperatorCommand;
use formation::guidance::GuidanceMode;
use formation::guidance::Switching;
use formation::mission::AutopilotKind;
use formation::record::TraceFormat;
use formation::tlog::TlogPolicy;
use formation_physics::names::Named;
use formation_physics::vehicle::ActuatorModel;

/// Formation guidance of fully actuated multirotors with global sliding modes, over MAVLink.
#[derive(Debug, Parser)]
#[command(name = "formation", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the closed loop offline (no network) and write the trace and summary.json.
    Simulate(SimulateArgs),
    /// Validate a mission, print the gains against eq. 35 and check the minimum separation.
    Check(CheckArgs),
    /// Draw the figures and the summary table of a run directory.
    Report(ReportArgs),
    /// Fly a mission over MAVLink in real time (or in lockstep with a lockstep SITL).
    ///
    /// Exit status: 0 completed; 1 a step failed; 2 refused before arming anything (handshake,
    /// preflight link or free-space check, start poses); 3 a vehicle lost (hold-all); 4
    /// completed with a vehicle still lost (continue); 5 a safety bound broken; 6 completed,
    /// but the recording is incomplete (outcome.json says what is missing); 7 ended by the
    /// operator (landed, returned or held: formation ctl, a ground station); 8 ended by a
    /// failsafe (low battery, geofence); 130 interrupted.
    Fly(FlyArgs),
    /// Simulate the mission's vehicles as MAVLink autopilots (the built-in SITL).
    Sitl(SitlArgs),
    /// Fly a mission over a grid of laws × guidance rates × link latencies (offline, or in
    /// lockstep over MAVLink) and map the shape error.
    Study(StudyArgs),
    /// Write a new MAVLink 2 signing key (32 random bytes as 64 hex characters, mode 0600).
    Keygen(KeygenArgs),
    /// Give each vehicle of a mission its signing key (SETUP_SIGNING, in clear: use a trusted
    /// link), confirmed by its next frame signed with it.
    Provision(ProvisionArgs),
    /// Ask a flight in progress (`formation fly --out RUN_DIR`) to pause, resume, land, return,
    /// skip to the next leg, hold, or tell its status, over RUN_DIR/ctl.sock; prints its answer.
    ///
    /// Exit status: 0 ACCEPTED; 1 no answer (no flight listening in RUN_DIR, a stale socket,
    /// none within --timeout); 2 a usage error (an unknown WORD, a bad --timeout); 3
    /// TEMPORARILY_REJECTED (not now: ask again); 4 DENIED, UNSUPPORTED or FAILED.
    Ctl(CtlArgs),
    /// Every shard's vehicles of a formation flying with `fly --shard K/N` (phase, mode,
    /// telemetry age, position error) and the shape error across shards, refreshed in place
    /// (needs a build with `--features cluster`).
    ///
    /// Exit status (`--once`): 0 every shard heard, 1 not within --timeout.
    Status(StatusArgs),
}

/// `formation status`.
#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// The mission file the shards fly (the same bytes: its digest names their keys).
    pub mission: PathBuf,
    /// Print one table once every shard was heard (or at --timeout) and exit.
    #[arg(long)]
    pub once: bool,
    /// With --once: the longest wait for every shard, s.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
}

/// `formation ctl`.
#[derive(Debug, clap::Args)]
pub struct CtlArgs {
    /// The flight's run directory (its `fly --out`), where it listens on ctl.sock.
    pub run_dir: PathBuf,
    /// What to ask of the flight.
    #[arg(value_parser = operator_word())]
    pub word: OperatorCommand,
    /// Longest wait for the flight's answer, s.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
}

/// The words of `formation ctl`, each with what it asks; the flight's own
/// `OperatorCommand::parse` reads them.
fn operator_word() -> impl TypedValueParser<Value = OperatorCommand> {
    PossibleValuesParser::new(OperatorCommand::WORDS.map(|word| {
        let help = match word {
            "pause" => "Slow the mission clock to a stop",
            "resume" => "Bring the mission clock back to its rate",
            "land" => "Stop the formation, then land every vehicle",
            "return" => "Stop, fly back to the start poses, then land",
            "next" => "End the current leg and start the next one from where the formation stopped",
            "hold" => "Every vehicle to its autopilot's HOLD, the mission ended (as Ctrl-C)",
            _ => "Change nothing: print the phase, the mission time and the clock rate",
        };
        PossibleValue::new(word).help(help)
    }))
    .try_map(|word| OperatorCommand::parse(&word))
}

/// `formation provision`.
#[derive(Debug, clap::Args)]
pub struct ProvisionArgs {
    /// Mission file (TOML) naming the key files ([signing] key_file, vehicles' signing_key_file).
    pub mission: PathBuf,
    /// Longest wait for each vehicle's heartbeat, and then for its first signed frame, s.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Where the vehicles' sockets bind.
    #[command(flatten)]
    pub listen: ListenArgs,
}

/// `formation keygen`.
#[derive(Debug, clap::Args)]
pub struct KeygenArgs {
    /// The key file to create (readable by its owner only).
    pub file: PathBuf,
    /// Replace the file if it exists.
    #[arg(long)]
    pub force: bool,
}

/// A value parser for an enumerated setting of the library: the enum's names, each with
/// its `help`, are the possible values `--help` lists and a wrong value's error repeats, and
/// the enum's own `FromStr` reads the value.
fn named<T>(help: fn(T) -> &'static str) -> impl TypedValueParser<Value = T>
where
    T: Named + FromStr + Clone + Send + Sync,
    T::Err: std::error::Error + Send + Sync + 'static,
{
    PossibleValuesParser::new(T::ALL.iter().map(|value| PossibleValue::new(value.name()).help(help(*value))))
        .try_map(|text| text.parse::<T>())
}

fn guidance_help(mode: GuidanceMode) -> &'static str {
    match mode {
        GuidanceMode::Gsmc => "Global sliding mode guidance, as the paper derives it (1 kHz, no delay)",
        GuidanceMode::DiscreteGsmc => {
            "Discrete-time, delay-aware GSMC for real links (50-1000 Hz, up to 10 ms each way)"
        }
        GuidanceMode::PdOnly => "The PD inner loop alone, commanded the reference",
    }
}

fn autopilot_help(kind: AutopilotKind) -> &'static str {
    match kind {
        AutopilotKind::Formation => "This project's firmware: the setpoint pair, the paper's PD, FMT_* checked",
        AutopilotKind::Px4 => "Stock PX4 (fully actuated): SET_ATTITUDE_TARGET with thrust_body",
    }
}

fn actuators_help(model: ActuatorModel) -> &'static str {
    match model {
        ActuatorModel::Ideal => "Commanded wrench applied exactly",
        ActuatorModel::Rotors => "Allocation, rotor lag and limits",
    }
}

fn trace_format_help(format: TraceFormat) -> &'static str {
    match format {
        TraceFormat::Parquet => "trace.parquet: columnar, zstd, float32 where it holds (docs/TRACE.md)",
        TraceFormat::Csv => "trace.csv: one text line per row, every number exactly",
    }
}

fn tlog_policy_help(policy: TlogPolicy) -> &'static str {
    match policy {
        TlogPolicy::Decimated => "Every frame, but the high-rate telemetry and setpoints at 10 Hz each (docs/TRACE.md)",
        TlogPolicy::Full => "Every frame in and out",
    }
}

/// How the trace is written, shared by `simulate` and `fly`.
#[derive(Debug, clap::Args)]
pub struct TraceArgs {
    /// Trace file format [default: parquet].
    #[arg(long, value_parser = named(trace_format_help))]
    pub trace_format: Option<TraceFormat>,
    /// Rows per vehicle per second written to the trace, Hz, at most the step rate
    /// [default: every step]; the metrics and the summary still use every step.
    #[arg(long)]
    pub trace_rate_hz: Option<f64>,
}

/// Image format on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FormatArg {
    /// PNG bitmaps.
    Png,
    /// SVG vector images.
    Svg,
}

/// `formation simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Mission file (TOML).
    pub mission: PathBuf,
    /// Output directory [default: runs/<mission>-simulate-<UTC time>, with -2, -3... if taken].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Outer loop [default: the mission's guidance.law, else gsmc, the paper's].
    #[arg(long, value_parser = named(guidance_help))]
    pub guidance: Option<GuidanceMode>,
    /// Fly over a modelled link at this guidance rate, Hz (also with any link impairment:
    /// then at the mission's guidance.rate_hz unless given).
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// The modelled link's impairments.
    #[command(flatten)]
    pub link: LinkFaultArgs,
    /// Actuator model [default: the mission's].
    #[arg(long, value_parser = named(actuators_help))]
    pub actuators: Option<ActuatorModel>,
    /// Switching function: `sign` or `boundary-layer:PHI` with PHI > 0 [default: the mission's].
    #[arg(long)]
    pub switching: Option<Switching>,
    /// Duration in seconds [default: the mission's].
    #[arg(long, allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Turn the mission's disturbance off.
    #[arg(long)]
    pub no_disturbance: bool,
    /// World file (TOML): what the simulated vehicles really are and fly in (their mass,
    /// rotors, sensors' noise, wind, battery; config/worlds/) [default: exactly the mission's
    /// model, perfect estimates, still air].
    #[arg(long, value_name = "FILE")]
    pub world: Option<PathBuf>,
    /// Do not write a trace (summary only).
    #[arg(long)]
    pub no_trace: bool,
    /// How the trace is written.
    #[command(flatten)]
    pub trace: TraceArgs,
    /// Write into an --out directory that already holds a run (its files are removed first).
    #[arg(long)]
    pub force: bool,
    /// Draw the report into the output directory at the end.
    #[arg(long)]
    pub report: bool,
}

/// `formation check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// Mission file (TOML).
    pub mission: PathBuf,
    /// Minimum separation in metres, overriding the mission's `safety.min_separation_m`.
    #[arg(long)]
    pub min_separation_m: Option<f64>,
}

/// `formation report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Run directory with summary.json and trace.parquet (or trace.csv).
    #[arg(required_unless_present_any = ["compare", "merge"])]
    pub dir: Option<PathBuf>,
    /// Vehicle of the position and attitude figures: its id, or NETWORK/ID on a mission's networks [default: the first in the trace].
    #[arg(long)]
    pub vehicle: Option<formation::mission::VehicleName>,
    /// Image format.
    #[arg(long, value_enum, default_value_t = FormatArg::Png)]
    pub format: FormatArg,
    /// Compare several run directories side by side.
    #[arg(long, num_args = 1.., conflicts_with = "dir")]
    pub compare: Vec<PathBuf>,
    /// Merge the run directories of one mission flown in shards (`fly --shard K/N`) into one
    /// summary.json and report, the shape error measured across shards (requires --out).
    #[arg(long, num_args = 2.., conflicts_with_all = ["dir", "compare"], requires = "out")]
    pub merge: Vec<PathBuf>,
    /// Where the comparison goes [default: the first compared directory], or the merge.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Disturbance choice of the SITL.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DisturbanceArg {
    /// No disturbance (for plain clients, which have only the PD inner loop).
    None,
    /// The mission's disturbance.
    Mission,
}

/// `--cpu-latency`, shared by `fly` and `sitl`.
#[derive(Debug, clap::Args)]
pub struct CpuLatencyArg {
    /// Bound the CPUs' wake-up latency while the command runs, in µs (0: idle CPUs poll
    /// instead of halting), through the kernel's /dev/cpu_dma_latency; `off` leaves the idle
    /// states alone. Without write access to the device it runs anyway and warns.
    #[arg(long = "cpu-latency", default_value = "0", value_parser = formation::cpu_latency::parse_option)]
    // Spelled out so clap takes the parser's own `Option` (`off`) rather than treating the
    // option as one that may be absent.
    pub us: std::option::Option<u32>,
}

/// Link impairments on the command line (`sitl`, `fly --sitl`, `simulate`): each direction of
/// each vehicle's link, seeded per vehicle and direction.
#[derive(Debug, Clone, clap::Args)]
pub struct LinkFaultArgs {
    /// Probability that a datagram is lost, 0..1.
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// One-way latency, ms (each direction).
    #[arg(long, default_value_t = 0.0)]
    pub latency_ms: f64,
    /// Latency jitter, ms: a uniform extra delay in [-J, +J].
    #[arg(long, default_value_t = 0.0)]
    pub jitter_ms: f64,
    /// Probability that a datagram is duplicated, 0..1.
    #[arg(long, default_value_t = 0.0)]
    pub duplicate: f64,
    /// Probability that a datagram is reordered, 0..1.
    #[arg(long, default_value_t = 0.0)]
    pub reorder: f64,
    /// Seed of the link faults.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl LinkFaultArgs {
    /// The faults as the SITL and the link model take them.
    pub fn faults(&self) -> formation_physics::link_model::LinkFaults {
        formation_physics::link_model::LinkFaults {
            loss_probability: self.loss,
            latency_ms: self.latency_ms,
            jitter_ms: self.jitter_ms,
            duplicate_probability: self.duplicate,
            reorder_probability: self.reorder,
            seed: self.seed,
        }
    }
}

/// `formation fly`.
#[derive(Debug, clap::Args)]
pub struct FlyArgs {
    /// Mission file (TOML).
    pub mission: PathBuf,
    /// Fly shard K of N: the K-th block of the mission's vehicles, with the other shards
    /// over the mission's `[cluster]` (docs/CLUSTER.md; needs a build with `--features
    /// cluster`). With --sitl, this shard's SITL serves its own vehicles only.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// Start the built-in SITL in this process on ephemeral loopback ports.
    #[arg(long)]
    pub sitl: bool,
    /// With --sitl and --autopilot px4: a PX4 parameter the SITL's vehicles boot with,
    /// NAME=VALUE, after docs/PX4.md's checklist's (COM_OBL_RC_ACT=5), which it overrides
    /// (repeatable), e.g. COM_OBL_RC_ACT=0 to see PX4's default refused.
    #[arg(long = "px4-param", value_name = "NAME=VALUE", requires = "sitl")]
    pub px4_params: Vec<String>,
    /// Lockstep with the SITL: the clock is the simulation's (deterministic, faster than real time).
    #[arg(long)]
    pub lockstep: bool,
    /// Guidance rate in Hz [default: the mission's guidance.rate_hz].
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// Outer loop [default: the mission's guidance.law, else discrete-gsmc].
    #[arg(long, value_parser = named(guidance_help))]
    pub guidance: Option<GuidanceMode>,
    /// With --sitl: the simulated link's impairments.
    #[command(flatten)]
    pub link: LinkFaultArgs,
    /// Output directory [default: runs/<mission>-fly-<UTC time>, with -2, -3... if taken].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into an --out directory that already holds a run (its files are removed first).
    #[arg(long)]
    pub force: bool,
    /// With --sitl: disturbance of the simulated vehicles.
    #[arg(long, value_enum, default_value_t = DisturbanceArg::Mission)]
    pub disturbance: DisturbanceArg,
    /// With --sitl: world file (TOML), what the SITL's vehicles really are and fly in (their
    /// mass, rotors, sensors' noise, wind, battery; config/worlds/) [default: exactly the
    /// mission's model, perfect estimates, still air].
    #[arg(long, value_name = "FILE")]
    pub world: Option<PathBuf>,
    /// What every vehicle's autopilot runs, overriding the mission's fly.autopilot and
    /// vehicles[i].autopilot (with --sitl: the SITL's firmware too).
    #[arg(long, value_parser = named(autopilot_help))]
    pub autopilot: Option<AutopilotKind>,
    /// With --sitl: a scripted fault, `link-down:ID:FROM_S:TO_S`, `rotor-failure:ID:ROTOR:AT_S` with ROTOR 1..6, `forged-telemetry:ID:FROM_S:TO_S:DX:DY:DZ` or `estimator-reset:ID:AT_S:DX:DY:DZ:YAW_DEG` (repeatable; after the mission's [[faults]]).
    #[arg(long = "fault")]
    pub faults: Vec<String>,
    /// Spin this many µs before each real-time deadline instead of sleeping (0: sleep only).
    #[arg(long, default_value_t = 150)]
    pub spin_us: u64,
    /// Do not align the tick phase to the telemetry arrivals.
    #[arg(long)]
    pub no_align: bool,
    /// Real time: spin through the window before each tick (reading the vehicles' sockets on
    /// the control thread too) instead of blocking until a receive task signals an arrival
    /// (lower latency; costs up to half a core at 1 kHz).
    #[arg(long)]
    pub busy_poll: bool,
    /// The CPU wake-up latency bound held for the flight.
    #[command(flatten)]
    pub cpu_latency: CpuLatencyArg,
    /// Run the control thread under SCHED_FIFO at this priority, 1–99, so that no other
    /// thread preempts it mid-tick; `off` keeps the default policy. Needs CAP_SYS_NICE (root)
    /// or an rtprio limit; without either it flies anyway and warns.
    #[arg(long = "rt-priority", default_value = "50", value_parser = formation::rt_priority::parse_option)]
    // Spelled out so clap takes the parser's own `Option` (`off`).
    pub rt_priority: std::option::Option<u8>,
    /// Do not draw the report at the end.
    #[arg(long)]
    pub no_report: bool,
    /// How the trace is written.
    #[command(flatten)]
    pub trace: TraceArgs,
    /// Show the flight to a ground station (repeatable; beside the mission's fly.gcs): every
    /// vehicle's telemetry under its own ids, the companion's heartbeat, a STATUSTEXT per
    /// lifecycle step and failsafe, NAMED_VALUE_FLOAT shape_err and s_abs_N.
    #[arg(long = "gcs", value_name = "udpout:HOST:PORT")]
    pub gcs: Vec<String>,
    /// Rate of each message sent to the ground stations, per message id per vehicle, Hz.
    #[arg(long, default_value_t = formation::link::gcs::DEFAULT_GCS_RATE_HZ)]
    pub gcs_rate_hz: f64,
    /// What flight.tlog keeps [default: decimated].
    #[arg(long, value_parser = named(tlog_policy_help))]
    pub tlog: Option<TlogPolicy>,
    /// Largest file of the tlog, MiB: flight.tlog, then flight.1.tlog, flight.2.tlog...
    #[arg(long, default_value_t = formation::tlog::DEFAULT_FILE_BYTES >> 20, value_parser = clap::value_parser!(u64).range(1..=1 << 20))]
    pub tlog_file_mb: u64,
    /// Where the vehicles' sockets bind.
    #[command(flatten)]
    pub listen: ListenArgs,
}

/// Where the vehicles' sockets bind, shared by `fly` and `provision`.
#[derive(Debug, clap::Args)]
pub struct ListenArgs {
    /// Local address (IP or host name) the vehicles' sockets bind to [default: every
    /// interface]; a vehicle's `listen` in the mission overrides it.
    #[arg(long, value_name = "ADDR")]
    pub listen: Option<String>,
    /// Port of the mission's first vehicle: the i-th vehicle's socket listens on P + i - 1
    /// (0: an ephemeral port each) [default: 14540].
    #[arg(long, value_name = "P")]
    pub port_base: Option<u16>,
}

/// `formation study`.
#[derive(Debug, clap::Args)]
pub struct StudyArgs {
    /// Mission file (TOML).
    pub mission: PathBuf,
    /// Laws compared, comma-separated [default: gsmc,discrete-gsmc].
    #[arg(long, value_delimiter = ',', default_values = ["gsmc", "discrete-gsmc"], hide_default_value = true, value_parser = named(guidance_help))]
    pub guidance: Vec<GuidanceMode>,
    /// Guidance rates, Hz, comma-separated [default: 1000,500,250,100,50].
    #[arg(long, value_delimiter = ',', default_values_t = [1000.0, 500.0, 250.0, 100.0, 50.0], hide_default_value = true)]
    pub rates_hz: Vec<f64>,
    /// One-way latencies, ms, each direction, comma-separated [default: 0,1,2.5,5,10].
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 1.0, 2.5, 5.0, 10.0], hide_default_value = true)]
    pub latencies_ms: Vec<f64>,
    /// Latency jitters, ms, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = [0.0])]
    pub jitter_ms: Vec<f64>,
    /// Loss probabilities, 0..1, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = [0.0])]
    pub loss: Vec<f64>,
    /// Seed of the link faults.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Fly each cell in lockstep against the built-in SITL over MAVLink (seconds a cell)
    /// instead of offline through simulate's link model (milliseconds a cell).
    #[arg(long)]
    pub over_mavlink: bool,
    /// World files every cell is flown in, comma-separated, each named by its file stem in
    /// the outputs; `exact` is the world without a file [default: the exact world alone].
    #[arg(long, value_delimiter = ',', value_name = "FILES")]
    pub worlds: Vec<PathBuf>,
    /// Cells flown at once [default: the number of cores].
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Output directory [default: runs/<mission>-study-<UTC time>, with -2, -3... if taken].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into an --out directory that already holds a run (its files are removed first).
    #[arg(long)]
    pub force: bool,
}

/// `formation sitl`.
#[derive(Debug, clap::Args)]
pub struct SitlArgs {
    /// Mission file (TOML).
    pub mission: PathBuf,
    /// Address to bind.
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: std::net::IpAddr,
    /// UDP port of vehicle 1 (vehicle i uses PORT + i - 1); 0 binds ephemeral ports.
    #[arg(long, default_value_t = 14580)]
    pub port_base: u16,
    /// Where vehicle 1 sends (vehicle i to PORT + i - 1); 0: to whoever talks to it first.
    #[arg(long, default_value_t = 14540)]
    pub peer_port_base: u16,
    /// Address of the peers.
    #[arg(long, default_value = "127.0.0.1")]
    pub peer: std::net::IpAddr,
    /// Default rate of ODOMETRY, LOCAL_POSITION_NED and ATTITUDE_QUATERNION, Hz [default: PX4's].
    #[arg(long)]
    pub telemetry_hz: Option<f64>,
    /// Real-time pacing (the default).
    #[arg(long, conflicts_with = "lockstep")]
    pub realtime: bool,
    /// Lockstep: time advances when the setpoints of the current tick have arrived.
    #[arg(long)]
    pub lockstep: bool,
    /// Disturbance.
    #[arg(long, value_enum, default_value_t = DisturbanceArg::Mission)]
    pub disturbance: DisturbanceArg,
    /// World file (TOML): what the vehicles really are and fly in (their mass, rotors,
    /// sensors' noise, wind, battery; config/worlds/) [default: exactly the mission's model,
    /// perfect estimates, still air].
    #[arg(long, value_name = "FILE")]
    pub world: Option<PathBuf>,
    /// The vehicles' firmware [default: the mission's fly.autopilot].
    #[arg(long, value_parser = named(autopilot_help))]
    pub autopilot: Option<AutopilotKind>,
    /// The link's impairments.
    #[command(flatten)]
    pub link: LinkFaultArgs,
    /// The CPU wake-up latency bound held while the SITL runs.
    #[command(flatten)]
    pub cpu_latency: CpuLatencyArg,
    /// A scripted fault, `link-down:ID:FROM_S:TO_S`, `rotor-failure:ID:ROTOR:AT_S` with ROTOR 1..6, `forged-telemetry:ID:FROM_S:TO_S:DX:DY:DZ` or `estimator-reset:ID:AT_S:DX:DY:DZ:YAW_DEG` (repeatable; after the mission's [[faults]]).
    #[arg(long = "fault")]
    pub faults: Vec<String>,
    /// Stop after this much simulated time, s [default: run until Ctrl-C].
    #[arg(long)]
    pub duration: Option<f64>,
    /// Every vehicle signs all it sends with this key file and drops every frame not signed
    /// with it [default: the mission's signing key files, if any].
    #[arg(long, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// A PX4 parameter set on every vehicle at boot, NAME=VALUE, as PX4's `param set` (with
    /// --autopilot px4; repeatable), e.g. COM_OBL_RC_ACT=5 for Hold on offboard loss.
    #[arg(long = "px4-param", value_name = "NAME=VALUE")]
    pub px4_params: Vec<String>,
}
