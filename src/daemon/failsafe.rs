//! The flight's failsafes on measured values, pure: each vehicle's battery against
//! `safety.min_battery_percent` and `safety.min_battery_v_per_cell`, and each measured position
//! against the mission's `[limits] geofence`. The flight calls [`FailsafeMonitor::check`] with
//! its mission time and what the links hold; a [`Trigger`] names the vehicle, the value, the
//! key and the action the mission asks for (`fly.on_low_battery`, `fly.on_geofence`), which the
//! flight asks of its dispatcher as [`FailsafeAction::command`] from
//! [`crate::daemon::operator::CommandSource::Failsafe`]. No clocks, no links: time is passed in.
//!
//! Each kind triggers at most once per monitor (once per flight): after its action the
//! formation is landing, returning or holding, and a second trigger of the same kind would
//! only repeat the request.

use std::collections::BTreeMap;

use nalgebra::Vector3;

use crate::daemon::operator::OperatorCommand;
use crate::link::battery::BatteryReading;
use crate::mission::{FailsafeAction, Geofence, Mission};

/// How long a battery reading must stay below its bound before it triggers, s. A pack's
/// voltage sags by `I R` under a burst of thrust (a climb, a gust, a leg's acceleration) and
/// recovers as soon as the load eases, and a charge estimate from the voltage dips with it;
/// a second outlasts such a burst of the mission's S-curves and spans five SYS_STATUS at PX4's
/// 5 Hz, so neither one sagging report nor a momentary load can land the formation, while a
/// pack that is really low stays low and is acted on a second later.
pub const BATTERY_HOLD_S: f64 = 1.0;

/// How far beyond the geofence a measured position must be before it triggers, m. The
/// references are certified inside the fence (`check`), and the law holds the vehicles within
/// millimetres of them; a vehicle whose reference rides on the fence is still seen outside
/// it by its estimate's noise: 5 cm is five sigmas of an RTK fix (config/worlds/outdoor.toml,
/// 1 cm) and a hundred of motion capture (0.5 mm), and small against any fence's clearance
/// to what it keeps the formation from.
pub const GEOFENCE_MARGIN_M: f64 = 0.05;

impl FailsafeAction {
    /// The operator's command that carries the action out.
    pub fn command(self) -> OperatorCommand {
        match self {
            FailsafeAction::Return => OperatorCommand::Return,
            FailsafeAction::Land => OperatorCommand::Land,
            FailsafeAction::HoldAll => OperatorCommand::Hold,
        }
    }
}

/// A vehicle's battery as the monitor reads it (a [`BatteryReading`] without its arrival time);
/// a value that is `None`, not finite or out of its physical range is unknown.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BatterySample {
    /// The pack's voltage under load, V.
    pub voltage_v: Option<f64>,
    /// Remaining charge, percent from 0 to 100.
    pub remaining_percent: Option<f64>,
    /// The lowest cell's voltage under load, V.
    pub cell_voltage_v: Option<f64>,
}

impl From<&BatteryReading> for BatterySample {
    fn from(reading: &BatteryReading) -> BatterySample {
        BatterySample {
            voltage_v: reading.voltage_v,
            remaining_percent: reading.remaining_percent,
            cell_voltage_v: reading.cell_voltage_v,
        }
    }
}

/// What the monitor is told of one vehicle at one check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleSample {
    /// The vehicle's system id.
    pub id: u8,
    /// Its newest battery reading; `None`: none yet.
    pub battery: Option<BatterySample>,
    /// Its newest measured position, mission frame ENU, m (the telemetry, not the reference);
    /// `None`: none yet.
    pub position_m: Option<Vector3<f64>>,
}

/// Which of a battery's bounds a reading crossed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum BatteryMeasure {
    /// Remaining charge, against `safety.min_battery_percent`.
    Percent,
    /// One cell's voltage, against `safety.min_battery_v_per_cell`.
    CellVoltage,
}

impl BatteryMeasure {
    /// The mission key of the bound.
    pub fn key(self) -> &'static str {
        match self {
            BatteryMeasure::Percent => "safety.min_battery_percent",
            BatteryMeasure::CellVoltage => "safety.min_battery_v_per_cell",
        }
    }

    /// `value` as a message writes it, with its unit.
    fn show(self, value: f64) -> String {
        match self {
            BatteryMeasure::Percent => format!("{value:.1} %"),
            BatteryMeasure::CellVoltage => format!("{value:.3} V a cell"),
        }
    }
}

