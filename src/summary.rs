//! The `summary.json` schema shared by `simulate`, `fly` and `report`, and
//! [`Summary::from_metrics`], which fills it from a run's [`RunMetrics`].
//!
//! Only the mission geometry that the figures cannot do without (`t2_s`, `pairs`) is
//! required (`legs` is read as one leg from them when absent, [`Summary::leg_list`]); every metric may be absent (shown as "—" in the tables) and unknown keys are
//! ignored, so the file can grow without breaking older reports. A NaN metric is written
//! by serde_json as `null`; it reads back as NaN, not as an error.

use std::collections::BTreeMap;

use nalgebra::Vector3;
use serde::{Deserialize, Deserializer, Serialize};

use crate::metrics::{shape_pairs, LegMetrics, RunMetrics, ShapePair};
use crate::mission::{Mission, VehicleName};

/// Everything `report` reads from `summary.json`, as written at the end of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Mission name, e.g. `paper`.
    #[serde(default)]
    pub mission: String,
    /// What produced the run: `simulate`, `fly`, ...
    #[serde(default)]
    pub source: String,
    /// Id of the run, also in the file metadata of its `trace.parquet`: `report` refuses a
    /// trace of another run. Empty in summaries written before ids existed.
    #[serde(default)]
    pub run_id: String,
    /// The trace written with this summary: `parquet` (`trace.parquet`), `csv` (`trace.csv`)
    /// or `none` (`simulate --no-trace`); empty in older summaries (`report` then looks
    /// for `trace.parquet`, then `trace.csv`).
    #[serde(default)]
    pub trace_format: String,
    /// Settings of the run (guidance law, actuators, switching function, time step, ...).
    #[serde(default)]
    pub settings: Settings,
    /// The vehicles in the order of the per-vehicle arrays below: their ids (from 1), or on a
    /// mission's networks their names, `"NAME/ID"`.
    /// Empty means "the vehicles of the trace, in increasing order".
    #[serde(default)]
    pub vehicle_ids: Vec<VehicleName>,
    /// The names of the mission's `[[networks]]`, in file order: a trace's `network` column
    /// indexes them. Absent for a mission without networks.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub networks: Vec<String>,
    /// Time to reach the formation shape, s (the paper's t2; of a mission with legs, the
    /// first leg's); the shape is drawn at 0, t2, 2·t2, ...
    pub t2_s: f64,
    /// Vehicle radius drawn as a circle around each vehicle, m.
    #[serde(default)]
    pub vehicle_radius_m: Option<f64>,
    /// Minimum allowed distance between two vehicles, m (drawn on the separation plot).
    #[serde(default)]
    pub min_separation_limit_m: Option<f64>,
    /// The pairs that define the formation shape, with their desired distances (of a mission
    /// with legs, the first leg's shape; each leg's are in `legs`).
    pub pairs: Vec<PairSpec>,
    /// Largest shape error over pairs and over t ≥ t2, m (with legs: over every leg's window,
    /// each with its own pairs).
    #[serde(default)]
    pub shape_error_max_m: Option<f64>,
    /// RMS shape error over t ≥ t2, m (with legs: over every leg's window).
    #[serde(default)]
    pub shape_error_rms_m: Option<f64>,
    /// Largest shape error over pairs and over t ≥ t2 of the vehicles' true positions, m:
    /// written only by a run in a simulated world (a world file), where `shape_error_*` is
    /// what the companion saw from its estimates; absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub true_shape_error_max_m: Option<f64>,
    /// RMS of the same, m; absent with it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub true_shape_error_rms_m: Option<f64>,
    /// Each leg of the mission, in order (one for a mission without `[[legs]]`); empty in
    /// summaries written before legs existed ([`Summary::leg_list`] reads those as one leg).
    #[serde(default)]
    pub legs: Vec<LegSummary>,
    /// Per vehicle: RMS of ‖reference − position‖, m.
    #[serde(default, deserialize_with = "nullable_vec")]
    pub position_error_rms_m: Vec<f64>,
    /// Per vehicle: largest ‖reference − position‖, m.
    #[serde(default, deserialize_with = "nullable_vec")]
    pub position_error_max_m: Vec<f64>,
    /// Per vehicle: RMS attitude error angle, deg.
    #[serde(default, deserialize_with = "nullable_vec")]
    pub attitude_error_rms_deg: Vec<f64>,
    /// Per vehicle: largest attitude error angle, deg.
    #[serde(default, deserialize_with = "nullable_vec")]
    pub attitude_error_max_deg: Vec<f64>,
    /// Per vehicle: position at the end of the run, m (ENU).
    #[serde(default, deserialize_with = "nullable_vec3")]
    pub final_position_m: Vec<[f64; 3]>,
    /// Closest approach of any two vehicles during the run.
    #[serde(default)]
    pub min_separation_m: Option<MinSeparation>,
    /// Per vehicle: total variation of the commands divided by the duration (chattering).
    #[serde(default)]
    pub command_total_variation_per_s: Option<CommandVariation>,
    /// Per vehicle: fraction of the time (0 to 1) with at least one rotor saturated;
    /// `null` for ideal actuators, and for a flight (the companion cannot see the rotors).
    #[serde(default, deserialize_with = "nullable_opt_vec")]
    pub rotor_saturation_fraction: Option<Vec<f64>>,
    /// A flight with a vehicle on the PX4 route: its SET_ATTITUDE_TARGETs with a `thrust_body`
    /// component clamped to ±1, all vehicles (docs/PX4.md); `null` otherwise and for
    /// `simulate`.
    #[serde(default)]
    pub thrust_body_clamps: Option<u64>,
    /// A flight the operator paused, resumed or re-timed: every ramp of its mission clock
    /// (flight time, mission time, rates, length; docs/MATH.md section 4.2), from which each
    /// leg's flight time follows. Absent for a flight at rate 1 throughout and for `simulate`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub clock_ramps: Vec<crate::shaper::warp::Ramp>,
}

