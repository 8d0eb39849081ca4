//! The trace's columns, one table for the CSV and Parquet writers, the report's reader and
//! `docs/TRACE.md`: name, Parquet storage, and which runs write it; and the values of a row
//! in that order.
//!
//! Frames: ground ENU (x east, y north, z up, metres from the mission's origin) and body RFU
//! (x right, y forward, z up). Quaternions are Hamilton, body → ground, `w` first.

use super::TraceRow;

/// How a column is stored in `trace.parquet` (`trace.csv` writes every number as the
/// shortest decimal text that reads back to the same `f64`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Storage {
    /// IEEE double: time, and positions (f32's step at 100 m is 7.6 µm).
    F64,
    /// IEEE single, rounded to nearest: relative error below 6·10⁻⁸, so a unit quaternion
    /// holds its angle to 10⁻⁵ deg and a velocity under 16 m/s to 1 µm/s.
    F32,
    /// Unsigned byte (the vehicle id).
    U8,
}

/// One column of the trace.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Column {
    /// Header name, the same in both formats.
    pub(crate) name: &'static str,
    /// Parquet storage.
    pub(crate) storage: Storage,
    /// Written by `simulate` only: a companion in flight cannot measure the wrench.
    pub(crate) simulate_only: bool,
    /// Written by `fly` only: the mission clock, which only the operator's pause and resume
    /// warp (a `simulate` trace's mission time is its `t_s`).
    pub(crate) fly_only: bool,
    /// Written only by a run in a simulated world (a world file): the true position, where
    /// the state columns are the estimate the companion saw.
    pub(crate) truth_only: bool,
    /// Written only by a run of a mission with `[[networks]]`: the vehicle's network, which
    /// with `vehicle` (its system id there) tells apart two vehicles of the same id.
    pub(crate) network_only: bool,
}

impl Column {
    /// Whether a trace may lack the column (or, in CSV, leave its cells empty).
    pub(crate) const fn optional(&self) -> bool {
        self.simulate_only || self.fly_only || self.truth_only || self.network_only
    }
}

const fn column(name: &'static str, storage: Storage) -> Column {
    Column { name, storage, simulate_only: false, fly_only: false, truth_only: false, network_only: false }
}

const fn simulated(name: &'static str) -> Column {
    Column { name, storage: Storage::F32, simulate_only: true, fly_only: false, truth_only: false, network_only: false }
}

const fn flown(name: &'static str, storage: Storage) -> Column {
    Column { name, storage, simulate_only: false, fly_only: true, truth_only: false, network_only: false }
}

const fn truth(name: &'static str) -> Column {
    Column { name, storage: Storage::F64, simulate_only: false, fly_only: false, truth_only: true, network_only: false }
}

const fn networked(name: &'static str) -> Column {
    Column { name, storage: Storage::F32, simulate_only: false, fly_only: false, truth_only: false, network_only: true }
}

use Storage::{F32, F64, U8};

/// Every column, in file order; the mission clock after `s6`, the true position, then the
/// network last, so a trace without them is the same file with those columns fewer (a
/// `simulate` trace is column for column what it was before the clock columns existed).
pub(crate) const COLUMNS: [Column; 46] = [
    column("t_s", F64),
    column("vehicle", U8),
    column("x_m", F64),
    column("y_m", F64),
    column("z_m", F64),
    column("vx_mps", F32),
    column("vy_mps", F32),
    column("vz_mps", F32),
    column("qw", F32),
    column("qx", F32),
    column("qy", F32),
    column("qz", F32),
    column("wx_radps", F32),
    column("wy_radps", F32),
    column("wz_radps", F32),
    column("ref_x_m", F64),
    column("ref_y_m", F64),
    column("ref_z_m", F64),
    column("ref_qw", F32),
    column("ref_qx", F32),
    column("ref_qy", F32),
    column("ref_qz", F32),
    column("cmd_x_m", F64),
    column("cmd_y_m", F64),
    column("cmd_z_m", F64),
    column("cmd_p1", F32),
    column("cmd_p2", F32),
    column("cmd_p3", F32),
    simulated("force_x_n"),
    simulated("force_y_n"),
    simulated("force_z_n"),
    simulated("torque_x_nm"),
    simulated("torque_y_nm"),
    simulated("torque_z_nm"),
    column("s1", F32),
    column("s2", F32),
    column("s3", F32),
    column("s4", F32),
    column("s5", F32),
    column("s6", F32),
    // τ in f64: after an hour it still resolves a step of 1 ms to 10⁻¹² s.
    flown("tau_s", F64),
    flown("clock_rate", F32),
    truth("true_x_m"),
    truth("true_y_m"),
    truth("true_z_m"),
    // The index of the vehicle's [[networks]] entry, from 0 (small integers are exact in f32).
    networked("network"),
];