/// What triggered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kind {
    /// A battery reading stayed below its bound for [`BATTERY_HOLD_S`].
    LowBattery {
        /// Which bound.
        measure: BatteryMeasure,
        /// Mission time of the first check that saw it below, s.
        below_since_s: f64,
    },
    /// A measured position more than [`GEOFENCE_MARGIN_M`] outside the geofence.
    Geofence {
        /// The position, mission frame ENU, m.
        position_m: Vector3<f64>,
    },
}

/// A failsafe that triggered: what, which vehicle, the value against its bound, and the action.
#[derive(Debug, Clone, PartialEq)]
pub struct Trigger {
    /// What triggered.
    pub kind: Kind,
    /// The vehicle's system id.
    pub vehicle: u8,
    /// The measured value: percent, volts a cell, or metres outside the fence.
    pub value: f64,
    /// Its bound: the key's value, or for the geofence [`GEOFENCE_MARGIN_M`].
    pub bound: f64,
    /// What the mission asks for (`fly.on_low_battery`, `fly.on_geofence`).
    pub action: FailsafeAction,
    /// Mission time of the check that triggered, s.
    pub t_s: f64,
    /// One line for the log, STATUSTEXT and the record, naming the vehicle, the value, the
    /// key and the action.
    pub message: String,
}

/// The battery bounds of a mission (`[safety]`).
#[derive(Debug, Clone, Copy, PartialEq)]
struct BatteryBounds {
    min_percent: Option<f64>,
    min_cell_v: Option<f64>,
    cells: Option<u8>,
}

impl BatteryBounds {
    /// The reading of `measure` in `sample` and its bound, when both are known: one cell's
    /// voltage is BATTERY_STATUS's lowest cell, else the pack's over `safety.battery_cells`.
    fn value_and_bound(&self, measure: BatteryMeasure, sample: &BatterySample) -> Option<(f64, f64)> {
        let usable = |x: Option<f64>, high: f64| x.filter(|x| x.is_finite() && (0.0..=high).contains(x));
        match measure {
            BatteryMeasure::Percent => Some((usable(sample.remaining_percent, 100.0)?, self.min_percent?)),
            BatteryMeasure::CellVoltage => {
                let per_cell = || Some(usable(sample.voltage_v, f64::MAX)? / f64::from(self.cells?));
                let cell_v = usable(sample.cell_voltage_v, f64::MAX).or_else(per_cell)?;
                Some((cell_v, self.min_cell_v?))
            }
        }
    }
}

/// The failsafes of one flight: the bounds and actions of its mission, and what it has seen.
#[derive(Debug, Clone)]
pub struct FailsafeMonitor {
    battery: BatteryBounds,
    geofence: Option<Geofence>,
    on_low_battery: FailsafeAction,
    on_geofence: FailsafeAction,
    /// Mission time of the first check that saw each vehicle's measure below its bound, in a
    /// row (removed at the first check that does not).
    below_since_s: BTreeMap<(u8, BatteryMeasure), f64>,
    battery_triggered: bool,
    geofence_triggered: bool,
}

impl FailsafeMonitor {
    /// The failsafes `mission` asks for; one without battery bounds or a geofence never
    /// triggers that kind.
    pub fn new(mission: &Mission) -> FailsafeMonitor {
        let safety = &mission.safety;
        FailsafeMonitor {
            battery: BatteryBounds {
                min_percent: safety.min_battery_percent,
                min_cell_v: safety.min_battery_v_per_cell,
                cells: safety.battery_cells,
            },
            geofence: mission.limits.geofence.clone(),
            on_low_battery: mission.fly.on_low_battery,
            on_geofence: mission.fly.on_geofence,
            below_since_s: BTreeMap::new(),
            battery_triggered: false,
            geofence_triggered: false,
        }
    }

    /// True when the mission gives the monitor nothing to watch.
    pub fn is_idle(&self) -> bool {
        self.geofence.is_none() && self.battery.min_percent.is_none() && self.battery.min_cell_v.is_none()
    }

    /// The failsafe `vehicles` trigger at mission time `t_s`, if any: a geofence excursion at
    /// once, a low battery once it has stayed below its bound for [`BATTERY_HOLD_S`] of the
    /// calls' times. When both are due, the geofence comes first and the battery at the next
    /// call. Unknown, non-finite and out-of-range values are ignored, and an unknown battery
    /// value ends a dip (the hold is measured over readings known to be low). A non-finite
    /// `t_s` is ignored.
    pub fn check(&mut self, t_s: f64, vehicles: &[VehicleSample]) -> Option<Trigger> {
        if !t_s.is_finite() {
            return None;
        }
        let battery = self.battery_due(t_s, vehicles);
        if let Some(trigger) = self.geofence_due(t_s, vehicles) {
            self.geofence_triggered = true;
            return Some(trigger);
        }
        if battery.is_some() {
            self.battery_triggered = true;
        }
        battery
    }

