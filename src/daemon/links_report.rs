//! `links.json`: every vehicle's link figures (counters, sequence loss, TIMESYNC) and the
//! control loop's (tick lateness, compute time, telemetry-to-setpoint latency), rewritten
//! every second during a flight and at its end.

use serde::Serialize;

use super::control::{LoopStatus, LossEvent};
use super::flight::Flight;
use super::stats::Percentiles;
use crate::cpu_latency::CpuLatencyStatus;
use crate::link::LinkCounters;
use crate::rt_priority::RtPriorityStatus;
use crate::sync::lock;

/// `links.json`: one entry per vehicle and the loop's figures.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LinksReport {
    /// How the loop was clocked: `realtime` or `lockstep`.
    pub pacing: String,
    /// Guidance rate, Hz.
    pub rate_hz: f64,
    /// One entry per vehicle, in mission order.
    pub vehicles: Vec<VehicleLinkReport>,
    /// Tick lateness, µs (real time).
    pub tick_lateness_us: Percentiles,
    /// Compute and send time of one tick for all vehicles, µs.
    pub tick_compute_us: Percentiles,
    /// Telemetry arrival to setpoint send, µs.
    pub telemetry_to_setpoint_us: Percentiles,
    /// Ticks skipped by a late loop.
    pub missed_ticks: u64,
    /// PX4-route setpoints with a `thrust_body` component clamped to ±1, all vehicles.
    pub thrust_body_clamps: u64,
    /// Tick phase shift of the telemetry alignment, µs.
    pub phase_shift_us: Option<f64>,
    /// Spread of one period's telemetry arrivals found by the alignment, µs.
    pub arrival_spread_us: Option<f64>,
    /// Ticks run, the hold's included.
    pub ticks: u64,
    /// Locks the control thread took per tick, on average (each vehicle's link state once
    /// to read it and once to note what its setpoints answer, plus the loop's own).
    pub tick_lock_takes: f64,
    /// What the vehicles' `discrete-gsmc` predictions did, summed: physics steps advanced by
    /// the closed loop's linear map and stepped (a rotor near a limit), and the states they
    /// kept (`null`: no vehicle flies one).
    pub predictor: Option<crate::guidance::discrete::PredictorSteps>,
    /// Every loss, in the order detected.
    pub losses: Vec<LossEvent>,
    /// Lifecycle steps and the loop clock when each began, s.
    pub steps: Vec<(String, f64)>,
    /// The CPU wake-up latency bound of the flight.
    pub cpu_latency: CpuLatencyStatus,
    /// The control thread's real-time scheduling (`SCHED_FIFO`) during the flight.
    pub rt_priority: RtPriorityStatus,
    /// What went to the ground stations (`fly --gcs`), at the end of the flight.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gcs: Option<super::GcsCounts>,
}

/// One vehicle's link figures.
#[derive(Debug, Clone, Default, Serialize)]
pub struct VehicleLinkReport {
    /// The vehicle, by its name (its system id; `NAME/ID` on a mission's network).
    pub vehicle: crate::mission::VehicleName,
    /// The companion's socket for this vehicle, `ip:port`.
    pub(crate) local_address: String,
    /// Where the vehicle's datagrams go, `ip:port` (`None`: never learned).
    pub(crate) peer: Option<String>,
    /// Counters, sequence loss and TIMESYNC.
    pub counters: LinkCounters,
    /// Loss fraction of the vehicle's frames (sequence gaps).
    pub loss_fraction: f64,
    /// Vehicle clock at mission t = 0, µs.
    pub vehicle_time_at_start_us: Option<u64>,
    /// Age of the newest data at the last tick, s.
    pub(crate) last_age_s: Option<f64>,
    /// Where the daemon believes the vehicle is: its newest telemetry's position, ground ENU,
    /// m, and that sample's time on the vehicle's clock, µs.
    pub believed_position_m: Option<[f64; 3]>,
    /// See `believed_position_m`.
    pub believed_at_us: Option<u64>,
    /// The loop delay `discrete-gsmc` predicts over: from a sample to the instant a command
    /// answering it acts, less the companion's holding of the sample, ms (median of the last
    /// measurements).
    pub delay_estimate_ms: Option<f64>,
    /// What the delay was measured from: `echo` (the vehicle's report of the setpoint in
    /// effect) or `timesync` (the sample's age on arrival and half the round trip).
    pub(crate) delay_source: Option<crate::link::delay::DelaySource>,
    pub(crate) delay_measurements: u64,
    /// A second sequence stream on the link (docs/PROTOCOL.md "Link integrity"); absent while
    /// there is none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spoofing: Option<crate::link::SpoofingAlarm>,
    /// The PX4 route's hover `thrust_body` and its margin to the clamp (docs/PX4.md); absent
    /// on the pair's route.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub px4_hover: Option<super::control::route::Px4Hover>,
}

/// `links.json`: the flight's links and loop as `status` shows them.
pub(super) fn links_report(flight: &Flight, status: &LoopStatus) -> LinksReport {
    let (links, options) = (&flight.links, &flight.options);
    LinksReport {
        pacing: flight.pacing.name().to_owned(),
        rate_hz: options.rate_hz,
        vehicles: links
            .iter()
            .enumerate()
            .map(|(i, link)| {
                let state = link.state();
                let believed = state.telemetry().map(|t| t.sample);
                VehicleLinkReport {
                    vehicle: link.vehicle_label(),
                    local_address: link.local_address().to_string(),
                    peer: link.peer().map(|p| p.to_string()),
                    loss_fraction: state.counters.autopilot_sequence.counts().loss_fraction(),
                    counters: state.counters.clone(),
                    vehicle_time_at_start_us: status.vehicle_time_at_start_us.get(i).copied().flatten(),
                    last_age_s: status.ages_s.get(i).copied().flatten(),
                    believed_position_m: believed.map(|s| s.state.position_m.into()),
                    believed_at_us: believed.map(|s| s.time_us),
                    delay_estimate_ms: state.delay.estimate_us().map(|us| us as f64 * 1e-3),
                    delay_source: state.delay.source(),
                    delay_measurements: state.delay.measurements(),
                    spoofing: state.spoofing,
                    px4_hover: flight.control.px4_hover(i),
                }
            })
            .collect(),
        tick_lateness_us: status.lateness,
        tick_compute_us: status.compute,
        telemetry_to_setpoint_us: status.telemetry_to_setpoint,
        missed_ticks: status.missed_ticks,
        thrust_body_clamps: status.thrust_body_clamps,
        phase_shift_us: status.phase_shift_us,
        arrival_spread_us: status.arrival_spread_us,
        ticks: status.ticks,
        tick_lock_takes: status.lock_takes as f64 / status.ticks.max(1) as f64,
        predictor: status.predictor,
        losses: status.losses.clone(),
        steps: lock(&flight.steps).clone(),
        gcs: None,
        cpu_latency: flight.scheduling.cpu_latency.clone(),
        rt_priority: flight.scheduling.rt_priority.clone(),
    }
}