/// Columns before the values: `t_s` and `vehicle`.
pub(crate) const KEY_COLUMNS: usize = 2;

/// Values of a row after the key columns ([`values`]).
pub(crate) const VALUES: usize = COLUMNS.len() - KEY_COLUMNS;

/// Which of the optional columns a trace has.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TraceColumns {
    /// The force and torque columns (Parquet; a CSV trace always has them, empty in a flight).
    pub wrench: bool,
    /// The true position columns, both formats.
    pub truth: bool,
    /// The mission clock columns `tau_s` and `clock_rate`, both formats: a `fly` trace.
    pub clock: bool,
    /// The `network` column, both formats: a run of a mission with `[[networks]]`.
    pub network: bool,
}

impl TraceColumns {
    /// Whether `column` is written.
    pub(crate) fn has(self, column: &Column) -> bool {
        (self.wrench || !column.simulate_only)
            && (self.clock || !column.fly_only)
            && (self.truth || !column.truth_only)
            && (self.network || !column.network_only)
    }
}

/// Values of the columns after the key columns that every row knows: state, reference and
/// command (`x_m` .. `cmd_p3`).
pub(crate) fn state_values(row: &TraceRow<'_>) -> [f64; 26] {
    let s = row.state;
    let r = row.reference;
    let q = s.attitude.quaternion();
    let rq = r.attitude.quaternion();
    [
        s.position_m.x,
        s.position_m.y,
        s.position_m.z,
        s.velocity_mps.x,
        s.velocity_mps.y,
        s.velocity_mps.z,
        q.w,
        q.i,
        q.j,
        q.k,
        s.angular_velocity_radps.x,
        s.angular_velocity_radps.y,
        s.angular_velocity_radps.z,
        r.position_m.x,
        r.position_m.y,
        r.position_m.z,
        rq.w,
        rq.i,
        rq.j,
        rq.k,
        row.command.position_m.x,
        row.command.position_m.y,
        row.command.position_m.z,
        row.command.attitude_mrp.x,
        row.command.attitude_mrp.y,
        row.command.attitude_mrp.z,
    ]
}

/// Index in [`values`] of `force_x_n`, the first of the wrench's six.
const WRENCH_VALUE: usize = 26;
/// Index in [`values`] of the first sliding variable, `s1`.
const SLIDING_VALUE: usize = 32;
/// Index in [`values`] of `tau_s`, then `clock_rate`.
const CLOCK_VALUE: usize = 38;
/// Index in [`values`] of `true_x_m`, then `true_y_m`, `true_z_m`.
const TRUTH_VALUE: usize = 40;
/// Index in [`values`] of `network`.
const NETWORK_VALUE: usize = 43;

/// Values of every column after the key columns, in [`COLUMNS`] order; a wrench, sliding
/// variable, mission clock or true position the row does not know is NaN.
pub(crate) fn values(row: &TraceRow<'_>) -> [f64; VALUES] {
    let mut out = [f64::NAN; VALUES];
    out[..WRENCH_VALUE].copy_from_slice(&state_values(row));
    if let Some(w) = row.wrench {
        for (slot, x) in out[WRENCH_VALUE..SLIDING_VALUE].iter_mut().zip(w.force_n.iter().chain(w.torque_nm.iter())) {
            *slot = *x;
        }
    }
    if let Some(s) = row.sliding {
        for (slot, x) in out[SLIDING_VALUE..CLOCK_VALUE].iter_mut().zip(s.iter()) {
            *slot = *x;
        }
    }
    if let Some(clock) = row.clock {
        out[CLOCK_VALUE..TRUTH_VALUE].copy_from_slice(&[clock.tau_s, clock.rho]);
    }
    if let Some(p) = row.true_position {
        out[TRUTH_VALUE..NETWORK_VALUE].copy_from_slice(p.as_slice());
    }
    if let Some(network) = row.network {
        out[NETWORK_VALUE] = f64::from(network);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The value indices above are where the table puts those columns.
    #[test]
    fn the_value_indices_are_the_tables() {
        let value = |name: &str| COLUMNS.iter().position(|c| c.name == name).map(|i| i - KEY_COLUMNS);
        assert_eq!(value("force_x_n"), Some(WRENCH_VALUE));
        assert_eq!(value("s1"), Some(SLIDING_VALUE));
        assert_eq!(value("tau_s"), Some(CLOCK_VALUE));
        assert_eq!(value("clock_rate"), Some(CLOCK_VALUE + 1));
        assert_eq!(value("true_x_m"), Some(TRUTH_VALUE));
        assert_eq!(value("network"), Some(NETWORK_VALUE));
        assert_eq!(VALUES, NETWORK_VALUE + 1);
    }
}