    /// Updates every vehicle's dips; the first (in `vehicles`' order, charge before voltage)
    /// that has lasted [`BATTERY_HOLD_S`], unless a low battery triggered already.
    fn battery_due(&mut self, t_s: f64, vehicles: &[VehicleSample]) -> Option<Trigger> {
        if self.battery_triggered {
            return None;
        }
        let mut due = None;
        for vehicle in vehicles {
            for measure in [BatteryMeasure::Percent, BatteryMeasure::CellVoltage] {
                let key = (vehicle.id, measure);
                let low = vehicle
                    .battery
                    .and_then(|b| self.battery.value_and_bound(measure, &b))
                    .filter(|(value, bound)| value < bound);
                let Some((value, bound)) = low else {
                    self.below_since_s.remove(&key);
                    continue;
                };
                let since_s = *self.below_since_s.entry(key).or_insert(t_s);
                if due.is_none() && t_s - since_s >= BATTERY_HOLD_S {
                    due = Some(self.low_battery(t_s, vehicle.id, measure, since_s, (value, bound)));
                }
            }
        }
        due
    }

    fn low_battery(
        &self,
        t_s: f64,
        vehicle: u8,
        measure: BatteryMeasure,
        below_since_s: f64,
        (value, bound): (f64, f64),
    ) -> Trigger {
        let action = self.on_low_battery;
        let message = format!(
            "vehicle {vehicle}: battery {} below {} = {bound} (fly.on_low_battery = \"{action}\")",
            measure.show(value),
            measure.key()
        );
        Trigger { kind: Kind::LowBattery { measure, below_since_s }, vehicle, value, bound, action, t_s, message }
    }

