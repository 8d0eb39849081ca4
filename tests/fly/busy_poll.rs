//! The short real-time flight with `--busy-poll`: the control thread spins before each tick,
//! reading the vehicles' sockets itself. It flies as well as the blocking loop, and
//! telemetry is read on the control thread (its own counter): 88–95% of the datagrams in
//! most flights, once 3% (the receive task, when awake on the other core, wins the race).
//! Like every flight of this binary it has the machine to itself (`common::alone`), so no
//! other flight shares the cores with the spinning thread.

use formation::daemon::FlyOutcome;
use formation::sitl_world::SitlOptions;

use crate::common;

#[test]
fn busy_polled_flight_completes_and_reads_telemetry_on_the_control_thread() {
    let _alone = common::alone();
    let mission = common::mission("short.toml");
    // Also the one flight without the CPU wake-up latency bound (`--cpu-latency off`).
    let options = |o: &mut formation::daemon::FlyOptions| {
        o.busy_poll = true;
        o.cpu_latency_us = None;
    };
    let flown = common::fly(&mission, SitlOptions::ephemeral(), options, |_| {}, "fly-busy-poll");
    let report = &flown.report;
    assert!(matches!(report.outcome, FlyOutcome::Completed { .. }), "{}", report.outcome);
    assert_eq!(report.links.cpu_latency, formation::cpu_latency::CpuLatencyStatus::Off);
    let summary = report.summary.as_ref().expect("a summary");
    eprintln!(
        "shape error max {:?} m; longest stall {:.1} ms; telemetry→setpoint p50 {} µs p99 {} µs",
        summary.shape_error_max_m,
        flown.longest_stall_s() * 1e3,
        report.links.telemetry_to_setpoint_us.p50_us,
        report.links.telemetry_to_setpoint_us.p99_us
    );
    flown.assert_shape_error_within_stall_allowance();
    common::assert_finals_within(summary, &mission, 0.05);
    for v in &report.links.vehicles {
        let c = &v.counters;
        eprintln!(
            "vehicle {}: {} of {} datagrams read by the control thread",
            v.vehicle, c.datagrams_polled, c.datagrams_in
        );
        // About 4 s of mission and 0.5 s of hold at 1 kHz: most of the ~4500 samples in the
        // busy-poll windows are read by the control thread.
        assert!(
            c.datagrams_polled > 1000,
            "vehicle {}: {} of {} datagrams polled",
            v.vehicle,
            c.datagrams_polled,
            c.datagrams_in
        );
        assert!(c.datagrams_polled <= c.datagrams_in);
        assert_eq!(c.rejected_telemetry, 0);
    }
}
