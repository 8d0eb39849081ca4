//! The preflight before arming, in real time over a SITL link 20 ms slow each way (a 40 ms
//! TIMESYNC round trip plus the SITL's own 2 ms): the continuous `gsmc`, which chatters beyond
//! about 1 ms each way, is refused before anything is armed; `discrete-gsmc`, bounded at a
//! 40 ms round trip, is refused or flown within the mission's safety bounds, never flown out
//! of them with exit 0.

use formation::daemon::FlyOutcome;
use formation::guidance::GuidanceMode;
use formation::sitl_world::SitlOptions;
use formation_sitl::faults::LinkFaults;

use crate::common;

fn fly_over_20_ms(law: GuidanceMode, test: &str) -> common::Flown {
    let mission = common::mission("short.toml");
    let link_faults = LinkFaults { latency_ms: 20.0, ..LinkFaults::default() };
    let sitl = SitlOptions { link_faults, ..SitlOptions::ephemeral() };
    common::fly(&mission, sitl, |o| o.guidance = law, |_| {}, test)
}

/// Nothing was armed: no vehicle is, and the lifecycle never reached the arming step.
fn assert_nothing_armed(flown: &common::Flown) {
    for v in &flown.vehicles {
        assert!(!v.armed, "vehicle {} armed", v.system_id);
    }
    let steps: Vec<&str> = flown.report.links.steps.iter().map(|(s, _)| s.as_str()).collect();
    assert!(steps.contains(&"preflight") && !steps.contains(&"arming"), "{steps:?}");
}

#[test]
fn gsmc_over_a_20_ms_link_is_refused_before_arming() {
    let _alone = common::alone();
    let flown = fly_over_20_ms(GuidanceMode::Gsmc, "preflight-gsmc-20ms");
    let outcome = &flown.report.outcome;
    assert_eq!(flown.report.exit_code(), 2, "{outcome}");
    let FlyOutcome::Refused { problems } = outcome else { panic!("{outcome}") };
    // The three vehicles share the slow network: one sentence names them all.
    assert_eq!(problems.len(), 1, "{problems:?}");
    let problem = &problems[0];
    assert!(problem.starts_with("vehicles 1–3 (3 of them): TIMESYNC round trips 4"), "{problem}");
    assert!(problem.contains("safety.max_round_trip_ms = 3 ms for guidance.law = \"gsmc\""), "{problem}");
    assert!(problem.contains("fly with guidance.law = \"discrete-gsmc\""), "{problem}");
    assert_nothing_armed(&flown);
    eprintln!("{}", problems[0]);
}

#[test]
fn discrete_gsmc_over_a_20_ms_link_is_refused_or_flown_within_the_bounds() {
    let _alone = common::alone();
    let flown = fly_over_20_ms(GuidanceMode::DiscreteGsmc, "preflight-discrete-20ms");
    let (outcome, code) = (&flown.report.outcome, flown.report.exit_code());
    eprintln!("exit {code}: {outcome}");
    match outcome {
        FlyOutcome::Refused { problems } => {
            assert_eq!(code, 2);
            assert!(problems.iter().all(|p| p.contains("safety.max_round_trip_ms = 40 ms")), "{problems:?}");
            assert_nothing_armed(&flown);
        }
        _ if code == 0 => {
            let mission = common::mission("short.toml");
            let summary = flown.report.summary.as_ref().expect("a summary");
            let shape_m = summary.shape_error_max_m.expect("a shape error");
            assert!(shape_m <= mission.safety.max_shape_error_m, "flown out of bound with exit 0: {shape_m} m");
        }
        // A safety bound broken is not "completed" (exit 5), which is what is asked.
        _ => assert_ne!(code, 0),
    }
}
