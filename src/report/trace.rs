//! Reading a trace into per-vehicle columns, fast and with precise errors: `trace.csv` here,
//! `trace.parquet` in `parquet.rs`, both through [`TraceBuilder`] and both for the columns of
//! [`COLUMNS`], which are the writers' own ([`record::COLUMNS`]).
//!
//! Columns are found by header name, so a reordered or extended trace still reads and a
//! missing one is named. Only the columns the report draws are parsed (a trace of 100 000
//! rows is a few million cells); cells are parsed in place from one buffer, without a
//! per-cell allocation. Force and torque may be absent (a flight where the companion cannot
//! know them): an empty cell or a missing column reads as NaN and the panel says
//! "not recorded". So may the true position (written only in a simulated world): absent, it
//! is NaN and the figures draw what the companion saw alone. So may the mission clock
//! (written only by `fly`): absent or empty, mission time is the row's `t_s` and the clock's
//! rate 1, as in a `simulate` run.

use std::path::{Path, PathBuf};

use super::ReportError;
use crate::mission::VehicleName;
use crate::record::{self, Column};

/// The trace columns the report draws, in slot order. Each is looked up in
/// [`record::COLUMNS`], the writers' table, when this compiles: a name the writers do not
/// write fails the build, and an optional column (the wrench `simulate` alone writes, the
/// mission clock `fly` alone writes, the true position of a simulated world) may be empty or
/// missing.
pub(super) const COLUMNS: [Column; 34] = pick([
    "t_s",
    "vehicle",
    "x_m",
    "y_m",
    "z_m",
    "qw",
    "qx",
    "qy",
    "qz",
    "ref_x_m",
    "ref_y_m",
    "ref_z_m",
    "ref_qw",
    "ref_qx",
    "ref_qy",
    "ref_qz",
    "cmd_x_m",
    "cmd_y_m",
    "cmd_z_m",
    "cmd_p1",
    "cmd_p2",
    "cmd_p3",
    "force_x_n",
    "force_y_n",
    "force_z_n",
    "torque_x_nm",
    "torque_y_nm",
    "torque_z_nm",
    "tau_s",
    "clock_rate",
    "true_x_m",
    "true_y_m",
    "true_z_m",
    "network",
]);
pub(super) const SLOT_T: usize = slot("t_s");
pub(super) const SLOT_VEHICLE: usize = slot("vehicle");
const SLOT_POSITION: usize = slot("x_m");
const SLOT_QUATERNION: usize = slot("qw");
const SLOT_REF_POSITION: usize = slot("ref_x_m");
const SLOT_REF_QUATERNION: usize = slot("ref_qw");
const SLOT_CMD_POSITION: usize = slot("cmd_x_m");
const SLOT_CMD_MRP: usize = slot("cmd_p1");
const SLOT_FORCE: usize = slot("force_x_n");
const SLOT_TORQUE: usize = slot("torque_x_nm");
const SLOT_TAU: usize = slot("tau_s");
const SLOT_CLOCK_RATE: usize = slot("clock_rate");
const SLOT_TRUE_POSITION: usize = slot("true_x_m");
const SLOT_NETWORK: usize = slot("network");
pub(super) const SLOTS: usize = COLUMNS.len();

/// The [`record::COLUMNS`] entries named by `names`, in that order; fails the build (a panic
/// in a constant) on a name that is not one.
const fn pick<const N: usize>(names: [&str; N]) -> [Column; N] {
    let mut picked = [record::COLUMNS[0]; N];
    let mut i = 0;
    while i < N {
        let mut k = 0;
        while k < record::COLUMNS.len() && !same(record::COLUMNS[k].name, names[i]) {
            k += 1;
        }
        assert!(k < record::COLUMNS.len(), "the report reads a column the trace writers do not write");
        picked[i] = record::COLUMNS[k];
        i += 1;
    }
    picked
}

/// The slot of column `name` in [`COLUMNS`]; fails the build on a column the report does not
/// read.
const fn slot(name: &str) -> usize {
    let mut i = 0;
    while i < COLUMNS.len() {
        if same(COLUMNS[i].name, name) {
            return i;
        }
        i += 1;
    }
    panic!("not a column the report reads")
}