    /// The first vehicle (in `vehicles`' order) measured more than [`GEOFENCE_MARGIN_M`]
    /// outside the fence, unless the geofence triggered already.
    fn geofence_due(&self, t_s: f64, vehicles: &[VehicleSample]) -> Option<Trigger> {
        let fence = self.geofence.as_ref().filter(|_| !self.geofence_triggered)?;
        vehicles.iter().find_map(|vehicle| {
            let position_m = vehicle.position_m.filter(|p| p.iter().all(|x| x.is_finite()))?;
            let outside_m = fence.outside_by_m(&position_m);
            (outside_m > GEOFENCE_MARGIN_M).then(|| {
                let action = self.on_geofence;
                let message = format!(
                    "vehicle {}: {outside_m:.3} m outside limits.geofence at ({:.3}, {:.3}, {:.3}) m, beyond its \
                     {GEOFENCE_MARGIN_M} m margin (fly.on_geofence = \"{action}\")",
                    vehicle.id, position_m.x, position_m.y, position_m.z
                );
                Trigger {
                    kind: Kind::Geofence { position_m },
                    vehicle: vehicle.id,
                    value: outside_m,
                    bound: GEOFENCE_MARGIN_M,
                    action,
                    t_s,
                    message,
                }
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    const TOUR: &str = include_str!("../../config/tour.toml");

    /// config/tour.toml (its geofence the box from (-1, -2, -0.5) to (7, 24, 7) m) with
    /// `safety` added to its `[safety]` and `fly` to its `[fly]`.
    fn tour(safety: &str, fly: &str) -> FailsafeMonitor {
        let text = TOUR.replacen("\n[safety]\n", &format!("\n[safety]\n{safety}\n"), 1).replacen(
            "\n[fly]\n",
            &format!("\n[fly]\n{fly}\n"),
            1,
        );
        FailsafeMonitor::new(&Mission::parse(&text, Path::new("tour.toml")).unwrap())
    }

    fn percent(id: u8, remaining_percent: f64) -> VehicleSample {
        let battery = BatterySample { remaining_percent: Some(remaining_percent), ..BatterySample::default() };
        VehicleSample { id, battery: Some(battery), position_m: Some(Vector3::new(3.0, 10.0, 5.0)) }
    }

    fn at(id: u8, position_m: Vector3<f64>) -> VehicleSample {
        VehicleSample { id, battery: None, position_m: Some(position_m) }
    }

    /// Checks every 0.1 s from `from_ds` to `to_ds` tenths of a second (exact binary times),
    /// vehicle 2 at `remaining(t_s)` and vehicle 1 at a full pack; the triggers, in order.
    fn run(monitor: &mut FailsafeMonitor, from_ds: u32, to_ds: u32, remaining: impl Fn(f64) -> f64) -> Vec<Trigger> {
        (from_ds..=to_ds)
            .filter_map(|k| {
                let t_s = f64::from(k) / 10.0;
                monitor.check(t_s, &[percent(1, 100.0), percent(2, remaining(t_s))])
            })
            .collect()
    }

    #[test]
    fn a_half_second_dip_does_not_trigger_and_a_1_2_second_one_does_a_second_in() {
        let mut monitor = tour("min_battery_percent = 15.0", "");
        // Below from 2.0 to 2.5 s, back at 2.6 s.
        let dip = |t_s: f64| if (2.0..2.55).contains(&t_s) { 14.0 } else { 40.0 };
        assert_eq!(run(&mut monitor, 0, 40, dip), vec![]);
        // Below from 5.0 to 6.2 s: triggers at the first check a second after 5.0 s.
        let dip = |t_s: f64| if (5.0..6.25).contains(&t_s) { 14.8 } else { 40.0 };
        let triggers = run(&mut monitor, 41, 80, dip);
        assert_eq!(triggers.len(), 1, "{triggers:?}");
        let trigger = &triggers[0];
        assert_eq!((trigger.t_s, trigger.vehicle, trigger.value, trigger.bound), (6.0, 2, 14.8, 15.0));
        assert_eq!(trigger.kind, Kind::LowBattery { measure: BatteryMeasure::Percent, below_since_s: 5.0 });
        assert_eq!((trigger.action, trigger.action.command()), (FailsafeAction::Land, OperatorCommand::Land));
        assert_eq!(
            trigger.message,
            "vehicle 2: battery 14.8 % below safety.min_battery_percent = 15 (fly.on_low_battery = \"land\")"
        );
    }

    #[test]
    fn the_cell_voltage_is_the_lowest_reported_cell_else_the_pack_over_its_cells() {
        let mut monitor = tour("min_battery_v_per_cell = 3.3\nbattery_cells = 4", "on_low_battery = \"return\"");
        // 13.6 V over 4 cells is 3.4 V: above; a reported lowest cell of 3.25 V is below.
        let pack = |voltage_v: f64, cell_voltage_v: Option<f64>| VehicleSample {
            id: 3,
            battery: Some(BatterySample { voltage_v: Some(voltage_v), remaining_percent: Some(50.0), cell_voltage_v }),
            position_m: None,
        };
        assert_eq!(monitor.check(0.0, &[pack(13.6, None)]), None);
        assert_eq!(monitor.check(2.0, &[pack(13.6, None)]), None);
        assert_eq!(monitor.check(3.0, &[pack(13.6, Some(3.25))]), None);
        let trigger = monitor.check(4.0, &[pack(13.6, Some(3.25))]).expect("a second below");
        assert_eq!((trigger.vehicle, trigger.value, trigger.bound, trigger.t_s), (3, 3.25, 3.3, 4.0));
        assert_eq!(trigger.action.command(), OperatorCommand::Return);
        assert_eq!(
            trigger.message,
            "vehicle 3: battery 3.250 V a cell below safety.min_battery_v_per_cell = 3.3 (fly.on_low_battery = \"return\")"
        );
        // From the pack alone: 12.8 V over 4 cells, 3.2 V.
        let mut monitor = tour("min_battery_v_per_cell = 3.3\nbattery_cells = 4", "");
        assert_eq!(monitor.check(10.0, &[pack(12.8, None)]), None);
        let trigger = monitor.check(11.0, &[pack(12.8, None)]).expect("a second below");
        assert!((trigger.value - 3.2).abs() < 1e-12, "{trigger:?}");
    }

    #[test]
    fn a_position_0_2_m_outside_the_fence_triggers_at_once_and_4_cm_does_not() {
        let mut monitor = tour("", "");
        let inside = Vector3::new(3.0, 10.0, 5.0);
        assert_eq!(monitor.check(0.0, &[at(1, inside), at(2, Vector3::new(7.04, 10.0, 5.0))]), None);
        let trigger = monitor.check(0.01, &[at(1, inside), at(4, Vector3::new(7.2, 10.0, 5.0))]).expect("0.2 m out");
        assert_eq!((trigger.vehicle, trigger.bound, trigger.t_s), (4, GEOFENCE_MARGIN_M, 0.01));
        assert!((trigger.value - 0.2).abs() < 1e-12, "{trigger:?}");
        assert_eq!(trigger.kind, Kind::Geofence { position_m: Vector3::new(7.2, 10.0, 5.0) });
        assert_eq!((trigger.action, trigger.action.command()), (FailsafeAction::HoldAll, OperatorCommand::Hold));
        assert_eq!(
            trigger.message,
            "vehicle 4: 0.200 m outside limits.geofence at (7.200, 10.000, 5.000) m, beyond its 0.05 m margin \
             (fly.on_geofence = \"hold-all\")"
        );
    }

    #[test]
    fn each_kind_triggers_once_and_a_geofence_goes_before_a_battery_due_at_the_same_check() {
        let mut monitor = tour("min_battery_percent = 30.0", "on_geofence = \"land\"");
        // Vehicle 1 at 20 %, vehicle 2 at 25 %: both low from 0 s; vehicle 1 at `position_m`.
        let vehicles = |position_m: Vector3<f64>| {
            [VehicleSample { position_m: Some(position_m), ..percent(1, 20.0) }, percent(2, 25.0)]
        };
        let (inside, outside) = (Vector3::new(3.0, 10.0, 5.0), Vector3::new(3.0, 25.0, 5.0));
        assert_eq!(monitor.check(0.0, &vehicles(inside)), None);
        // At 1.0 s both are due: the geofence now (1 m beyond y = 24), the battery next.
        let first = monitor.check(1.0, &vehicles(outside)).expect("geofence");
        assert_eq!((first.vehicle, first.action), (1, FailsafeAction::Land));
        assert!(matches!(first.kind, Kind::Geofence { .. }) && (first.value - 1.0).abs() < 1e-12, "{first:?}");
        let second = monitor.check(1.1, &vehicles(outside)).expect("battery");
        assert_eq!((second.vehicle, second.value, second.bound), (1, 20.0, 30.0));
        assert_eq!(second.kind, Kind::LowBattery { measure: BatteryMeasure::Percent, below_since_s: 0.0 });
        // Still outside, still low, vehicle 2 low for long: nothing more, ever.
        for k in 12..100 {
            let t_s = f64::from(k) / 10.0;
            assert_eq!(monitor.check(t_s, &vehicles(outside)), None, "at {t_s} s");
        }
    }

    #[test]
    fn nan_and_unknown_readings_are_ignored_and_an_unknown_one_ends_a_dip() {
        let mut monitor = tour("min_battery_percent = 30.0\nmin_battery_v_per_cell = 3.3\nbattery_cells = 4", "");
        let nan = Vector3::new(f64::NAN, 0.0, 5.0);
        let bad = [
            BatterySample {
                voltage_v: Some(f64::NAN),
                remaining_percent: Some(f64::NAN),
                cell_voltage_v: Some(f64::NAN),
            },
            BatterySample { voltage_v: Some(-12.0), remaining_percent: Some(-1.0), cell_voltage_v: Some(-3.0) },
            BatterySample { voltage_v: Some(f64::INFINITY), remaining_percent: Some(250.0), cell_voltage_v: None },
            BatterySample::default(),
        ];
        for k in 0..=30 {
            let t_s = f64::from(k) / 10.0;
            let battery = Some(bad[k as usize % bad.len()]);
            let vehicles = [
                VehicleSample { id: 1, battery, position_m: Some(nan) },
                VehicleSample { id: 2, battery: None, position_m: None },
            ];
            assert_eq!(monitor.check(t_s, &vehicles), None, "at {t_s} s");
        }
        assert_eq!(monitor.check(f64::NAN, &[percent(1, 1.0)]), None);
        // Low from 4.0 s, unknown at 4.7 s, low again from 4.8 s: a second from 4.8 s.
        let dip = |t_s: f64| if (4.65..4.75).contains(&t_s) { f64::NAN } else { 10.0 };
        let triggers = run(&mut monitor, 40, 60, dip);
        assert_eq!(triggers.len(), 1, "{triggers:?}");
        assert_eq!(triggers[0].t_s, 5.8);
        assert_eq!(triggers[0].kind, Kind::LowBattery { measure: BatteryMeasure::Percent, below_since_s: 4.8 });
    }

    #[test]
    fn a_mission_without_bounds_or_fence_watches_nothing() {
        let paper = include_str!("../../config/paper.toml");
        let mut monitor = FailsafeMonitor::new(&Mission::parse(paper, Path::new("paper.toml")).unwrap());
        assert!(monitor.is_idle());
        let far = at(1, Vector3::new(1e6, 0.0, 0.0));
        for k in 0..30 {
            assert_eq!(monitor.check(f64::from(k), &[percent(2, 0.0), far]), None);
        }
        assert!(!tour("", "").is_idle());
    }
}
