//! `simulate` of a mission with legs: config/tour.toml's three legs each measured from its own
//! t2 to the next leg's start with its own shape's distances, in summary.json's `legs` and in
//! the run's shape error over their union; a run cut short ends its legs where it stopped.

use std::path::Path;

use formation::mission::Mission;
use formation::record::TraceWriter;
use formation::simulate::{run, SimulationOptions};
use formation::summary::Summary;

fn tour() -> Mission {
    Mission::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/tour.toml"))).expect("tour mission loads")
}

fn simulate(mission: &Mission, duration_s: f64) -> Summary {
    let options = SimulationOptions { duration_s, ..SimulationOptions::from_mission(mission) };
    run(mission, &options, None::<&mut TraceWriter<std::io::Sink>>).expect("simulation runs")
}

#[test]
fn the_tour_holds_each_legs_shape_within_5_mm_from_its_t2() {
    let mission = tour();
    let summary = simulate(&mission, mission.simulation.duration_s);
    let windows: Vec<(usize, f64, f64, f64)> =
        summary.legs.iter().map(|l| (l.index, l.t_start_s, l.t_end_s, l.shape_from_s)).collect();
    assert_eq!(windows, [(0, 0.0, 7.0, 6.0), (1, 7.0, 18.0, 17.0), (2, 18.0, 27.0, 24.0)]);
    for leg in &summary.legs {
        let max_m = leg.shape_error_max_m.unwrap_or_else(|| panic!("leg {} has no shape error", leg.index));
        assert!(max_m <= 0.005, "leg {}: {max_m} m", leg.index);
        assert!(leg.shape_error_rms_m.is_some_and(|rms_m| rms_m > 0.0 && rms_m <= max_m), "{leg:?}");
    }
    // The line (2 m spacing) for the first two legs, the 2.5 m square for the last: each
    // leg's pairs are its own shape's.
    let sides = |k: usize| {
        let mut d: Vec<f64> = summary.legs[k].pairs.iter().map(|p| p.desired_distance_m).collect();
        d.sort_by(f64::total_cmp);
        d
    };
    for (got, expected) in sides(0).iter().zip([2.0, 2.0, 2.0, 4.0, 4.0, 6.0]) {
        assert!((got - expected).abs() < 1e-9, "{:?}", sides(0));
    }
    assert_eq!(sides(1), sides(0));
    let diagonal_m = 2.5 * 2f64.sqrt();
    for (got, expected) in sides(2).iter().zip([2.5, 2.5, 2.5, 2.5, diagonal_m, diagonal_m]) {
        assert!((got - expected).abs() < 1e-9, "{:?}", sides(2));
    }
    // The run's figure is the worst leg's; t2_s and pairs are the first leg's.
    let worst_m = summary.legs.iter().filter_map(|l| l.shape_error_max_m).fold(0.0, f64::max);
    assert_eq!(summary.shape_error_max_m, Some(worst_m));
    assert_eq!((summary.t2_s, &summary.pairs), (6.0, &summary.legs[0].pairs));
}

#[test]
fn a_run_cut_short_in_the_second_leg_ends_it_there_and_measures_no_later_leg() {
    let mission = tour();
    let summary = simulate(&mission, 12.0);
    let ends: Vec<f64> = summary.legs.iter().map(|l| l.t_end_s).collect();
    assert_eq!(ends, [7.0, 12.0, 18.0]);
    assert!(summary.legs[0].shape_error_max_m.is_some_and(|m| m <= 0.005), "{:?}", summary.legs[0]);
    // Stopped before leg 1's t2 (17 s) and before leg 2 began: no figure, not one of 0.
    assert_eq!((summary.legs[1].shape_error_max_m, summary.legs[2].shape_error_max_m), (None, None));
    assert_eq!(summary.shape_error_max_m, summary.legs[0].shape_error_max_m);
}