/// `a == b`, in a constant.
const fn same(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

/// Marks a header field the report does not read.
const UNUSED: usize = usize::MAX;

/// The samples of one vehicle, one entry per row of the trace, in time order.
#[derive(Debug, Clone, Default)]
pub(crate) struct VehicleTrace {
    /// The vehicle's name: its number, from 1; in a trace with a `network` column, its
    /// network's index until [`Trace::name_networks`] gives the names, then `NAME/ID`.
    pub(crate) id: VehicleName,
    /// One column per slot of `COLUMNS` (the vehicle slot stays empty).
    columns: Vec<Vec<f64>>,
}

impl VehicleTrace {
    fn new(id: VehicleName) -> Self {
        Self { id, columns: vec![Vec::new(); SLOTS] }
    }

    /// Time of each sample, s.
    pub(crate) fn t_s(&self) -> &[f64] {
        &self.columns[SLOT_T]
    }

    /// Number of samples.
    pub(crate) fn len(&self) -> usize {
        self.t_s().len()
    }

    /// Position along `axis` (0 = x east, 1 = y north, 2 = z up), m.
    pub(crate) fn position_m(&self, axis: usize) -> &[f64] {
        &self.columns[SLOT_POSITION + axis]
    }

    /// Reference position along `axis`, m.
    pub(crate) fn ref_position_m(&self, axis: usize) -> &[f64] {
        &self.columns[SLOT_REF_POSITION + axis]
    }

    /// Position command r̄ along `axis`, m.
    pub(crate) fn cmd_position_m(&self, axis: usize) -> &[f64] {
        &self.columns[SLOT_CMD_POSITION + axis]
    }

    /// Attitude command p̄ (MRP) component `axis`.
    pub(crate) fn cmd_mrp(&self, axis: usize) -> &[f64] {
        &self.columns[SLOT_CMD_MRP + axis]
    }

    /// Control force along `axis` (ground frame), N; NaN where not recorded.
    pub(crate) fn force_n(&self, axis: usize) -> &[f64] {
        &self.columns[SLOT_FORCE + axis]
    }

    /// Control torque about body `axis`, N·m; NaN where not recorded.
    pub(crate) fn torque_nm(&self, axis: usize) -> &[f64] {
        &self.columns[SLOT_TORQUE + axis]
    }

    /// True position along `axis` (a simulated world; the position columns are then the
    /// estimate the companion saw), m; NaN where not recorded.
    pub(crate) fn true_position_m(&self, axis: usize) -> &[f64] {
        &self.columns[SLOT_TRUE_POSITION + axis]
    }

    /// Whether any sample has its true position.
    pub(crate) fn has_truth(&self) -> bool {
        self.columns[SLOT_TRUE_POSITION].iter().any(|x| !x.is_nan())
    }

    /// Mission time `τ` of each sample, s: the `tau_s` column of a flight, `t_s` where the
    /// trace has none (a `simulate` run, a flight recorded before the column existed, an
    /// empty cell).
    pub(crate) fn mission_time_s(&self) -> Vec<f64> {
        let tau = &self.columns[SLOT_TAU];
        self.t_s().iter().zip(tau).map(|(&t, &tau)| if tau.is_nan() { t } else { tau }).collect()
    }

    /// Rate `ρ = dτ/dt` of the mission clock at each sample (1 where not recorded), in [0, 1]
    /// as written: below 1 while the operator's pause holds it back.
    pub(crate) fn clock_rate(&self) -> Vec<f64> {
        self.columns[SLOT_CLOCK_RATE].iter().map(|&rho| if rho.is_nan() { 1.0 } else { rho }).collect()
    }

    /// Attitude quaternion (w, x, y, z), body → ground, of sample `i`.
    pub(crate) fn quaternion(&self, i: usize) -> [f64; 4] {
        std::array::from_fn(|k| self.columns[SLOT_QUATERNION + k][i])
    }

    /// Reference attitude quaternion (w, x, y, z) of sample `i`.
    pub(crate) fn ref_quaternion(&self, i: usize) -> [f64; 4] {
        std::array::from_fn(|k| self.columns[SLOT_REF_QUATERNION + k][i])
    }
}

/// A whole trace: every vehicle, sorted by vehicle number.
#[derive(Debug, Clone, Default)]
pub(crate) struct Trace {
    /// The vehicles, by increasing number.
    pub(crate) vehicles: Vec<VehicleTrace>,
    /// Number of data rows read.
    pub(crate) rows: usize,
    /// The run id the file carries (Parquet metadata; a CSV trace has none).
    pub(crate) run_id: Option<String>,
    /// Set when `trace.parquet` had no footer (its writer was killed) and the rows were read
    /// from the crash copy beside it instead.
    pub(crate) recovered: Option<Recovered>,
}

/// A trace read back from the parts of its crash copy (`trace.parts/`, docs/TRACE.md).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Recovered {
    /// The parts' directory.
    pub(crate) dir: PathBuf,
    /// Parts read (those closed before the crash).
    pub(crate) parts: usize,
    /// Mission time of the first and the last row recorded, s.
    pub(crate) span_s: [f64; 2],
}

