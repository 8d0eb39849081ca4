//! The live status of a flight: its line (`status_line`, pure), the bar that shows it on a
//! terminal, and the writer the binary's log lines go through: while the bar is shown, a line
//! is printed above it (the bar is lifted, the line written, the bar redrawn), so no step
//! leaves a frozen copy of the bar behind.

use std::io::Write;
use std::sync::Mutex;

use crate::link::codec::Px4Mode;
use crate::sync::lock;

/// The bar shown now, if any.
static BAR: Mutex<Option<indicatif::ProgressBar>> = Mutex::new(None);

/// Log lines to stderr, above the live status bar when there is one (for
/// `tracing_subscriber::fmt().with_writer(|| LogWriter)`).
#[derive(Debug, Default, Clone, Copy)]
pub struct LogWriter;

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let bar = lock(&BAR).clone();
        match bar {
            Some(bar) => bar.suspend(|| std::io::stderr().write_all(buf)).map(|()| buf.len()),
            None => std::io::stderr().write(buf),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

/// The shown bar; dropping it (the flight's side task ends or is aborted) clears it from the
/// terminal.
pub(super) struct LiveBar {
    bar: indicatif::ProgressBar,
}

impl LiveBar {
    /// A spinner with a message, shown from now on.
    pub(super) fn show() -> LiveBar {
        let bar = indicatif::ProgressBar::new_spinner();
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        *lock(&BAR) = Some(bar.clone());
        LiveBar { bar }
    }

    /// Shows `line`.
    pub(super) fn set(&self, line: String) {
        self.bar.set_message(line);
        self.bar.tick();
    }
}

impl Drop for LiveBar {
    fn drop(&mut self) {
        *lock(&BAR) = None;
        self.bar.finish_and_clear();
    }
}

/// One vehicle in the status line.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct VehicleStatus {
    /// Its name (its system id; `NAME/ID` on a mission's network).
    pub(crate) id: crate::mission::VehicleName,
    /// Mode and armed, from its last heartbeat.
    pub(crate) heartbeat: Option<(Px4Mode, bool)>,
    /// Age of its newest telemetry at the loop's last tick, s.
    pub(crate) telemetry_age_s: Option<f64>,
    /// Lost, and not back.
    pub(crate) lost: bool,
    /// The loop delay estimate, µs.
    pub(crate) delay_us: Option<u64>,
    /// Its autopilot's frames: lost, late and copied (shown when any is not 0).
    pub(crate) sequence: crate::link::stats::SequenceCounts,
    /// Its link showed a second sequence stream.
    pub(crate) spoofed: bool,
}

/// What the status line shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct StatusFacts<'a> {
    /// The lifecycle step, by name (shown before the mission).
    pub(crate) step: &'a str,
    /// Mission time, s, once started.
    pub(crate) mission_t_s: Option<f64>,
    /// `fly.duration_s`.
    pub(crate) duration_s: f64,
    /// `fly.hold_s`.
    pub(crate) hold_s: f64,
    /// Every vehicle, in mission order.
    pub(crate) vehicles: &'a [VehicleStatus],
    /// The shape error now, m.
    pub(crate) shape_error_m: Option<f64>,
    /// The leg flown now, for a mission of more than one leg.
    pub(crate) leg: Option<LegFacts>,
    /// Tick lateness p99, µs (real time only).
    pub(crate) lateness_p99_us: Option<f64>,
}

/// The leg a mission of several is flying, numbered from 0 as `legs[k]` and summary.json.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LegFacts {
    /// The leg, from 0.
    pub(crate) index: usize,
    /// How many legs the mission has.
    pub(crate) count: usize,
    /// Mission time it starts, s.
    pub(crate) start_s: f64,
    /// Mission time it ends (the next leg's start, or `fly.duration_s`), s.
    pub(crate) end_s: f64,
}