impl Summary {
    /// The summary of a run of `mission`: its geometry, the metrics, and `settings` as given
    /// (`simulate` and `fly` each record their own). Per-vehicle arrays follow the mission's
    /// vehicle order; `source` says what produced the run.
    pub fn from_metrics(
        mission: &Mission,
        settings: Settings,
        metrics: &RunMetrics,
        final_positions_m: &[Vector3<f64>],
        rotor_saturation_fraction: Option<Vec<f64>>,
        source: &str,
    ) -> Summary {
        let ids: Vec<VehicleName> = mission.vehicle_labels();
        let offsets: Vec<Vector3<f64>> = mission.vehicles.iter().map(|v| v.offset_m).collect();
        Summary {
            mission: mission.name.clone(),
            source: source.to_owned(),
            run_id: String::new(),
            trace_format: String::new(),
            settings,
            vehicle_ids: ids.clone(),
            networks: mission.networks.list.iter().map(|n| n.name.clone()).collect(),
            t2_s: mission.legs[0].formation.t2_s,
            vehicle_radius_m: Some(mission.airframe.arm_length_m),
            min_separation_limit_m: Some(mission.safety.min_separation_m),
            pairs: pair_specs(&shape_pairs(&offsets), &ids),
            shape_error_max_m: metrics.shape_sampled.then_some(metrics.shape_error_max_m),
            shape_error_rms_m: metrics.shape_sampled.then_some(metrics.shape_error_rms_m),
            true_shape_error_max_m: metrics.true_shape_error_max_m,
            true_shape_error_rms_m: metrics.true_shape_error_rms_m,
            legs: metrics.legs.iter().enumerate().map(|(index, leg)| LegSummary::of(index, leg, &ids)).collect(),
            position_error_rms_m: metrics.position_error_rms_m.clone(),
            position_error_max_m: metrics.position_error_max_m.clone(),
            attitude_error_rms_deg: metrics.attitude_error_rms_deg.clone(),
            attitude_error_max_deg: metrics.attitude_error_max_deg.clone(),
            final_position_m: final_positions_m.iter().map(|p| [p.x, p.y, p.z]).collect(),
            min_separation_m: metrics.min_separation.map(|(value_m, (i, j), t_s)| MinSeparation {
                value_m,
                pair: [ids[i].clone(), ids[j].clone()],
                t_s,
            }),
            command_total_variation_per_s: Some(CommandVariation {
                position_m: metrics.position_command_variation_mps.clone(),
                attitude_mrp: metrics.attitude_command_variation_per_s.clone(),
            }),
            rotor_saturation_fraction,
            thrust_body_clamps: None,
            clock_ramps: Vec::new(),
        }
    }
}