impl Trace {
    /// Reads the CSV trace `path`.
    pub(crate) fn read_csv(path: &Path) -> Result<Self, ReportError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ReportError::Io { path: path.to_path_buf(), source })?;
        Self::parse(path, &text)
    }

    /// The vehicle names, increasing (by network, then id).
    pub(crate) fn vehicle_ids(&self) -> Vec<VehicleName> {
        self.vehicles.iter().map(|v| v.id.clone()).collect()
    }

    /// Names the vehicles of a trace with a `network` column after their networks: `names`
    /// in `[[networks]]` order (a summary's `networks`); a network index without a name keeps
    /// its number as the name.
    pub(crate) fn name_networks(&mut self, names: &[String]) {
        for vehicle in &mut self.vehicles {
            if let VehicleName::Named { network, id } = &vehicle.id {
                let named = network.parse::<usize>().ok().and_then(|n| names.get(n));
                if let Some(name) = named {
                    vehicle.id = VehicleName::Named { network: name.as_str().into(), id: *id };
                }
            }
        }
    }

    /// Whether the trace holds true positions (a run in a simulated world).
    pub(crate) fn has_truth(&self) -> bool {
        self.vehicles.iter().any(VehicleTrace::has_truth)
    }

    /// The vehicle with number `id`.
    #[cfg(test)]
    pub(crate) fn vehicle(&self, id: u8) -> Result<&VehicleTrace, ReportError> {
        self.vehicles
            .iter()
            .find(|v| v.id == id)
            .ok_or_else(|| ReportError::UnknownVehicle { vehicle: id.into(), available: self.vehicle_ids() })
    }

    /// Index of vehicle `id` in `vehicles`.
    pub(crate) fn index_of(&self, id: &VehicleName) -> Result<usize, ReportError> {
        self.vehicles
            .iter()
            .position(|v| v.id == *id)
            .ok_or_else(|| ReportError::UnknownVehicle { vehicle: id.clone(), available: self.vehicle_ids() })
    }

    /// Parses the text of a trace; `path` only names the file in errors.
    pub(crate) fn parse(path: &Path, text: &str) -> Result<Self, ReportError> {
        let csv_error = |line: usize, column: &str, message: String| ReportError::Csv {
            path: path.to_path_buf(),
            line,
            column: column.to_string(),
            message,
        };
        let mut lines = text.split('\n');
        let header = lines.next().unwrap_or("");
        let header = header.strip_suffix('\r').unwrap_or(header);
        let header = header.strip_prefix('\u{feff}').unwrap_or(header);
        let names: Vec<&str> = header.split(',').map(str::trim).collect();

        let (slot_of_field, last_needed_field) = slots_of_fields(path, &names)?;

        let mut builder = TraceBuilder::default();
        for (index, raw) in lines.enumerate() {
            // 1-based, and the header is line 1.
            let line_no = index + 2;
            let line = raw.strip_suffix('\r').unwrap_or(raw);
            if line.trim().is_empty() {
                continue;
            }
            let mut row = [f64::NAN; SLOTS];
            let mut vehicle = 0u8;
            let mut fields = 0;
            for (field, cell) in line.split(',').enumerate() {
                fields = field + 1;
                let Some(&slot) = slot_of_field.get(field) else {
                    continue;
                };
                if slot == UNUSED {
                    continue;
                }
                let cell = cell.trim();
                if slot == SLOT_VEHICLE {
                    vehicle = match cell.parse::<u8>() {
                        Ok(id) if id >= 1 => id,
                        _ => {
                            return Err(csv_error(
                                line_no,
                                names[field],
                                format!("`{}` is not a vehicle number (an integer from 1 to 255)", shorten(cell)),
                            ))
                        }
                    };
                } else if cell.is_empty() {
                    if !COLUMNS[slot].optional() {
                        return Err(csv_error(
                            line_no,
                            names[field],
                            "empty cell; this column needs a number".to_string(),
                        ));
                    }
                } else {
                    row[slot] = cell.parse::<f64>().map_err(|_| {
                        csv_error(line_no, names[field], format!("`{}` is not a number", shorten(cell)))
                    })?;
                }
            }
            if fields != names.len() {
                let column = names.get(fields).copied().unwrap_or("(past the header)");
                return Err(csv_error(
                    line_no,
                    column,
                    format!("the row has {fields} fields but the header has {}", names.len()),
                ));
            }
            debug_assert!(fields > last_needed_field);
            builder.push(vehicle, &row).map_err(|(column, message)| csv_error(line_no, column, message))?;
        }
        builder.finish(path, None)
    }
}

/// Which slot each header field fills ([`UNUSED`] for the others), and the last field a row
/// must reach; an error names a required column the header lacks.
fn slots_of_fields(path: &Path, names: &[&str]) -> Result<(Vec<usize>, usize), ReportError> {
    let mut slot_of_field = vec![UNUSED; names.len()];
    let mut last_needed_field = 0;
    for (slot, column) in COLUMNS.iter().enumerate() {
        match names.iter().position(|n| *n == column.name) {
            Some(field) => {
                slot_of_field[field] = slot;
                last_needed_field = last_needed_field.max(field);
            }
            None if column.optional() => {}
            None => {
                return Err(ReportError::MissingColumn { path: path.to_path_buf(), column: column.name.to_string() })
            }
        }
    }
    Ok((slot_of_field, last_needed_field))
}

