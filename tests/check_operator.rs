//! `formation check` says from which instants of a mission the operator's `land` and `return`
//! are certified, as `fly`'s dispatcher decides them: config/tour.toml lands from every instant
//! and returns until its square forms (its way back from the square crosses vehicles 1 and 2);
//! a tour whose last leg stacks vehicle 2 three metres under vehicle 1 cannot land from that
//! leg's shape midway on, which the low-battery failsafe is warned of; a dip below the
//! separation between two samples is found; config/paper.toml's lines as the binary prints them; a fleet of 50 samples the way back from fewer instants and
//! says so.

#[path = "common/scratch.rs"]
mod scratch;

use std::path::Path;
use std::process::{Command, Output};

use formation::check::{check, CheckReport, RETURN_PAIR_INSTANTS_MAX};
use formation::mission::Mission;
use formation::shaper::expected_starts;
use formation::shaper::home::{ReturnLimits, ReturnPlan};
use formation::shaper::StartPose;

use scratch::Scratch;

fn tour_text() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/tour.toml")).unwrap()
}

/// `text` with `from` replaced once, which it must hold.
fn replaced(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "the mission lacks {from:?}");
    text.replacen(from, to, 1)
}

/// The tour whose last leg puts vehicle 2 at vehicle 1's corner of the square, 3 m below it.
fn stacked_text() -> String {
    replaced(&tour_text(), "id = 2\noffset_m = [-1.25, 1.25, 0.0]", "id = 2\noffset_m = [-1.25, -1.25, -3.0]")
}

fn parse(text: &str) -> Mission {
    Mission::parse(text, Path::new("tour-mutated.toml")).unwrap()
}

fn report(mission: &Mission) -> CheckReport {
    check(mission, None).unwrap()
}

fn formation(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_formation")).args(args).output().expect("binary runs")
}

/// The lines of `formation check PATH` that start with `operator `, its stderr and its status.
fn check_binary(path: &str) -> (Vec<String>, String, Option<i32>) {
    let out = formation(&["check", path]);
    let stdout = String::from_utf8(out.stdout).unwrap();
    let lines = stdout.lines().filter(|l| l.starts_with("operator ")).map(str::to_owned).collect();
    (lines, String::from_utf8(out.stderr).unwrap(), out.status.code())
}

/// The way back's closest approach from the tour's reference stopped at `tau_s`, planned as the
/// dispatcher plans it.
fn way_back_closest_m(mission: &Mission, tau_s: f64) -> f64 {
    let references = mission.references(&expected_starts(&mission.vehicles));
    let from = formation::shaper::poses_at(&references, tau_s);
    let home: Vec<StartPose> = references.iter().map(|r| r.start()).collect();
    let ids = mission.vehicle_labels();
    ReturnPlan::new(&from, &home, &ReturnLimits::of_mission(mission)).closest(&ids).unwrap().distance_m
}

#[test]
fn the_tour_lands_from_every_instant_and_returns_until_its_square_forms() {
    let tour = parse(&tour_text());
    let report = report(&tour);
    let land = &report.operator.land;
    assert!(land.certified(), "{land:?}");
    // 0 to 24 s every 0.25 s (the legs' starts and ends among them).
    assert_eq!((land.step_s, land.instants, land.fleet_bound), (0.25, 97, false));
    // Its closest pair side by side is in the change into the square, all at 5 m: the leg's
    // own closest approach, found between the samples as the separation check finds it.
    let worst = land.worst.as_ref().unwrap();
    let leg_2 = report.legs[2].closest.clone().unwrap();
    assert_eq!(worst.closest.pair, (1.into(), 2.into()));
    assert!((worst.closest.distance_m - 1.5617).abs() < 1e-4, "{worst:?}");
    assert!((worst.closest.distance_m - leg_2.distance_m).abs() < 1e-9, "{worst:?} {leg_2:?}");
    assert!((worst.tau_s - leg_2.t_s).abs() < 1e-3, "{worst:?} {leg_2:?}");

    // From the square, 1 and 2 fly home to the ground line's other sides: their straight lines
    // cross from 20 s on (the dispatcher's straight plan first goes below 1 m there), and the
    // way back is flown in layers instead, which keeps them apart from every instant.
    assert!(way_back_closest_m(&tour, 19.75) >= 1.0);
    assert!(way_back_closest_m(&tour, 20.0) < 1.0);
    let back = &report.operator.return_home;
    assert!(back.certified(), "{back:?}");
    let worst = back.worst.clone().unwrap();
    assert_eq!((worst.tau_s, worst.closest.pair.clone()), (19.75, (1.into(), 2.into())));
    assert!((worst.closest.distance_m - 1.093).abs() < 1e-3, "{worst:?}");
    // Neither failsafe asks return (on_low_battery lands, on_geofence holds).
    assert!(report.operator_warnings.is_empty(), "{:?}", report.operator_warnings);
    assert!(report.ok());
}

