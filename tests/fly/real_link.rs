//! `discrete-gsmc` over a slow, delayed and lossy link, in lockstep with the built-in SITL:
//! millimetres where the paper's law is off by decimetres, the loop delay measured from the
//! vehicles' reports of their setpoints, and `simulate`'s link model telling the same story.

use formation::guidance::GuidanceMode;
use formation::record::TraceWriter;
use formation::simulate::{self, LinkModel, SimulationOptions};
use formation::sitl_world::SitlOptions;
use formation_sitl::faults::LinkFaults;

use crate::common;

/// Flies `config/paper.toml` in lockstep at `rate_hz` with `faults` on every link; returns
/// the shape error max (m) and each vehicle's loop-delay estimate (ms).
fn fly(law: GuidanceMode, rate_hz: f64, faults: LinkFaults, test: &str) -> (f64, Vec<Option<f64>>) {
    let mission = common::mission("paper.toml");
    let sitl = SitlOptions { lockstep: true, link_faults: faults, ..SitlOptions::ephemeral() };
    let flown = common::fly(
        &mission,
        sitl,
        |options| {
            options.rate_hz = rate_hz;
            options.guidance = law;
        },
        |_| {},
        test,
    );
    let summary = flown.report.summary.clone().unwrap_or_else(|| panic!("no summary: {}", flown.report.outcome));
    let delays = flown.report.links.vehicles.iter().map(|v| v.delay_estimate_ms).collect();
    (summary.shape_error_max_m.unwrap(), delays)
}

#[test]
fn at_50_hz_with_10_ms_each_way_the_discrete_law_holds_millimetres_and_measures_the_delay() {
    let _alone = common::alone();
    let faults = LinkFaults { latency_ms: 10.0, ..LinkFaults::default() };
    let (shape_m, delays) = fly(GuidanceMode::DiscreteGsmc, 50.0, faults, "real-link-50hz-10ms");
    assert!(shape_m <= 5e-3, "shape error {} mm", shape_m * 1e3);
    for delay in delays {
        assert_eq!(delay, Some(20.0), "10 ms down + 10 ms up, on the 1 ms physics grid");
    }
    // The offline link model of the same cell agrees within half a millimetre.
    let mission = common::mission("paper.toml");
    let options = SimulationOptions {
        guidance: GuidanceMode::DiscreteGsmc,
        link: Some(LinkModel { rate_hz: 50.0, faults }),
        ..SimulationOptions::from_mission(&mission)
    };
    let offline = simulate::run(&mission, &options, None::<&mut TraceWriter<std::io::Sink>>).unwrap();
    let offline_m = offline.shape_error_max_m.unwrap();
    assert!((offline_m - shape_m).abs() <= 5e-4, "offline {} mm, lockstep {} mm", offline_m * 1e3, shape_m * 1e3);
}

#[test]
fn the_papers_law_over_the_same_link_is_off_by_decimetres() {
    let _alone = common::alone();
    let faults = LinkFaults { latency_ms: 10.0, ..LinkFaults::default() };
    let (shape_m, _) = fly(GuidanceMode::Gsmc, 50.0, faults, "real-link-gsmc");
    assert!(shape_m > 0.1, "shape error {} mm", shape_m * 1e3);
}

#[test]
fn five_percent_loss_at_100_hz_with_5_ms_each_way_stays_within_5_mm() {
    let _alone = common::alone();
    let faults = LinkFaults { latency_ms: 5.0, loss_probability: 0.05, seed: 7, ..LinkFaults::default() };
    let (shape_m, delays) = fly(GuidanceMode::DiscreteGsmc, 100.0, faults, "real-link-loss");
    assert!(shape_m <= 5e-3, "shape error {} mm", shape_m * 1e3);
    assert!(delays.iter().all(|d| d.is_some_and(|d| (9.0..=12.0).contains(&d))), "{delays:?}");
}