/// Rows gathered by vehicle as they are read, each checked: finite time, in time order per
/// vehicle. Shared by the CSV and Parquet readers, which report a bad row by line or by row.
#[derive(Debug)]
pub(super) struct TraceBuilder {
    vehicles: Vec<VehicleTrace>,
    /// Vehicle → index in `vehicles`, a table since it is looked up every row: at
    /// `256 · (network + 1) + id` in a trace with a `network` column, at `id` otherwise.
    index_of_id: Vec<usize>,
    rows: usize,
}

impl Default for TraceBuilder {
    fn default() -> Self {
        Self { vehicles: Vec::new(), index_of_id: vec![usize::MAX; 256], rows: 0 }
    }
}

impl TraceBuilder {
    /// Adds one row of slot values (the vehicle slot is ignored) of vehicle `vehicle`; an
    /// error names the column and what is wrong.
    pub(super) fn push(&mut self, vehicle: u8, row: &[f64; SLOTS]) -> Result<(), (&'static str, String)> {
        let network = row[SLOT_NETWORK];
        let (key, name) = if network.is_nan() {
            (usize::from(vehicle), VehicleName::Id(vehicle))
        } else if (0.0..=254.0).contains(&network) && network.fract() == 0.0 {
            let n = network as usize;
            (256 * (n + 1) + usize::from(vehicle), VehicleName::Named { network: n.to_string().into(), id: vehicle })
        } else {
            return Err((COLUMNS[SLOT_NETWORK].name, format!("`{network}` is not a network index (0 to 254)")));
        };
        if key >= self.index_of_id.len() {
            self.index_of_id.resize(key + 256, usize::MAX);
        }
        let slot = &mut self.index_of_id[key];
        if *slot == usize::MAX {
            *slot = self.vehicles.len();
            self.vehicles.push(VehicleTrace::new(name));
        }
        let target = &mut self.vehicles[*slot];
        let t_s = row[SLOT_T];
        if !t_s.is_finite() {
            return Err((COLUMNS[SLOT_T].name, format!("time `{t_s}` is not a finite number of seconds")));
        }
        // Decimation and resampling need each vehicle's samples in time order.
        if let Some(&previous_s) = target.columns[SLOT_T].last() {
            if t_s < previous_s {
                return Err((
                    COLUMNS[SLOT_T].name,
                    format!(
                        "time {t_s} s of vehicle {} is before its previous sample \
                         at {previous_s} s; rows must be in time order",
                        target.id
                    ),
                ));
            }
        }
        for (slot, value) in row.iter().enumerate() {
            if slot != SLOT_VEHICLE {
                target.columns[slot].push(*value);
            }
        }
        self.rows += 1;
        Ok(())
    }

    /// The trace of the rows pushed, vehicles sorted; an error when there is none.
    pub(super) fn finish(mut self, path: &Path, run_id: Option<String>) -> Result<Trace, ReportError> {
        if self.rows == 0 {
            return Err(ReportError::EmptyTrace { path: path.to_path_buf() });
        }
        // By network index, then id: a name's network is still its index here.
        let key = |v: &VehicleTrace| match &v.id {
            VehicleName::Id(id) => (None, *id),
            VehicleName::Named { network, id } => (network.parse::<usize>().ok(), *id),
        };
        self.vehicles.sort_by_key(key);
        Ok(Trace { vehicles: self.vehicles, rows: self.rows, run_id, recovered: None })
    }
}

/// A cell for an error message, cut so a corrupt line does not flood the terminal.
fn shorten(cell: &str) -> String {
    const MAX_CHARS: usize = 40;
    if cell.chars().count() <= MAX_CHARS {
        cell.to_string()
    } else {
        let head: String = cell.chars().take(MAX_CHARS).collect();
        format!("{head}…")
    }
}

/// Euler 1-2-3 angles (φ, θ, ψ) in radians of a body → ground quaternion (w, x, y, z).
///
/// The sequence of Markley & Crassidis used by the paper's Table 1: R = Rx(φ)·Ry(θ)·Rz(ψ),
/// so θ = asin(R₀₂), φ = atan2(−R₁₂, R₂₂), ψ = atan2(−R₀₁, R₀₀) (not nalgebra's
/// `from_euler_angles`, which is Rz·Ry·Rx). The quaternion need not be normalised.
pub(crate) fn euler123_rad(q: [f64; 4]) -> [f64; 3] {
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    let [w, x, y, z] = q.map(|c| c / norm);
    let r00 = 1.0 - 2.0 * (y * y + z * z);
    let r01 = 2.0 * (x * y - w * z);
    let r02 = 2.0 * (x * z + w * y);
    let r12 = 2.0 * (y * z - w * x);
    let r22 = 1.0 - 2.0 * (x * x + y * y);
    [(-r12).atan2(r22), r02.clamp(-1.0, 1.0).asin(), (-r01).atan2(r00)]
}