#[test]
fn a_landing_failsafe_is_warned_only_where_the_way_back_cannot_move_the_formation_aside_either() {
    let text = replaced(&stacked_text(), "on_complete = \"land\"", "on_complete = \"land\"\non_geofence = \"land\"");
    let stacked = parse(&text);
    // At 1 m the way back is certified throughout: the stacked pair moves aside, no warning.
    assert!(report(&stacked).operator_warnings.is_empty());
    // At 2.1 m nothing is: the start poses themselves are 2 m apart, so no way back ends apart.
    let strict = check(&stacked, Some(2.1)).unwrap();
    let (land, back) = (&strict.operator.land.uncertified, &strict.operator.return_home.uncertified);
    assert!(!land.is_empty() && !back.is_empty(), "{land:?} {back:?}");
    assert_eq!(strict.operator_warnings.len(), 2, "{:?}", strict.operator_warnings);
    for (warning, key) in strict.operator_warnings.iter().zip(["fly.on_low_battery", "fly.on_geofence"]) {
        assert!(warning.starts_with(&format!("{key} = \"land\" is not certified from t = ")), "{warning}");
        assert!(warning
            .ends_with("the failsafe would fall back to hold-all there (a warning: check's exit status is unchanged)"));
    }
    assert!(strict.ok() || !strict.separation_ok(), "a warning, not a failure of its own");
}

#[test]
fn two_vehicles_stacked_in_the_last_leg_cannot_land_from_its_shape_midway_on() {
    let stacked = parse(&stacked_text());
    let report = report(&stacked);
    // 3 m apart in z, their closest approach keeps the separation: every check passes.
    assert!(report.ok() && report.separation_ok(), "{:?}", report.closest);
    // Side by side they close from 2 m to 0 over the last leg's shape change (18–24 s): 1 m
    // exactly at its middle, 21 s, which is not below the separation; the next sample is.
    let references = stacked.references(&expected_starts(&stacked.vehicles));
    let side_m = |t: f64| (references[0].at(t).position_m.xy() - references[1].at(t).position_m.xy()).norm();
    assert!((side_m(21.0) - 1.0).abs() < 1e-9, "{}", side_m(21.0));
    let land = &report.operator.land;
    assert_eq!(land.uncertified, vec![(21.25, 24.0)]);
    let worst = land.worst.as_ref().unwrap();
    assert_eq!((worst.tau_s, worst.closest.pair.clone(), worst.closest.distance_m), (24.0, (1.into(), 2.into()), 0.0));
    // Vehicle 2's way home no longer crosses vehicle 1's: return is certified throughout.
    let back = &report.operator.return_home;
    assert!(back.certified(), "{back:?}");
    let worst = back.worst.clone().unwrap();
    assert_eq!((worst.tau_s, worst.closest.pair.clone()), (21.0, (2.into(), 3.into())));
    assert!((worst.closest.distance_m - 1.2792).abs() < 1e-4, "{worst:?}");
    // fly lands it by the way back there: the low-battery failsafe's land is not warned of.
    assert!(report.operator_warnings.is_empty(), "{:?}", report.operator_warnings);

    let dir = Scratch::temp("check-operator-stacked");
    let path = dir.join("stacked.toml");
    std::fs::write(&path, stacked_text()).unwrap();
    let (lines, stderr, status) = check_binary(path.to_str().unwrap());
    assert_eq!(status, Some(0), "{stderr}");
    assert_eq!(
        lines[0],
        "operator land: not certified from t = 21.25–24.00 s and after (closest side by side 0.000 m, vehicles 1 and \
         2 at t = 24.00 s); fly moves the formation aside first then: the way back to the start poses, certified \
         from every instant, and lands there"
    );
    assert!(!stderr.contains("warning"), "{stderr}");
}