/// A summary of more pairs than this is written compact (no indentation) and without the
/// legs' `pairs` that repeat the summary's own (read back as them, [`Summary::leg_list`]):
/// 1000 vehicles' half a million pairs, twice and indented, made a 131 MB file.
pub const COMPACT_PAIRS: usize = 4096;

impl Summary {
    /// The legs, or for a summary written before legs existed its one leg: from 0 to the
    /// planned duration (infinite when unknown), measured from `t2_s` with `pairs`. A leg
    /// written without pairs (a large summary's, [`COMPACT_PAIRS`]) has the summary's.
    pub fn leg_list(&self) -> Vec<LegSummary> {
        if !self.legs.is_empty() {
            let own = |leg: &LegSummary| LegSummary {
                pairs: if leg.pairs.is_empty() { self.pairs.clone() } else { leg.pairs.clone() },
                ..leg.clone()
            };
            return self.legs.iter().map(own).collect();
        }
        vec![LegSummary {
            index: 0,
            t_start_s: 0.0,
            t_end_s: self.settings.duration_s.unwrap_or(f64::INFINITY),
            shape_from_s: self.t2_s,
            shape_error_max_m: self.shape_error_max_m,
            shape_error_rms_m: self.shape_error_rms_m,
            true_shape_error_max_m: self.true_shape_error_max_m,
            true_shape_error_rms_m: self.true_shape_error_rms_m,
            pairs: self.pairs.clone(),
        }]
    }
}

impl Summary {
    /// The file's text: indented, or past [`COMPACT_PAIRS`] compact and without the legs'
    /// pairs that repeat the summary's.
    pub fn to_json(&self) -> serde_json::Result<String> {
        if self.pairs.len() <= COMPACT_PAIRS {
            return Ok(serde_json::to_string_pretty(self)? + "\n");
        }
        let mut compact = self.clone();
        for leg in &mut compact.legs {
            if leg.pairs == self.pairs {
                leg.pairs = Vec::new();
            }
        }
        Ok(serde_json::to_string(&compact)? + "\n")
    }
}

/// One leg of a run (docs/TRACE.md): its window and its shape error, measured from its `t2`
/// to its end with the distances of its own shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LegSummary {
    /// The leg's number, from 0 (as `legs[k]` in the mission).
    pub index: usize,
    /// Mission time the leg starts, s.
    pub t_start_s: f64,
    /// Mission time it ends, s: the next leg's start; for the last leg the run's duration.
    /// Clipped to what ran: a run stopped early ends its leg there, and a leg it never reached
    /// ends where it starts.
    pub t_end_s: f64,
    /// Mission time from which its shape is measured, s: its start plus its `t2`.
    pub shape_from_s: f64,
    /// Largest pair error over `[shape_from_s, t_end_s)`, m; `null` when no instant of the run
    /// fell there (never 0).
    #[serde(default)]
    pub shape_error_max_m: Option<f64>,
    /// RMS of the same, m; `null` with it.
    #[serde(default)]
    pub shape_error_rms_m: Option<f64>,
    /// The same of the true positions, m: only in a simulated world, as the summary's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub true_shape_error_max_m: Option<f64>,
    /// RMS of the same, m; absent with it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub true_shape_error_rms_m: Option<f64>,
    /// The leg's pairs, with the distances of its shape.
    #[serde(default)]
    pub pairs: Vec<PairSpec>,
}

impl LegSummary {
    /// Leg `index` of a run, its vehicles named by `ids` (mission order).
    fn of(index: usize, leg: &LegMetrics, ids: &[VehicleName]) -> LegSummary {
        LegSummary {
            index,
            t_start_s: leg.start_s,
            t_end_s: leg.end_s,
            shape_from_s: leg.shape_from_s,
            shape_error_max_m: leg.shape_error_max_m,
            shape_error_rms_m: leg.shape_error_rms_m,
            true_shape_error_max_m: leg.true_shape_error_max_m,
            true_shape_error_rms_m: leg.true_shape_error_rms_m,
            pairs: pair_specs(&leg.pairs, ids),
        }
    }
}