/// Removes the 2π jumps of an angle sampled over time (radians, in place), so a yaw that
/// passes ±180° draws as a continuous curve.
pub(crate) fn unwrap_rad(angles: &mut [f64]) {
    let mut offset = 0.0;
    let mut previous: Option<f64> = None;
    for angle in angles.iter_mut() {
        if !angle.is_finite() {
            continue;
        }
        let raw = *angle;
        if let Some(previous) = previous {
            let step = raw + offset - previous;
            offset -= (step / std::f64::consts::TAU).round() * std::f64::consts::TAU;
        }
        *angle = raw + offset;
        previous = Some(*angle);
    }
}

/// Attitude error angle in degrees between a reference and an actual quaternion:
/// the angle of q_ref⁻¹ ⊗ q, i.e. 2·acos(|w|), computed as 2·atan2(‖v‖, |w|) because acos
/// loses all precision near 1 (the log plot goes down to 1e-7 deg).
pub(crate) fn attitude_error_deg(q_ref: [f64; 4], q: [f64; 4]) -> f64 {
    let [rw, rx, ry, rz] = q_ref;
    let [w, x, y, z] = q;
    // (rw, −r) ⊗ (w, v) = (rw·w + r·v, rw·v − w·r − r × v)
    let ew = rw * w + rx * x + ry * y + rz * z;
    let cross = [ry * z - rz * y, rz * x - rx * z, rx * y - ry * x];
    let ev = [rw * x - w * rx - cross[0], rw * y - w * ry - cross[1], rw * z - w * rz - cross[2]];
    let ev_norm = ev.iter().map(|c| c * c).sum::<f64>().sqrt();
    (2.0 * ev_norm.atan2(ew.abs())).to_degrees()
}

/// Linear interpolation of `(t_src, y_src)` at the times `t_dst` (both non-decreasing),
/// held constant outside the source span. Identical time bases copy the data, so vehicles
/// logged on the same clock are compared sample for sample.
pub(crate) fn resample(t_src: &[f64], y_src: &[f64], t_dst: &[f64]) -> Vec<f64> {
    if t_src == t_dst {
        return y_src.to_vec();
    }
    if t_src.is_empty() {
        return vec![f64::NAN; t_dst.len()];
    }
    let mut out = Vec::with_capacity(t_dst.len());
    let mut k = 0;
    for &t in t_dst {
        while k + 1 < t_src.len() && t_src[k + 1] <= t {
            k += 1;
        }
        let value = if t <= t_src[0] {
            y_src[0]
        } else if k + 1 >= t_src.len() {
            y_src[t_src.len() - 1]
        } else {
            let (t0, t1) = (t_src[k], t_src[k + 1]);
            let w = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
            y_src[k] + w * (y_src[k + 1] - y_src[k])
        };
        out.push(value);
    }
    out
}

#[cfg(test)]
mod tests {
    use formation_physics::plant::{RigidBodyState, Wrench};
    use formation_physics::rng::SplitMix64;
    use nalgebra::{UnitQuaternion, Vector3, Vector6};

    use super::*;
    use crate::guidance::Command;
    use crate::record::{Storage, TraceFile, TraceFormat, TraceMetadata, TraceRow, TraceSettings, TraceSink};
    use crate::shaper::Reference;

    fn random_vector(rng: &mut SplitMix64) -> Vector3<f64> {
        Vector3::new(rng.uniform(-9.0, 9.0), rng.uniform(-9.0, 9.0), rng.uniform(-9.0, 9.0))
    }

    fn random_attitude(rng: &mut SplitMix64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_scaled_axis(random_vector(rng) * 0.3)
    }

    /// `steps` steps of two vehicles in which every column has its own seeded-random value,
    /// with the wrench, the sliding variable and the true position (as `simulate` writes in a
    /// world), the mission clock (as `fly` writes) and the network: vehicles "1" and "2" are
    /// id 1 on networks 0 and 3.
    fn write_random_trace(dir: &Path, format: TraceFormat, steps: u32) {
        let mut rng = SplitMix64::new(19);
        let settings = TraceSettings { format, rate_hz: None, wrench: true, truth: true, networks: true };
        let metadata = TraceMetadata { source: crate::record::FLY_SOURCE.to_owned(), ..TraceMetadata::default() };
        let mut trace = TraceFile::create(dir, &settings, &metadata).expect("trace created");
        for step in 0..steps {
            for vehicle in [1u8, 2] {
                let state = RigidBodyState {
                    position_m: random_vector(&mut rng),
                    velocity_mps: random_vector(&mut rng),
                    attitude: random_attitude(&mut rng),
                    angular_velocity_radps: random_vector(&mut rng),
                };
                let reference = Reference {
                    position_m: random_vector(&mut rng),
                    velocity_mps: random_vector(&mut rng),
                    acceleration_mps2: random_vector(&mut rng),
                    attitude: random_attitude(&mut rng),
                    angular_velocity_radps: random_vector(&mut rng),
                    angular_acceleration_radps2: random_vector(&mut rng),
                };
                let sliding = Vector6::from_fn(|_, _| rng.uniform(-1.0, 1.0));
                let command = Command {
                    position_m: random_vector(&mut rng),
                    attitude_mrp: random_vector(&mut rng) * 0.1,
                    sliding,
                };
                let wrench = Wrench { force_n: random_vector(&mut rng), torque_nm: random_vector(&mut rng) };
                let truth = random_vector(&mut rng);
                let clock = crate::shaper::warp::ClockSample {
                    tau_s: rng.uniform(0.0, 9.0),
                    rho: rng.uniform(0.0, 1.0),
                    rho_dot: rng.uniform(-1.0, 1.0),
                };
                let row = TraceRow {
                    network: Some(if vehicle == 1 { 0 } else { 3 }),
                    t_s: f64::from(step) * 1e-3,
                    vehicle: 1,
                    state: &state,
                    reference: &reference,
                    command: &command,
                    wrench: Some(&wrench),
                    sliding: Some(&sliding),
                    true_position: Some(&truth),
                    clock: Some(clock),
                };
                trace.write(&row).expect("row written");
            }
        }
        trace.close().expect("trace closed");
    }