#[test]
fn a_dip_below_the_separation_between_two_samples_is_not_certified() {
    // The paper's 1 and 2, at one height, come within 1.1547 m at 1.167 s, between the samples
    // at 1.00 and 1.25 s (1.159 m at 1.25 s): a separation of 1.157 m is broken only between them.
    let mut paper = Mission::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap();
    paper.safety.min_separation_m = 1.157;
    let land = report(&paper).operator.land;
    let worst = land.worst.as_ref().unwrap();
    assert!((worst.closest.distance_m - 1.1547).abs() < 1e-4 && (worst.tau_s - 1.167).abs() < 1e-3, "{worst:?}");
    assert_eq!(land.uncertified, vec![(worst.tau_s, worst.tau_s)]);
}

#[test]
fn the_paper_prints_both_lines_certified_and_exits_0() {
    let (lines, stderr, status) = check_binary(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"));
    assert_eq!(status, Some(0), "{stderr}");
    assert_eq!(
        lines,
        vec![
            "operator land: certified from every instant (closest side by side 1.155 m, vehicles 1 and 2 at t = 1.17 s)",
            "operator return: certified from every instant (vehicles 1 and 2 within 1.155 m on the way back from t = \
             2.25 s, 1.49 s into it)",
        ]
    );
    assert!(!stderr.contains("warning"), "{stderr}");
}

#[test]
fn a_fleet_of_50_samples_the_way_back_from_fewer_instants_and_says_so() {
    let paper = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml")).unwrap();
    let (first, last) = (paper.find("[[vehicles]]").unwrap(), paper.find("[airframe]").unwrap());
    // A 10 × 5 grid 2 m apart, flown as it stands up to the paper's 10 m.
    let grid: String = (0..50)
        .map(|i| {
            let (x, y) = (2.0 * f64::from(i % 10), 2.0 * f64::from(i / 10));
            format!(
                "[[vehicles]]\nid = {}\ninitial_position_m = [{x}, {y}, 0.0]\noffset_m = [{x}, {y}, 0.0]\n\
                 attitude_euler123_deg = [0.0, 0.0, 0.0]\n\n",
                i + 1
            )
        })
        .collect();
    let text = format!("{}{grid}{}", &paper[..first], &paper[last..]);
    let fleet = Mission::parse(&text, Path::new("fleet.toml")).unwrap();
    let report = report(&fleet);
    let (land, back) = (&report.operator.land, &report.operator.return_home);
    assert_eq!((land.step_s, land.fleet_bound), (0.25, false));
    // 1225 pairs: the 9 s mission every 9 × 1225 / 6000 s.
    let step_s = fleet.reference_end_s() * 1225.0 / RETURN_PAIR_INSTANTS_MAX as f64;
    assert!((back.step_s - step_s).abs() < 1e-12 && back.fleet_bound, "{back:?}");
    assert!(back.instants <= 8, "{back:?}");
    assert!(land.certified() && back.certified());
    assert!((land.worst.as_ref().unwrap().closest.distance_m - 2.0).abs() < 1e-9, "{land:?}");

    let dir = Scratch::temp("check-operator-fleet");
    let path = dir.join("fleet.toml");
    std::fs::write(&path, &text).unwrap();
    let (lines, stderr, status) = check_binary(path.to_str().unwrap());
    assert_eq!(status, Some(0), "{stderr}");
    let note = format!(
        "[from {} instants, every {step_s:.2} s: the way back of 1225 pairs is sampled from at most 6000 pairs × \
         instants]",
        back.instants
    );
    assert!(lines[1].ends_with(&note), "{}", lines[1]);
}