/// `pairs` with the vehicles named by their ids.
fn pair_specs(pairs: &[ShapePair], ids: &[VehicleName]) -> Vec<PairSpec> {
    pairs
        .iter()
        .map(|p| PairSpec {
            pair: [ids[p.indices.0].clone(), ids[p.indices.1].clone()],
            desired_distance_m: p.desired_distance_m,
        })
        .collect()
}

/// A fresh run id: the UTC time of the call in nanoseconds and the process id, in hex
/// (`18a2f3c4d5e6f708-3039`): unique across the runs of one machine.
pub fn new_run_id() -> String {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    format!("{nanos:x}-{:x}", std::process::id())
}

/// Settings of a run; the known ones are typed, any other key is kept in `other` and listed
/// in the report as it is.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    /// Outer loop: `gsmc` or `pd-only`.
    #[serde(default)]
    pub guidance: Option<String>,
    /// Actuator model: `rotors` or `ideal`; absent for a flight of real vehicles.
    #[serde(default)]
    pub actuators: Option<String>,
    /// Switching function: `sign` or `boundary-layer:PHI`.
    #[serde(default)]
    pub switching: Option<String>,
    /// Duration of the run, s.
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// Control / integration time step, s.
    #[serde(default)]
    pub dt_s: Option<f64>,
    /// Integrator of the plant, `euler` or `rk4`; absent for a flight.
    #[serde(default)]
    pub integrator: Option<String>,
    /// Disturbance model, e.g. `mission` or `none`.
    #[serde(default)]
    pub disturbance: Option<String>,
    /// Any other setting, shown verbatim in the report.
    #[serde(flatten)]
    pub other: BTreeMap<String, serde_json::Value>,
}

impl Settings {
    /// Short label of the run for legends, e.g. `gsmc / rotors / sign`; empty if none of
    /// guidance, actuators and switching is known.
    pub fn label(&self) -> String {
        [&self.guidance, &self.actuators, &self.switching]
            .iter()
            .filter_map(|s| s.as_deref())
            .collect::<Vec<_>>()
            .join(" / ")
    }

    /// All settings as (name, value) text pairs, typed ones first.
    pub fn entries(&self) -> Vec<(String, String)> {
        let mut entries = Vec::new();
        let text = [("guidance", &self.guidance), ("actuators", &self.actuators), ("switching", &self.switching)];
        for (name, value) in text {
            if let Some(value) = value {
                entries.push((name.to_string(), value.clone()));
            }
        }
        if let Some(duration_s) = self.duration_s {
            // The length asked for, not what was flown: the report shows the trace's span.
            entries.push(("planned duration".to_string(), format!("{duration_s} s")));
        }
        if let Some(dt_s) = self.dt_s {
            entries.push(("time step".to_string(), format!("{dt_s} s")));
        }
        for (name, value) in [("integrator", &self.integrator), ("disturbance", &self.disturbance)] {
            if let Some(value) = value {
                entries.push((name.to_string(), value.clone()));
            }
        }
        for (name, value) in &self.other {
            let value = match value {
                serde_json::Value::String(s) => s.clone(),
                other => other.to_string(),
            };
            entries.push((name.clone(), value));
        }
        entries
    }
}

/// `outcome.json` of a flight, as `report` reads it: how the flight ended and whether its
/// recording is complete (the daemon's `OutcomeRecord` writes it). Only `outcome` is
/// required; unknown keys are ignored.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct RecordedOutcome {
    /// `completed`, `refused`, `vehicle-lost`, `interrupted` or `failed`.
    pub outcome: String,
    /// The lifecycle step running when it was interrupted or failed.
    #[serde(default)]
    pub step: Option<String>,
    /// What failed.
    #[serde(default)]
    pub message: Option<String>,
    /// Why it was refused, one sentence each.
    #[serde(default)]
    pub problems: Vec<String>,
    /// The loss that stopped the mission (`vehicle-lost`).
    #[serde(default)]
    pub event: Option<RecordedLoss>,
    /// Losses on the way of a completed mission.
    #[serde(default)]
    pub losses: Vec<RecordedLoss>,
    /// Vehicles still lost at the end of a completed mission.
    #[serde(default)]
    pub still_lost: Vec<u8>,
    /// What each vehicle answered to HOLD.
    #[serde(default)]
    pub hold: Vec<String>,
    /// False when a record was cut short.
    #[serde(default = "yes")]
    pub recording_complete: bool,
    /// What the recording lacks, one sentence each.
    #[serde(default)]
    pub recording_problems: Vec<String>,
}

