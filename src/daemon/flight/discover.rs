//! Step 1 of the lifecycle, discovery: every vehicle's autopilot heard, no link with a wrong
//! or duplicate identity; and, at the timeout, what is known of the vehicles not heard (where
//! they were expected, and the frames signing refused).

use std::time::{Duration, Instant};

use mavlink::dialects::common::MavSeverity;

use super::{Flight, Step, StepError, POLL};
use crate::daemon::lifecycle::{discovery, Discovery};
use crate::mission::VehicleName;

/// How often discovery says which vehicles it has found.
const DISCOVERY_REPORT: Duration = Duration::from_secs(1);

impl Flight {
    /// Step 1: every vehicle's autopilot has sent a heartbeat, and no link has heard a wrong or
    /// duplicate identity. Says where it listens, then once a second which vehicles it has
    /// found and which it still waits for.
    pub(super) async fn discover(&self) -> Result<(), StepError> {
        self.set_step(Step::Discover);
        tracing::info!("discovery: listening for {}", self.listening());
        let started = Instant::now();
        let deadline = started + Duration::from_secs_f64(self.mission.fly.discover_timeout_s);
        let mut next_report = started + DISCOVERY_REPORT;
        loop {
            let facts: Vec<_> = self
                .links
                .iter()
                .map(|l| {
                    let s = l.state();
                    (l.vehicle_label(), s.heartbeat.is_some(), s.identity_problem)
                })
                .collect();
            match discovery(&facts) {
                Discovery::Complete => {
                    let text = format!("discovery done: {} vehicles", self.links.len());
                    tracing::info!("{text}");
                    self.announce(MavSeverity::MAV_SEVERITY_INFO, text);
                    return Ok(());
                }
                Discovery::Failed { vehicle, problem } => {
                    return Err(format!(
                        "on the link of vehicle {vehicle} (expected system id {}, component 1): {problem}",
                        vehicle.id()
                    )
                    .into())
                }
                Discovery::Waiting(missing) if Instant::now() >= deadline => {
                    return Err(self.not_discovered(&missing).into())
                }
                Discovery::Waiting(missing) => {
                    if Instant::now() >= next_report {
                        next_report += DISCOVERY_REPORT;
                        tracing::info!("discovery: {}", found_and_missing(&facts, &missing, started.elapsed()));
                    }
                    tokio::time::sleep(POLL).await
                }
            }
        }
    }

    /// Each vehicle's socket, and where its vehicle is expected, in one line.
    fn listening(&self) -> String {
        let each: Vec<String> = self
            .links
            .iter()
            .map(|l| {
                let from = l.peer().map_or("its first heartbeat's sender".to_owned(), |p| p.to_string());
                format!("vehicle {} on {} (sending to {from})", l.vehicle_name(), l.local_address())
            })
            .collect();
        each.join(", ")
    }

    /// The discovery timeout's message: every vehicle not heard from, and where it was
    /// expected. A vehicle whose frames all failed signing is named with their count by
    /// reason: its cause is the key, not a vehicle that is not running.
    fn not_discovered(&self, missing: &[VehicleName]) -> String {
        let mut refused_by_signing = false;
        let detail: Vec<String> = missing
            .iter()
            .map(|id| {
                let link = self.links.iter().find(|l| l.vehicle_label() == *id);
                let at = link.and_then(|l| l.peer()).map_or("an address still unknown".to_owned(), |p| p.to_string());
                let mut text = format!("vehicle {id} (system id {}, component 1, at {at})", id.id());
                if let Some(link) = link {
                    let counters = link.state().counters;
                    let dropped = counters.signing.dropped;
                    if dropped.total() > 0 {
                        refused_by_signing = true;
                        let from = counters.last_signing_drop_address.map_or(String::new(), |a| format!(" from {a}"));
                        text += &format!(
                            ": {} frames received on {}{from} and dropped by signing: {}",
                            dropped.total(),
                            link.local_address(),
                            signing_drops(&dropped)
                        );
                    }
                }
                text
            })
            .collect();
        let hint = if refused_by_signing {
            "their frames are not signed with the mission's key: give the vehicles the mission's key \
             (formation provision MISSION), or the mission theirs (signing.key_file)"
        } else {
            "start the vehicles (formation sitl MISSION) or fly with --sitl"
        };
        format!(
            "no heartbeat within fly.discover_timeout_s = {} s from {} (listening on {}); {hint}",
            self.mission.fly.discover_timeout_s,
            detail.join(", "),
            self.links.iter().map(|l| l.local_address().to_string()).collect::<Vec<_>>().join(", ")
        )
    }
}

/// Signing's drops of a link by reason, the nonzero ones: `1285 signed with another key`.
fn signing_drops(dropped: &crate::link::signing::SigningDrops) -> String {
    let reasons = [
        (dropped.bad_signature, "signed with another key"),
        (dropped.unsigned, "unsigned"),
        (dropped.mavlink1, "in MAVLink 1, which has no signature"),
        (dropped.replayed, "replayed"),
        (dropped.outside_window, "stamped outside the 60 s window"),
    ];
    let each: Vec<String> = reasons.iter().filter(|(n, _)| *n > 0).map(|(n, reason)| format!("{n} {reason}")).collect();
    each.join(" and ")
}

/// Discovery's line of the second: the vehicles found and the ones `missing`, after `elapsed`.
fn found_and_missing(
    facts: &[(VehicleName, bool, Option<crate::link::IdentityProblem>)],
    missing: &[VehicleName],
    elapsed: Duration,
) -> String {
    let ids = |ids: Vec<VehicleName>| {
        if ids.is_empty() {
            "none".to_owned()
        } else {
            ids.iter().map(VehicleName::to_string).collect::<Vec<_>>().join(", ")
        }
    };
    let found = facts.iter().filter(|(_, seen, _)| *seen).map(|(id, ..)| id.clone()).collect();
    format!("{:.0} s: found {}; waiting for {}", elapsed.as_secs_f64(), ids(found), ids(missing.to_vec()))
}
