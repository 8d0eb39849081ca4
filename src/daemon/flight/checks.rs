//! Step 3 of the lifecycle, the preflight, before anything is armed: the output directory's
//! free space against the recording's estimated size, and (unless the pacing skips it) every
//! link's round trip and loss against what the flown law tolerates at the flown rate.

use std::time::{Duration, Instant};

use super::{Flight, Step, StepError, POLL};
use crate::daemon::preflight::{self, LinkBounds, LinkFigures};
use crate::link::VehicleLink;

/// How often the preflight asks every vehicle for a TIMESYNC round trip (besides the link's
/// own request every second): 40 answers in the default 2 s.
const PREFLIGHT_TIMESYNC_PERIOD: Duration = Duration::from_millis(50);

impl Flight {
    /// Step 3: before anything is armed, the output directory's free space against the
    /// recording's estimated size, and (real time) every link against what the flown law
    /// tolerates at the flown rate; refused with every problem named.
    pub(super) async fn preflight(&self) -> Result<(), StepError> {
        self.set_step(Step::Preflight);
        let mut problems: Vec<String> = self.check_free_space().into_iter().collect();
        problems.extend(self.check_links().await);
        if problems.is_empty() {
            Ok(())
        } else {
            Err(StepError::Refused(problems))
        }
    }

    /// The free space of the output directory's file system against twice the estimate.
    fn check_free_space(&self) -> Option<String> {
        let options = &self.options;
        let estimate = preflight::estimate_recording(
            &self.mission,
            options.rate_hz,
            options.trace_rate_hz,
            options.trace_format,
            options.tlog.policy,
            crate::daemon::ballast::BALLAST_BYTES,
        );
        match preflight::free_bytes(&options.out_dir) {
            Ok(free) => {
                let problem = preflight::check_disk(&options.out_dir, free, &estimate);
                if problem.is_none() {
                    tracing::info!(
                        "preflight: {free} bytes free for a recording of about {} bytes",
                        estimate.total_bytes()
                    );
                }
                problem
            }
            Err(e) => {
                tracing::warn!(
                    "preflight: cannot read the free space of {}: {e}; not checked",
                    options.out_dir.display()
                );
                None
            }
        }
    }

    /// Every link's round trip and loss over `safety.preflight_s` against the law's bounds;
    /// skipped in lockstep, where the link is simulated and its clock is not the wall's.
    async fn check_links(&self) -> Vec<String> {
        let window_s = self.mission.safety.preflight_s;
        if let Some(skipped) = self.pacing.skips_link_check() {
            tracing::info!("{skipped}");
            return Vec::new();
        }
        if window_s == 0.0 {
            tracing::info!("preflight: link check disabled (safety.preflight_s = 0)");
            return Vec::new();
        }
        let bounds = LinkBounds::new(&self.mission, self.options.guidance, self.options.rate_hz);
        let mut problems: Vec<String> = preflight::check_rate(&bounds).into_iter().collect();
        let links = self.measure_links(window_s).await;
        for figures in &links {
            tracing::info!(
                vehicle = %figures.vehicle,
                "preflight: TIMESYNC round trip {} over {} answers, telemetry loss {:.2} % (bounds {} ms, {} for {} at {} Hz)",
                figures.round_trip_ms().map_or("-".to_owned(), |r| format!("{r:.2} ms")),
                figures.round_trips_ms.len(),
                figures.sequence.loss_fraction() * 100.0,
                bounds.max_round_trip_ms,
                bounds.max_loss_fraction,
                bounds.law,
                bounds.rate_hz
            );
        }
        problems.extend(preflight::check_links(&links, &bounds));
        problems
    }

    /// Each link over `window_s`: a TIMESYNC request every [`PREFLIGHT_TIMESYNC_PERIOD`] and
    /// every answer's round trip, and the autopilot's frames received and lost.
    async fn measure_links(&self, window_s: f64) -> Vec<LinkFigures> {
        let counters = |l: &VehicleLink| l.state().counters;
        let start: Vec<_> = self.links.iter().map(counters).collect();
        let mut answered: Vec<u64> = start.iter().map(|c| c.timesync.samples).collect();
        let mut round_trips_ms: Vec<Vec<f64>> = vec![Vec::new(); self.links.len()];
        let begun = Instant::now();
        let window = Duration::from_secs_f64(window_s);
        let mut next_request = begun;
        while begun.elapsed() < window {
            if Instant::now() >= next_request {
                for link in &self.links {
                    // A request that could not be sent is one answer fewer, counted by the link.
                    let _ = link.request_timesync();
                }
                next_request += PREFLIGHT_TIMESYNC_PERIOD;
            }
            for (k, link) in self.links.iter().enumerate() {
                let timesync = counters(link).timesync;
                if timesync.samples > answered[k] {
                    answered[k] = timesync.samples;
                    round_trips_ms[k].extend(timesync.last_rtt_us.map(|us| us * 1e-3));
                }
            }
            tokio::time::sleep(POLL).await;
        }
        let window_s = begun.elapsed().as_secs_f64();
        self.links
            .iter()
            .zip(start)
            .zip(round_trips_ms)
            .map(|((link, before), round_trips_ms)| {
                let sequence = counters(link).autopilot_sequence.counts().since(&before.autopilot_sequence.counts());
                LinkFigures { vehicle: link.vehicle_label(), round_trips_ms, sequence, window_s }
            })
            .collect()
    }
}
