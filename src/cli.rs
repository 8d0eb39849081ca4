//! Command-line interface (clap derive): `simulate`, `check`, `report`, and the flight and
//! SITL commands. Parsing only; the work is done by the library.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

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
    /// Run the closed loop offline (no network) and write trace.csv and summary.json.
    Simulate(SimulateArgs),
    /// Validate a mission, print the gains against eq. 35 and check the minimum separation.
    Check(CheckArgs),
    /// Draw the figures and the summary table of a run directory.
    Report(ReportArgs),
}

/// Outer loop choice on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum GuidanceArg {
    /// Global sliding mode guidance (the paper).
    Gsmc,
    /// The PD inner loop alone, commanded the reference.
    PdOnly,
}

/// Actuator model on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ActuatorsArg {
    /// Commanded wrench applied exactly.
    Ideal,
    /// Allocation, rotor lag and limits.
    Rotors,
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
    /// Output directory [default: runs/<mission>-simulate-<UTC time>].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Outer loop [default: gsmc].
    #[arg(long, value_enum)]
    pub guidance: Option<GuidanceArg>,
    /// Actuator model [default: the mission's].
    #[arg(long, value_enum)]
    pub actuators: Option<ActuatorsArg>,
    /// Switching function: `sign` or `boundary-layer:PHI` [default: the mission's].
    #[arg(long)]
    pub switching: Option<String>,
    /// Duration in seconds [default: the mission's].
    #[arg(long, allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Turn the mission's disturbance off.
    #[arg(long)]
    pub no_disturbance: bool,
    /// Do not write trace.csv (summary only).
    #[arg(long)]
    pub no_trace: bool,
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
    /// Run directory with trace.csv and summary.json.
    #[arg(required_unless_present = "compare")]
    pub dir: Option<PathBuf>,
    /// Vehicle of the position and attitude figures.
    #[arg(long, default_value_t = 2)]
    pub vehicle: u8,
    /// Image format.
    #[arg(long, value_enum, default_value_t = FormatArg::Png)]
    pub format: FormatArg,
    /// Compare several run directories side by side.
    #[arg(long, num_args = 1.., conflicts_with = "dir")]
    pub compare: Vec<PathBuf>,
    /// Where the comparison goes [default: the first compared directory].
    #[arg(long, requires = "compare")]
    pub out: Option<PathBuf>,
}