fn yes() -> bool {
    true
}

/// A vehicle loss (or a safety bound broken, or a spoofing alarm) of `outcome.json`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct RecordedLoss {
    /// The vehicle's name (its id; `NAME/ID` on a mission's network).
    pub vehicle: VehicleName,
    /// Why, in words.
    #[serde(default)]
    pub reason: String,
    /// Mission time of the detection, s.
    #[serde(deserialize_with = "nullable_f64")]
    pub detected_at_s: f64,
    /// Mission time its telemetry was fresh again, s.
    #[serde(default)]
    pub recovered_at_s: Option<f64>,
    /// `link`, `safety-bound` or `spoofing`.
    #[serde(default)]
    pub kind: String,
}

/// Seconds with at most three decimals and no trailing zeros: `3.05`, `12`.
fn seconds(t_s: f64) -> String {
    let text = format!("{t_s:.3}");
    text.trim_end_matches('0').trim_end_matches('.').to_owned()
}

impl RecordedOutcome {
    /// How the flight ended, in a few words (a table cell); `last_t_s` is the mission time of
    /// the trace's last row, the time of an interruption (which `outcome.json` does not hold).
    pub fn headline(&self, last_t_s: f64) -> String {
        let stopped = |e: &RecordedLoss| match e.kind.as_str() {
            "safety-bound" => {
                format!("stopped by a safety bound at t = {} s (vehicle {})", seconds(e.detected_at_s), e.vehicle)
            }
            "spoofing" => {
                format!("stopped at t = {} s: vehicle {}'s link spoofed", seconds(e.detected_at_s), e.vehicle)
            }
            _ => format!("vehicle {} lost at t = {} s", e.vehicle, seconds(e.detected_at_s)),
        };
        let text = match (self.outcome.as_str(), &self.event) {
            ("completed", _) if self.losses.iter().any(|l| l.kind == "safety-bound") => {
                "flown to its end, NOT completed: a safety bound was broken".to_owned()
            }
            ("completed", _) if !self.still_lost.is_empty() => {
                format!("completed, vehicles {:?} still lost", self.still_lost)
            }
            ("completed", _) => "completed".to_owned(),
            ("interrupted", _) if last_t_s.is_finite() => format!("interrupted at t = {} s", seconds(last_t_s)),
            ("interrupted", _) => "interrupted".to_owned(),
            ("vehicle-lost", Some(event)) => stopped(event),
            ("failed", _) => format!("{} failed", self.step.as_deref().unwrap_or("a step")),
            ("refused", _) => "refused before arming".to_owned(),
            (other, _) => other.to_owned(),
        };
        if self.recording_complete {
            text
        } else {
            text + "; recording incomplete"
        }
    }

    /// The headline with its details: the step, the reason of each loss, what failed, the
    /// vehicles' answers to HOLD and what the recording lacks.
    pub fn describe(&self, last_t_s: f64) -> String {
        let mut text = self.headline(last_t_s).trim_end_matches("; recording incomplete").to_owned();
        match (self.outcome.as_str(), &self.event) {
            ("interrupted", _) => {
                text += &format!(
                    " (Ctrl-C or SIGTERM) during {}, the time of the trace's last row",
                    self.step.as_deref().unwrap_or("an unknown step")
                )
            }
            ("vehicle-lost", Some(event)) => text += &format!(": {}", event.reason),
            ("failed", _) => text += &format!(": {}", self.message.as_deref().unwrap_or("")),
            ("refused", _) => text += &format!(": {}", self.problems.join("; ")),
            _ => {}
        }
        for loss in &self.losses {
            if loss.kind == "spoofing" {
                text += &format!("; at t = {} s {}", seconds(loss.detected_at_s), loss.reason);
                continue;
            }
            let back =
                loss.recovered_at_s.map_or(", not back".to_owned(), |t| format!(", back at t = {} s", seconds(t)));
            text += &format!(
                "; vehicle {} lost at t = {} s ({}){back}",
                loss.vehicle,
                seconds(loss.detected_at_s),
                loss.reason
            );
        }
        if !self.hold.is_empty() {
            text += &format!("; every vehicle commanded to HOLD: {}", self.hold.join(", "));
        }
        if !self.recording_complete {
            text += &format!("; the recording is incomplete: {}", self.recording_problems.join("; "));
        }
        text
    }
}

