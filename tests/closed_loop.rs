//! Closed loop on `config/paper.toml` for 12 s, held to acceptance thresholds (shape and
//! tracking errors, final positions, rotor saturation): GSMC with ideal actuators, the
//! PD-only baseline, and GSMC with the rotor model.

use std::path::Path;

use formation::guidance::GuidanceMode;
use formation::mission::Mission;
use formation::record::TraceWriter;
use formation::simulate::{run, SimulationOptions};
use formation::summary::Summary;
use formation_sitl::vehicle::ActuatorModel;

fn paper() -> Mission {
    Mission::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).expect("paper mission loads")
}

fn simulate(guidance: GuidanceMode, actuators: ActuatorModel) -> Summary {
    let mission = paper();
    let options = SimulationOptions { guidance, actuators, ..SimulationOptions::from_mission(&mission) };
    run(&mission, &options, None::<&mut TraceWriter<std::io::Sink>>).expect("simulation runs")
}

fn max(values: &[f64]) -> f64 {
    values.iter().copied().fold(f64::NEG_INFINITY, f64::max)
}

const FINAL_POSITIONS_M: [[f64; 3]; 3] = [[4.0, 6.0, 10.0], [5.4142, 4.5858, 10.0], [2.0, 6.0, 10.0]];

#[test]
fn gsmc_with_ideal_actuators_tracks_to_the_millimetre() {
    let s = simulate(GuidanceMode::Gsmc, ActuatorModel::Ideal);
    eprintln!("{}", serde_json::to_string_pretty(&s).unwrap());
    assert!(s.shape_error_max_m.unwrap() <= 0.002, "shape error {:?}", s.shape_error_max_m);
    assert!(max(&s.position_error_rms_m) <= 0.001, "{:?}", s.position_error_rms_m);
    assert!(max(&s.attitude_error_rms_deg) <= 0.5, "{:?}", s.attitude_error_rms_deg);
    for (k, expected) in FINAL_POSITIONS_M.iter().enumerate() {
        let f = s.final_position_m[k];
        let distance =
            ((f[0] - expected[0]).powi(2) + (f[1] - expected[1]).powi(2) + (f[2] - expected[2]).powi(2)).sqrt();
        assert!(distance <= 0.002, "vehicle {} ends at {f:?}, {distance} m from {expected:?}", k + 1);
    }
}

#[test]
fn pd_only_is_at_least_100_times_worse() {
    let gsmc = simulate(GuidanceMode::Gsmc, ActuatorModel::Ideal);
    let pd = simulate(GuidanceMode::PdOnly, ActuatorModel::Ideal);
    eprintln!("{}", serde_json::to_string_pretty(&pd).unwrap());
    assert!(pd.shape_error_max_m.unwrap() >= 100.0 * gsmc.shape_error_max_m.unwrap());
    for k in 0..3 {
        assert!(pd.position_error_rms_m[k] >= 100.0 * gsmc.position_error_rms_m[k], "vehicle {}", k + 1);
        assert!(pd.attitude_error_rms_deg[k] >= 100.0 * gsmc.attitude_error_rms_deg[k], "vehicle {}", k + 1);
    }
}

#[test]
fn gsmc_with_rotor_model_meets_the_paper_case() {
    let s = simulate(GuidanceMode::Gsmc, ActuatorModel::Rotors);
    eprintln!("{}", serde_json::to_string_pretty(&s).unwrap());
    assert!(s.shape_error_max_m.unwrap() <= 0.005, "shape error {:?}", s.shape_error_max_m);
    assert!(max(&s.position_error_rms_m) <= 0.003, "{:?}", s.position_error_rms_m);
    assert!(max(&s.attitude_error_rms_deg) <= 1.0, "{:?}", s.attitude_error_rms_deg);
    let saturation = s.rotor_saturation_fraction.expect("rotor model reports saturation");
    assert!(max(&saturation) <= 0.01, "{saturation:?}");
}

/// `config/square.toml`: a rotated formation frame, four vehicles, a seeded bounded random
/// disturbance and gains from eq. 35; the final square is the offsets turned by 45°.
#[test]
fn rotated_square_under_random_disturbance() {
    let mission = Mission::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/square.toml"))).unwrap();
    let s = run(&mission, &SimulationOptions::from_mission(&mission), None::<&mut TraceWriter<std::io::Sink>>).unwrap();
    assert!(s.shape_error_max_m.unwrap() <= 0.002, "{:?}", s.shape_error_max_m);
    assert!(max(&s.position_error_rms_m) <= 0.002, "{:?}", s.position_error_rms_m);
    let half_diagonal = 1.5 * std::f64::consts::SQRT_2;
    let expected =
        [[0.0, 8.0 + half_diagonal], [-half_diagonal, 8.0], [0.0, 8.0 - half_diagonal], [half_diagonal, 8.0]];
    for (k, [x, y]) in expected.iter().enumerate() {
        let f = s.final_position_m[k];
        assert!(
            (f[0] - x).abs() < 0.002 && (f[1] - y).abs() < 0.002 && (f[2] - 6.0).abs() < 0.002,
            "vehicle {}: {f:?}",
            k + 1
        );
    }
}