/// The line: phase and progress (and the leg, `leg 1 (7.0–18.0 s) of legs 0–2`), each vehicle's mode, arming and telemetry age in words, the
/// shape error, the loop's lateness.
pub(crate) fn status_line(facts: &StatusFacts<'_>) -> String {
    let mut line = match facts.mission_t_s {
        Some(t) if t <= facts.duration_s => format!("mission {t:6.2} / {:.2} s", facts.duration_s),
        Some(t) => format!("hold {:.2} / {:.2} s", t - facts.duration_s, facts.hold_s),
        None => facts.step.to_owned(),
    };
    if let Some(leg) = facts.leg.filter(|_| facts.mission_t_s.is_some_and(|t| t <= facts.duration_s)) {
        line.push_str(&format!(
            " | leg {} ({:.1}–{:.1} s) of legs 0–{}",
            leg.index,
            leg.start_s,
            leg.end_s,
            leg.count.saturating_sub(1)
        ));
    }
    for v in facts.vehicles {
        // `v3` by its id alone; a network's name, `a/3`, is a word of its own.
        match &v.id {
            crate::mission::VehicleName::Id(id) => line.push_str(&format!(" | v{id} ")),
            named => line.push_str(&format!(" | {named} ")),
        }
        match v.heartbeat {
            Some((mode, armed)) => line.push_str(&format!("{mode} {}", if armed { "armed" } else { "disarmed" })),
            None => line.push_str("no heartbeat"),
        }
        match v.telemetry_age_s {
            _ if v.lost => line.push_str(", LOST"),
            Some(a) => line.push_str(&format!(", telemetry {:.0} ms old", a * 1e3)),
            None => line.push_str(", no telemetry"),
        }
        if let Some(delay_us) = v.delay_us {
            line.push_str(&format!(", loop delay {:.1} ms", delay_us as f64 * 1e-3));
        }
        let s = v.sequence;
        if s.lost + s.late + s.duplicates > 0 {
            line.push_str(&format!(", frames lost {} late {} copies {}", s.lost, s.late, s.duplicates));
        }
        if v.spoofed {
            line.push_str(", SECOND SEQUENCE STREAM");
        }
    }
    if let Some(e) = facts.shape_error_m {
        line.push_str(&format!(" | shape error {:.1} mm", e * 1e3));
    }
    if let Some(p99) = facts.lateness_p99_us {
        line.push_str(&format!(" | tick late p99 {p99:.0} µs"));
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_shows_progress_phase_mode_and_telemetry_age_in_words() {
        let flying = VehicleStatus {
            id: 1.into(),
            heartbeat: Some((Px4Mode::Offboard, true)),
            telemetry_age_s: Some(0.0012),
            lost: false,
            delay_us: Some(2500),
            sequence: Default::default(),
            spoofed: false,
        };
        let sequence =
            crate::link::stats::SequenceCounts { received: 900, lost: 3, late: 5, duplicates: 2, ..flying.sequence };
        let lost = VehicleStatus {
            id: 2.into(),
            heartbeat: Some((Px4Mode::Hold, false)),
            lost: true,
            sequence,
            spoofed: true,
            ..flying
        };
        let silent = VehicleStatus { id: 3.into(), heartbeat: None, telemetry_age_s: None, delay_us: None, ..flying };
        let vehicles = [flying, lost, silent];
        let facts = StatusFacts {
            step: "mission",
            mission_t_s: Some(3.2),
            duration_s: 12.0,
            hold_s: 2.0,
            vehicles: &vehicles,
            shape_error_m: Some(0.0014),
            leg: None,
            lateness_p99_us: Some(12.0),
        };
        assert_eq!(
            status_line(&facts),
            "mission   3.20 / 12.00 s | v1 OFFBOARD armed, telemetry 1 ms old, loop delay 2.5 ms \
             | v2 HOLD disarmed, LOST, loop delay 2.5 ms, frames lost 3 late 5 copies 2, SECOND SEQUENCE STREAM \
             | v3 no heartbeat, no telemetry | shape error 1.4 mm \
             | tick late p99 12 µs"
        );
        let hold =
            StatusFacts { mission_t_s: Some(12.5), vehicles: &[], shape_error_m: None, lateness_p99_us: None, ..facts };
        assert_eq!(status_line(&hold), "hold 0.50 / 2.00 s");
        let before = StatusFacts { step: "arming", mission_t_s: None, ..hold };
        assert_eq!(status_line(&before), "arming");
        let leg = LegFacts { index: 1, count: 3, start_s: 7.0, end_s: 18.0 };
        let tour = StatusFacts { mission_t_s: Some(10.0), duration_s: 27.0, leg: Some(leg), ..hold };
        assert_eq!(status_line(&tour), "mission  10.00 / 27.00 s | leg 1 (7.0–18.0 s) of legs 0–2");
        // In the hold after the mission no leg is flown.
        assert_eq!(status_line(&StatusFacts { mission_t_s: Some(27.5), ..tour }), "hold 0.50 / 2.00 s");
    }
}