/// One pair of the formation shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairSpec {
    /// The two vehicles, by name (ids, or `NAME/ID` on a mission's networks).
    pub pair: [VehicleName; 2],
    /// Desired distance between them once the shape is reached, m.
    pub desired_distance_m: f64,
}

/// Closest approach of two vehicles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MinSeparation {
    /// The distance, m.
    #[serde(rename = "value", deserialize_with = "nullable_f64")]
    pub value_m: f64,
    /// The two vehicles, by name.
    pub pair: [VehicleName; 2],
    /// When it happened, s.
    #[serde(deserialize_with = "nullable_f64")]
    pub t_s: f64,
}

/// Total variation of the commands per second, per vehicle: how much the commands chatter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandVariation {
    /// Position command r̄, m/s.
    #[serde(default, deserialize_with = "nullable_vec")]
    pub position_m: Vec<f64>,
    /// Attitude command p̄ (MRP, dimensionless), 1/s.
    #[serde(default, deserialize_with = "nullable_vec")]
    pub attitude_mrp: Vec<f64>,
}

/// `null` (how serde_json writes NaN) reads as NaN.
fn nullable_f64<'de, D: Deserializer<'de>>(deserializer: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(deserializer)?.unwrap_or(f64::NAN))
}

/// A list of numbers where `null` entries read as NaN and a `null` list as empty.
fn nullable_vec<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Vec<f64>, D::Error> {
    let values = Option::<Vec<Option<f64>>>::deserialize(deserializer)?.unwrap_or_default();
    Ok(values.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect())
}

/// Like [`nullable_vec`] but keeps a `null` list as `None` (ideal actuators).
fn nullable_opt_vec<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Option<Vec<f64>>, D::Error> {
    let values = Option::<Vec<Option<f64>>>::deserialize(deserializer)?;
    Ok(values.map(|v| v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect()))
}