    /// The report reads its columns of a trace the writers wrote, in both formats, each with
    /// the value written: the CSV's cells exactly, the Parquet file's as its column's storage
    /// holds them. The writers' header is [`record::COLUMNS`].
    #[test]
    fn every_column_read_is_a_column_written_with_its_values() {
        let dir = std::env::temp_dir().join(format!("formation-trace-columns-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (csv_dir, parquet_dir) = (dir.join("csv"), dir.join("parquet"));
        for (sub, format) in [(&csv_dir, TraceFormat::Csv), (&parquet_dir, TraceFormat::Parquet)] {
            std::fs::create_dir_all(sub).expect("scratch dir");
            write_random_trace(sub, format, 4);
        }
        let text = std::fs::read_to_string(csv_dir.join("trace.csv")).expect("csv written");
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().expect("header").split(',').collect();
        let written: Vec<&str> = record::COLUMNS.iter().map(|c| c.name).collect();
        assert_eq!(header, written, "the CSV writer's header is the column table");
        let cells: Vec<Vec<f64>> =
            lines.map(|l| l.split(',').map(|c| c.parse().expect("a number")).collect()).collect();
        assert_eq!(cells.len(), 8);

        let csv = Trace::read_csv(&csv_dir.join("trace.csv")).expect("csv reads");
        let parquet = super::super::parquet::read(&parquet_dir.join("trace.parquet")).expect("parquet reads");
        for (slot, column) in COLUMNS.iter().enumerate().filter(|&(slot, _)| slot != SLOT_VEHICLE) {
            let field = header.iter().position(|n| *n == column.name).expect("a written column");
            for (k, vehicle) in [1u8, 2].into_iter().enumerate() {
                let expected: Vec<f64> = cells.iter().skip(k).step_by(2).map(|row| row[field]).collect();
                assert!(expected.iter().all(|x| x.is_finite()), "{} written", column.name);
                let stored: Vec<f64> = match column.storage {
                    Storage::F32 => expected.iter().map(|&x| f64::from(x as f32)).collect(),
                    Storage::F64 | Storage::U8 => expected.clone(),
                };
                // Id 1 twice, told apart by its network (numbered until a summary names it).
                let name = VehicleName::Named { network: if vehicle == 1 { "0" } else { "3" }.into(), id: 1 };
                let index = csv.index_of(&name).expect("vehicle read");
                assert_eq!(csv.vehicles[index].columns[slot], expected, "CSV {}", column.name);
                let index = parquet.index_of(&name).expect("vehicle read");
                assert_eq!(parquet.vehicles[index].columns[slot], stored, "Parquet {}", column.name);
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Three steps of a flight's trace (no wrench) in `format` into `dir`, with the true
    /// position (when `truth`) of vehicle 1 at every step and of vehicle 2 from the second.
    fn write_flight_trace(dir: &Path, format: TraceFormat, truth: bool) {
        let settings = TraceSettings { format, rate_hz: None, wrench: false, truth, networks: false };
        let mut trace = TraceFile::create(dir, &settings, &TraceMetadata::default()).expect("trace created");
        for step in 0..3u32 {
            for vehicle in [1u8, 2] {
                let seen = Vector3::new(f64::from(vehicle), f64::from(step), 10.0);
                let state = RigidBodyState::at_rest(seen, UnitQuaternion::identity());
                let reference = crate::record::testing::still_reference(seen);
                let command = Command { position_m: seen, attitude_mrp: Vector3::zeros(), sliding: Vector6::zeros() };
                // Truly 1 mm east and 1/3 mm lower than seen (1/3 is not a short decimal).
                let true_position = seen + Vector3::new(1e-3, 0.0, -1e-3 / 3.0);
                let known = vehicle == 1 || step > 0;
                let row = TraceRow {
                    network: None,
                    t_s: f64::from(step) * 0.01,
                    vehicle,
                    state: &state,
                    reference: &reference,
                    command: &command,
                    wrench: None,
                    sliding: Some(&command.sliding),
                    true_position: known.then_some(&true_position),
                    clock: None,
                };
                trace.write(&row).expect("row written");
            }
        }
        trace.close().expect("trace closed");
    }

    #[test]
    fn the_true_position_reads_back_where_known_and_as_nan_elsewhere_in_both_formats() {
        let dir = std::env::temp_dir().join(format!("formation-trace-truth-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let case = |format: TraceFormat, truth: bool| dir.join(format!("{format}-{truth}"));
        for (format, truth) in [(TraceFormat::Csv, true), (TraceFormat::Parquet, true), (TraceFormat::Csv, false)] {
            std::fs::create_dir_all(case(format, truth)).expect("scratch dir");
            write_flight_trace(&case(format, truth), format, truth);
            let path = case(format, truth).join(format.file_name());
            let trace = match format {
                TraceFormat::Csv => Trace::read_csv(&path),
                TraceFormat::Parquet => super::super::parquet::read(&path),
            }
            .expect("trace reads");
            assert_eq!(trace.has_truth(), truth, "{format}");
            let (one, two) = (trace.vehicle(1).expect("vehicle 1"), trace.vehicle(2).expect("vehicle 2"));
            if !truth {
                assert!(one.true_position_m(0).iter().all(|x| x.is_nan()));
                continue;
            }
            assert_eq!(one.true_position_m(0), [1.0 + 1e-3; 3], "{format}");
            assert_eq!(one.true_position_m(2), [10.0 - 1e-3 / 3.0; 3], "{format}: float64 holds it exactly");
            assert!(two.true_position_m(1)[0].is_nan(), "{format}: unknown at the first step");
            assert_eq!(two.true_position_m(1)[1..], [1.0, 2.0], "{format}");
            assert_eq!(one.position_m(0), [1.0; 3], "{format}: the seen position beside it");
        }
        // A flight's Parquet trace: its 34 columns and the three true ones last.
        let file =
            std::fs::File::open(case(TraceFormat::Parquet, true).join("trace.parquet")).expect("parquet written");
        let builder = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).expect("parquet");
        let names: Vec<&str> = builder.schema().fields().iter().map(|f| f.name().as_str()).collect();
        assert_eq!((names.len(), &names[34..]), (37, &["true_x_m", "true_y_m", "true_z_m"][..]));
        let text = std::fs::read_to_string(case(TraceFormat::Csv, false).join("trace.csv")).expect("csv written");
        assert_eq!(text.lines().next(), Some(record::TRACE_HEADER), "no truth: today's header");
        let _ = std::fs::remove_dir_all(&dir);
    }

    const HEADER: &str = "t_s,vehicle,x_m,y_m,z_m,vx_mps,vy_mps,vz_mps,qw,qx,qy,qz,wx_radps,wy_radps,wz_radps,ref_x_m,ref_y_m,ref_z_m,ref_qw,ref_qx,ref_qy,ref_qz,cmd_x_m,cmd_y_m,cmd_z_m,cmd_p1,cmd_p2,cmd_p3,force_x_n,force_y_n,force_z_n,torque_x_nm,torque_y_nm,torque_z_nm,s1,s2,s3,s4,s5,s6";

    fn row(t: f64, vehicle: u8, force: &str) -> String {
        format!("{t},{vehicle},1,2,3,0,0,0,1,0,0,0,0,0,0,1,2,3,1,0,0,0,1,2,3,20,-20,0,{force},0,0,0,,,,,,")
    }

    #[test]
    fn parses_rows_by_vehicle_with_empty_force_cells() {
        let text = format!(
            "{HEADER}\r\n{}\r\n{}\r\n{}\r\n{}\r\n",
            row(0.0, 1, "1,2,3"),
            row(0.0, 2, ",,"),
            row(0.001, 1, "1,2,3"),
            row(0.001, 2, ",,")
        );
        let trace = Trace::parse(Path::new("t.csv"), &text).expect("parses");
        assert_eq!(trace.rows, 4);
        assert_eq!(trace.vehicle_ids(), vec![1, 2]);
        let v2 = trace.vehicle(2).expect("vehicle 2");
        assert_eq!(v2.t_s(), &[0.0, 0.001]);
        assert!(v2.force_n(0).iter().all(|f| f.is_nan()));
        assert_eq!(trace.vehicle(1).expect("vehicle 1").force_n(2), &[3.0, 3.0]);
        assert_eq!(v2.cmd_mrp(1), &[-20.0, -20.0]);
    }

    #[test]
    fn a_bad_cell_names_file_line_and_column() {
        let text = format!("{HEADER}\n{}\n{}\n", row(0.0, 1, "1,2,3"), row(0.0, 2, "1,2,3"))
            .replacen(",20,-20,", ",20,abc,", 2);
        let error = Trace::parse(Path::new("run/trace.csv"), &text).expect_err("bad cell");
        let message = error.to_string();
        assert!(matches!(&error, ReportError::Csv { line: 2, column, .. } if column == "cmd_p2"), "{message}");
        assert!(message.contains("run/trace.csv") && message.contains("abc"), "{message}");
    }

    #[test]
    fn a_missing_column_is_named() {
        let text = format!("{}\n", HEADER.replace(",ref_qy,", ",something_else,"));
        let error = Trace::parse(Path::new("t.csv"), &text).expect_err("missing column");
        assert!(matches!(&error, ReportError::MissingColumn { column, .. } if column == "ref_qy"), "{error}");
    }

    #[test]
    fn short_rows_time_going_back_and_bad_vehicles_are_errors() {
        let short = format!("{HEADER}\n0,1,2\n");
        let error = Trace::parse(Path::new("t.csv"), &short).expect_err("short row");
        assert!(matches!(&error, ReportError::Csv { line: 2, column, .. } if column == "y_m"));
        let back = format!("{HEADER}\n{}\n{}\n", row(1.0, 1, ",,"), row(0.5, 1, ",,"));
        let error = Trace::parse(Path::new("t.csv"), &back).expect_err("time goes back");
        assert!(matches!(&error, ReportError::Csv { line: 3, column, .. } if column == "t_s"));
        let zero = format!("{HEADER}\n{}\n", row(0.0, 0, ",,"));
        let error = Trace::parse(Path::new("t.csv"), &zero).expect_err("vehicle 0");
        assert!(error.to_string().contains("vehicle"), "{error}");
        let empty = format!("{HEADER}\n");
        assert!(matches!(Trace::parse(Path::new("t.csv"), &empty), Err(ReportError::EmptyTrace { .. })));
    }

    /// q of R = Rx(φ)·Ry(θ)·Rz(ψ): the product of the elementary quaternions in that order.
    fn quaternion_from_euler123(phi: f64, theta: f64, psi: f64) -> [f64; 4] {
        let mul = |a: [f64; 4], b: [f64; 4]| {
            [
                a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
            ]
        };
        let qx = [(phi / 2.0).cos(), (phi / 2.0).sin(), 0.0, 0.0];
        let qy = [(theta / 2.0).cos(), 0.0, (theta / 2.0).sin(), 0.0];
        let qz = [(psi / 2.0).cos(), 0.0, 0.0, (psi / 2.0).sin()];
        mul(mul(qx, qy), qz)
    }

    #[test]
    fn euler123_recovers_the_papers_attitude() {
        let q = quaternion_from_euler123(20f64.to_radians(), 5f64.to_radians(), 10f64.to_radians());
        let angles = euler123_rad(q).map(f64::to_degrees);
        for (got, want) in angles.iter().zip([20.0, 5.0, 10.0]) {
            assert!((got - want).abs() < 1e-9, "{angles:?}");
        }
        // Not the z-y-x sequence: the same angles in the other order give another attitude.
        let q_zyx_like = quaternion_from_euler123(10f64.to_radians(), 5f64.to_radians(), 20f64.to_radians());
        assert!(attitude_error_deg(q, q_zyx_like) > 1.0);
    }

    #[test]
    fn attitude_error_is_the_rotation_angle_and_precise_when_small() {
        let a = quaternion_from_euler123(0.3, -0.2, 1.0);
        assert!(attitude_error_deg(a, a) < 1e-12);
        let neg = a.map(|c| -c);
        assert!(attitude_error_deg(a, neg) < 1e-12, "q and −q are one rotation");
        let tiny = 1e-9_f64;
        let b = [(tiny / 2.0).cos(), (tiny / 2.0).sin(), 0.0, 0.0];
        let error = attitude_error_deg([1.0, 0.0, 0.0, 0.0], b);
        assert!((error - tiny.to_degrees()).abs() < 1e-15, "{error}");
        let half_turn = [0.0, 0.0, 0.0, 1.0];
        assert!((attitude_error_deg([1.0, 0.0, 0.0, 0.0], half_turn) - 180.0).abs() < 1e-9);
    }

    #[test]
    fn unwrap_removes_full_turn_jumps() {
        let mut angles = vec![3.0, 3.1, -3.1, -3.0, 3.1];
        unwrap_rad(&mut angles);
        let tau = std::f64::consts::TAU;
        let want = [3.0, 3.1, -3.1 + tau, -3.0 + tau, 3.1];
        for (got, want) in angles.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{angles:?}");
        }
    }

    #[test]
    fn resample_interpolates_and_copies_identical_bases() {
        let t = [0.0, 1.0, 2.0];
        let y = [0.0, 10.0, 20.0];
        assert_eq!(resample(&t, &y, &t), y.to_vec());
        assert_eq!(resample(&t, &y, &[-1.0, 0.5, 1.5, 3.0]), vec![0.0, 5.0, 15.0, 20.0]);
    }
}