/// A list of 3-vectors with `null` components read as NaN.
fn nullable_vec3<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Vec<[f64; 3]>, D::Error> {
    let values = Option::<Vec<[Option<f64>; 3]>>::deserialize(deserializer)?.unwrap_or_default();
    Ok(values.into_iter().map(|v| v.map(|x| x.unwrap_or(f64::NAN))).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A summary as `simulate` writes it, plus an unknown key and a null to show that both
    /// are accepted.
    const EXAMPLE: &str = r#"{
      "mission": "paper", "source": "simulate",
      "settings": {"guidance": "gsmc", "actuators": "rotors", "switching": "sign",
                   "duration_s": 12.0, "dt_s": 0.001, "integrator": "euler",
                   "disturbance": "mission", "boundary_layer": 0.05},
      "vehicle_ids": [1,2,3],
      "t2_s": 3.0, "vehicle_radius_m": 0.5, "min_separation_limit_m": 0.8,
      "pairs": [{"pair":[1,2], "desired_distance_m": 2.0},
                {"pair":[1,3], "desired_distance_m": 2.0},
                {"pair":[2,3], "desired_distance_m": 3.69}],
      "shape_error_max_m": 0.0012, "shape_error_rms_m": 0.0004,
      "position_error_rms_m": [0.01, 0.02, null],
      "position_error_max_m": [0.1, 0.2, 0.3],
      "attitude_error_rms_deg": [1, 2, 3], "attitude_error_max_deg": [4, 5, 6],
      "final_position_m": [[4,6,10],[5.41,4.59,10],[2,6,10]],
      "min_separation_m": {"value": 1.16, "pair": [2,3], "t_s": 1.2},
      "command_total_variation_per_s": {"position_m": [1,2,3], "attitude_mrp": [4,5,6]},
      "rotor_saturation_fraction": null,
      "a_key_from_the_future": {"x": 1}
    }"#;

    #[test]
    fn a_summary_parses_with_unknown_keys_and_nulls() {
        let summary: Summary = serde_json::from_str(EXAMPLE).expect("example parses");
        assert_eq!(summary.mission, "paper");
        assert_eq!(summary.settings.label(), "gsmc / rotors / sign");
        assert_eq!(summary.pairs.len(), 3);
        assert_eq!(summary.pairs[2].pair, [2, 3]);
        assert!(summary.position_error_rms_m[2].is_nan());
        assert_eq!(summary.rotor_saturation_fraction, None);
        assert_eq!(summary.min_separation_m.as_ref().map(|m| m.value_m), Some(1.16));
        assert!(summary.settings.entries().iter().any(|(k, v)| k == "boundary_layer" && v == "0.05"));
    }

    #[test]
    fn it_round_trips_through_json() {
        let summary: Summary = serde_json::from_str(EXAMPLE).expect("example parses");
        let text = serde_json::to_string(&summary).expect("serializes");
        let back: Summary = serde_json::from_str(&text).expect("reads back");
        assert_eq!(back.pairs, summary.pairs);
        assert_eq!(back.settings, summary.settings);
        assert_eq!(back.final_position_m, summary.final_position_m);
    }

    /// A fleet of 100 vehicles (4950 pairs, past [`COMPACT_PAIRS`]) is written compact, its
    /// one leg without the pairs it repeats, and reads back with every leg's pairs; the
    /// paper's 3 vehicles keep the indented form with both lists.
    #[test]
    fn a_large_summary_is_written_compact_and_reads_back_whole() {
        let mut summary: Summary = serde_json::from_str(EXAMPLE).expect("example parses");
        summary.pairs = (0..100u8)
            .flat_map(|i| (i + 1..100).map(move |j| (i, j)))
            .map(|(i, j)| PairSpec {
                pair: [VehicleName::Id(i), VehicleName::Id(j)],
                desired_distance_m: f64::from(j - i),
            })
            .collect();
        summary.legs = summary.leg_list();
        assert!(summary.pairs.len() > COMPACT_PAIRS && summary.legs[0].pairs == summary.pairs);
        let text = summary.to_json().unwrap();
        assert_eq!(text.lines().count(), 1, "compact");
        let pretty = serde_json::to_string_pretty(&summary).unwrap();
        assert!(
            text.len() * 4 < pretty.len(),
            "{} B against {} B indented with the leg's copy",
            text.len(),
            pretty.len()
        );
        let back: Summary = serde_json::from_str(&text).unwrap();
        assert!(back.legs[0].pairs.is_empty(), "the leg's copy is left out");
        assert_eq!(back.leg_list(), summary.legs, "and read back as the summary's");
        let small: Summary = serde_json::from_str(EXAMPLE).unwrap();
        assert_eq!(small.to_json().unwrap(), serde_json::to_string_pretty(&small).unwrap() + "\n");
    }

    fn paper() -> Mission {
        Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap()
    }

    #[test]
    fn the_true_shape_error_is_in_the_summary_only_when_a_truth_was_recorded() {
        let mission = paper();
        let offsets: Vec<Vector3<f64>> = mission.vehicles.iter().map(|v| v.offset_m).collect();
        let mut metrics =
            crate::metrics::MetricsAccumulator::new(3, shape_pairs(&offsets), mission.legs[0].formation.t2_s);
        let seen: Vec<Vector3<f64>> = offsets.iter().map(|o| o + Vector3::new(0.0, 0.0, 10.0)).collect();
        metrics.record_formation(5.0, &seen);
        let without = Summary::from_metrics(&mission, Settings::default(), &metrics.finish(), &seen, None, "fly");
        let text = serde_json::to_string_pretty(&without).expect("serializes");
        assert!(!text.contains("true_shape_error"), "{text}");
        assert_eq!((without.true_shape_error_max_m, without.true_shape_error_rms_m), (None, None));

        // Truly, the first vehicle is 2 cm east of where the companion sees it.
        let mut truth = seen.clone();
        truth[0].x += 0.02;
        metrics.record_true_formation(5.0, &truth);
        let with = Summary::from_metrics(&mission, Settings::default(), &metrics.finish(), &seen, None, "fly");
        let text = serde_json::to_string_pretty(&with).expect("serializes");
        let back: Summary = serde_json::from_str(&text).expect("reads back");
        let max_m = back.true_shape_error_max_m.expect("written");
        assert!(max_m > 0.01 && max_m <= 0.02 + 1e-12, "{max_m}");
        assert_eq!(back.true_shape_error_rms_m, with.true_shape_error_rms_m);
        assert_eq!(
            (back.shape_error_max_m, with.shape_error_max_m),
            (without.shape_error_max_m, without.shape_error_max_m)
        );
        // Beside the seen figures, and only there: the rest of the summary is the same.
        assert_eq!(with.legs[0].true_shape_error_max_m, with.true_shape_error_max_m);
        let legs = with
            .legs
            .iter()
            .map(|leg| LegSummary { true_shape_error_max_m: None, true_shape_error_rms_m: None, ..leg.clone() })
            .collect();
        let same = Summary { true_shape_error_max_m: None, true_shape_error_rms_m: None, legs, ..with };
        assert_eq!(
            serde_json::to_string_pretty(&same).expect("serializes"),
            serde_json::to_string_pretty(&without).unwrap()
        );
    }

    #[test]
    fn a_summary_without_legs_reads_as_one_leg_from_t2_with_its_pairs() {
        let summary: Summary = serde_json::from_str(EXAMPLE).expect("example parses");
        assert!(summary.legs.is_empty());
        let [leg] = &summary.leg_list()[..] else { panic!("{:?}", summary.leg_list()) };
        assert_eq!((leg.index, leg.t_start_s, leg.t_end_s, leg.shape_from_s), (0, 0.0, 12.0, 3.0));
        assert_eq!((leg.shape_error_max_m, leg.shape_error_rms_m), (Some(0.0012), Some(0.0004)));
        assert_eq!(leg.pairs, summary.pairs);
    }

    #[test]
    fn the_legs_round_trip_with_a_null_for_a_leg_without_a_sample() {
        let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/tour.toml"));
        let mission = Mission::load(path).expect("tour.toml loads");
        let mut metrics = crate::metrics::MetricsAccumulator::for_mission(&mission, 27.0);
        let line: Vec<Vector3<f64>> = mission.vehicles.iter().map(|v| v.offset_m).collect();
        for k in 0..=160 {
            metrics.record_formation(f64::from(k) * 0.05, &line);
        }
        let summary = Summary::from_metrics(&mission, Settings::default(), &metrics.finish(), &line, None, "simulate");
        let text = serde_json::to_string_pretty(&summary).expect("serializes");
        let back: Summary = serde_json::from_str(&text).expect("reads back");
        assert_eq!(back.legs, summary.legs);
        let windows: Vec<(usize, f64, f64, f64)> =
            back.legs.iter().map(|l| (l.index, l.t_start_s, l.t_end_s, l.shape_from_s)).collect();
        // Stopped at 8 s (the last sample plus one interval, 8.05 s), in the second leg.
        assert_eq!(windows[0], (0, 0.0, 7.0, 6.0));
        assert_eq!((windows[1].0, windows[1].1, windows[1].3), (1, 7.0, 17.0));
        assert!((windows[1].2 - 8.05).abs() < 1e-9, "{windows:?}");
        assert_eq!(windows[2], (2, 18.0, 18.0, 24.0));
        assert_eq!(back.legs[0].shape_error_max_m, Some(0.0));
        assert_eq!((back.legs[1].shape_error_max_m, back.legs[2].shape_error_rms_m), (None, None));
        assert!(text.contains(r#""shape_error_max_m": null"#), "{text}");
        // The square's sides of the last leg, 2.5 m, beside the line's 2, 4 and 6 m of the first.
        let distances = |k: usize| back.legs[k].pairs.iter().map(|p| p.desired_distance_m).collect::<Vec<_>>();
        assert!(distances(0).iter().all(|d| [2.0, 4.0, 6.0].iter().any(|e| (d - e).abs() < 1e-12)));
        assert!(distances(2).iter().filter(|d| (*d - 2.5).abs() < 1e-12).count() == 4, "{:?}", distances(2));
        assert_eq!(back.pairs, back.legs[0].pairs);
    }

    #[test]
    fn metrics_may_be_absent_but_the_geometry_may_not() {
        let minimal = r#"{"t2_s": 3.0, "pairs": []}"#;
        let summary: Summary = serde_json::from_str(minimal).expect("minimal parses");
        assert!(summary.position_error_rms_m.is_empty());
        let error = serde_json::from_str::<Summary>(r#"{"pairs": []}"#).expect_err("t2_s is required").to_string();
        assert!(error.contains("t2_s"), "{error}");
    }
}
