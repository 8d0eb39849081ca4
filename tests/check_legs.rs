//! `formation check` certifies a mission of legs leg by leg: config/tour.toml passes; a tour
//! whose turn leaves its geofence, whose turn is faster than `limits.max_speed_mps`, or whose
//! turn made `linear` comes closer than the minimum separation is refused naming the leg, the
//! vehicle or pair, the instant and the value (the last with what `rigid` would keep); the
//! paper's one-leg mission passes as before; `fly` refuses what `check` refuses before any
//! socket; a leg of 3000 s is checked within the sampling bounds.

#[path = "common/scratch.rs"]
mod scratch;

use std::path::Path;
use std::process::{Command, Output};

use formation::check::{certify, check, CheckReport, Quantity};
use formation::mission::Mission;
use formation::shaper::expected_starts;

use scratch::Scratch;

fn tour_text() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/tour.toml")).unwrap()
}

/// `text` with `from` replaced once, which it must hold.
fn replaced(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "the tour lacks {from:?}");
    text.replacen(from, to, 1)
}

fn parse(text: &str) -> Mission {
    Mission::parse(text, Path::new("tour-mutated.toml")).unwrap()
}

fn formation(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_formation")).args(args).output().expect("binary runs")
}

/// `text` written as `name` in `dir`, its path.
fn write(dir: &Path, name: &str, text: &str) -> String {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path.to_str().unwrap().to_owned()
}

/// The largest `y` of any vehicle's reference within leg 1's window, sampled every 1 ms.
fn leg_1_max_y(mission: &Mission) -> f64 {
    let references = mission.references(&expected_starts(&mission.vehicles));
    let (from_s, to_s) = (mission.legs[1].start_s, mission.legs[2].start_s);
    let samples = ((to_s - from_s) / 1e-3).round() as usize;
    let mut max = f64::NEG_INFINITY;
    for reference in &references {
        for k in 0..=samples {
            max = max.max(reference.at(from_s + (to_s - from_s) * k as f64 / samples as f64).position_m.y);
        }
    }
    max
}

fn refusals(mission: &Mission, report: &CheckReport) -> Vec<String> {
    report.legs.iter().flat_map(|leg| leg.refusals(report.min_separation_m, mission.legs.len() > 1)).collect()
}

#[test]
fn the_tour_passes_leg_by_leg_with_each_window_and_its_peaks() {
    let tour = parse(&tour_text());
    let report = check(&tour, None).unwrap();
    assert!(report.ok(), "{:?}", refusals(&tour, &report));
    assert_eq!(certify(&tour), Ok(()));
    let windows: Vec<(f64, f64)> = report.legs.iter().map(|leg| leg.window_s).collect();
    assert_eq!(windows, [(0.0, 7.0), (7.0, 18.0), (18.0, 24.0)], "each hold in its leg, the last to its motion end");
    // The rigid turn holds every pair distance: neighbours stay 2 m apart.
    let turn = &report.legs[1];
    assert!((turn.closest.as_ref().unwrap().distance_m - 2.0).abs() < 1e-9, "{:?}", turn.closest);
    // φ = 90° over t3 = 10 s: the S-curve's peak rate 1.5 φ / t3 = 13.5 deg/s.
    let rate = turn.peaks.get(Quantity::AngularRate).unwrap().value;
    assert!((rate - 13.5).abs() < 1e-9, "{rate}");
    // The square is the closest: 2.5 m sides reached from the line, 1.5617 m between 1 and 2.
    let overall = report.closest.unwrap();
    assert_eq!(overall, report.legs[2].closest.clone().unwrap());
    assert!((overall.distance_m - 1.5617).abs() < 5e-5 && overall.pair == (1.into(), 2.into()), "{overall:?}");
    for leg in &report.legs {
        assert_eq!(leg.peaks.get(Quantity::Altitude).unwrap().value, 5.0, "leg {}", leg.index);
        assert_eq!(leg.peaks.get(Quantity::GeofenceExcursion).unwrap().value, 0.0, "leg {}", leg.index);
    }
}

#[test]
fn a_turn_that_leaves_the_geofence_by_half_a_metre_is_refused_naming_leg_vehicle_and_instant() {
    let tour = parse(&tour_text());
    let max_y = leg_1_max_y(&tour);
    assert!((max_y - 23.0).abs() < 1e-9, "vehicle 4 ends the turn 3 m north of the middle: {max_y}");
    let text = replaced(&tour_text(), "max_m = [7.0, 24.0, 7.0]", &format!("max_m = [7.0, {:?}, 7.0]", max_y - 0.5));
    let fenced = parse(&text);
    let report = check(&fenced, None).unwrap();
    assert!(!report.ok());
    let turn = &report.legs[1];
    assert_eq!(turn.violations.len(), 1, "{:?}", turn.violations);
    let out = turn.violations[0];
    assert_eq!((out.quantity, out.peak.vehicle), (Quantity::GeofenceExcursion, 4));
    assert!((out.peak.value - 0.5).abs() < 1e-9, "{out:?}");
    assert!((7.0..=18.0).contains(&out.peak.t_s), "{out:?}");
    let sentence = format!("leg 1, vehicle 4, t = {:.3} s: 0.500 m outside limits.geofence", out.peak.t_s);
    assert!(refusals(&fenced, &report).contains(&sentence), "{:?}", refusals(&fenced, &report));
    assert!(certify(&fenced).unwrap_err().contains(&sentence));

    // The binary: exit status 2, the refusal on stderr; fly refuses it before any socket.
    let dir = Scratch::temp("check-legs-fence");
    let path = write(&dir, "fenced.toml", &text);
    let checked = formation(&["check", &path]);
    let stderr = String::from_utf8_lossy(&checked.stderr);
    assert_eq!(checked.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(&format!("error: refused: {sentence}")), "{stderr}");
    let stdout = String::from_utf8_lossy(&checked.stdout);
    assert!(
        stdout.contains("leg 1 (7.0–18.0 s, rigid): closest 2.000 m") && stdout.contains("LIMITS BROKEN"),
        "{stdout}"
    );
    let out_dir = dir.join("run");
    let flown = formation(&["fly", &path, "--out", out_dir.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&flown.stderr);
    assert_eq!(flown.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(&format!("refused before arming anything: {sentence}")), "{stderr}");
    assert!(!stderr.contains("discovery") && !out_dir.exists(), "refused before listening: {stderr}");
}

#[test]
fn a_turn_faster_than_the_speed_limit_is_refused_naming_leg_vehicle_and_instant() {
    let tour = parse(&tour_text());
    let peak = check(&tour, None).unwrap().legs[1].peaks.get(Quantity::Speed).unwrap();
    // 20 m in 10 s cruises at 3 m/s; the outer vehicle adds 3 m × 0.236 rad/s of the turn.
    assert!(peak.vehicle == 4 && (3.6..3.71).contains(&peak.value), "{peak:?}");
    let limit = peak.value / 1.1;
    let text = replaced(&tour_text(), "max_speed_mps = 4.0", &format!("max_speed_mps = {limit:?}"));
    let fast = parse(&text);
    let report = check(&fast, None).unwrap();
    assert!(!report.ok());
    assert!(report.legs[0].violations.is_empty() && report.legs[2].violations.is_empty());
    let broken = &report.legs[1].violations;
    assert!(broken.iter().all(|v| v.quantity == Quantity::Speed && v.limit == limit), "{broken:?}");
    let outer = broken.iter().find(|v| v.peak.vehicle == 4).expect("vehicle 4 over the limit");
    assert_eq!(outer.peak, peak, "the same peak as without the limit");
    // The peak lies within the S-curves' cruise (t1/3 to 2 t1/3 of the 10 s leg from 7 s).
    assert!((10.3..=13.7).contains(&outer.peak.t_s), "{outer:?}");
    let sentence = format!(
        "leg 1, vehicle 4, t = {:.3} s: speed {:.3} m/s above limits.max_speed_mps = {limit}",
        peak.t_s, peak.value
    );
    assert!(certify(&fast).unwrap_err().contains(&sentence), "{:?}", certify(&fast));
}

#[test]
fn a_linear_turn_too_close_is_refused_and_told_what_rigid_keeps() {
    let tour = parse(&tour_text());
    let rigid = check(&tour, None).unwrap();
    let text = replaced(&tour_text(), "shape_change = \"rigid\"", "shape_change = \"linear\"");
    let linear_mission = parse(&text);
    let linear = check(&linear_mission, None).unwrap();
    let cut = linear.legs[1].closest.clone().unwrap();
    // The line's ends swing through its middle: neighbours close to 2 cos 45° = 1.414 m.
    assert!((cut.distance_m - 2.0 * std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-6, "{cut:?}");
    // Between the linear turn and everything the rigid tour comes to (its square, 1.5617 m).
    let min_separation_m = 0.5 * (cut.distance_m + rigid.closest.unwrap().distance_m);
    let turn_rigid = rigid.legs[1].closest.clone().unwrap();
    assert!(cut.distance_m < min_separation_m && min_separation_m < turn_rigid.distance_m);
    let report = check(&linear_mission, Some(min_separation_m)).unwrap();
    assert!(!report.ok() && !report.separation_ok());
    assert_eq!(report.legs[1].rigid_closest, Some(turn_rigid));
    let sentence = format!(
        "leg 1: vehicles {} and {} come within {:.4} m at t = {:.3} s, below the minimum separation of {:.3} m; \
         with shape_change = \"rigid\" its closest approach is 2.0000 m",
        cut.pair.0, cut.pair.1, cut.distance_m, cut.t_s, min_separation_m
    );
    assert_eq!(refusals(&linear_mission, &report), std::slice::from_ref(&sentence));

    let dir = Scratch::temp("check-legs-linear");
    let path = write(&dir, "linear.toml", &text);
    let checked = formation(&["check", &path, "--min-separation-m", &format!("{min_separation_m}")]);
    let stderr = String::from_utf8_lossy(&checked.stderr);
    assert_eq!(checked.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(&format!("error: refused: {sentence}")), "{stderr}");
}

#[test]
fn the_paper_passes_as_one_leg_with_its_closest_approach_as_before() {
    let paper = Mission::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap();
    let report = check(&paper, None).unwrap();
    assert!(report.ok() && certify(&paper).is_ok());
    assert_eq!(report.legs.len(), 1);
    assert_eq!(report.closest, report.legs[0].closest);
    let c = report.closest.unwrap();
    assert_eq!(
        (format!("{:.4}", c.distance_m), c.pair, format!("{:.3}", c.t_s)),
        ("1.1547".into(), (1.into(), 2.into()), "1.167".into())
    );
    assert!(report.legs[0].violations.is_empty() && report.legs[0].peaks.get(Quantity::GeofenceExcursion).is_none());
    assert_eq!(report.legs[0].peaks.get(Quantity::Altitude).unwrap().value, 10.0);
}

#[test]
fn a_turn_of_3000_s_is_checked_with_its_slow_rate() {
    let text =
        replaced(&tour_text(), "t1_s = 10.0\nt2_s = 10.0\nt3_s = 10.0", "t1_s = 3000.0\nt2_s = 3000.0\nt3_s = 3000.0");
    // Both flights' lengths (simulation and fly) cover the legs: 7 + 3001 + 9 s.
    assert_eq!(text.matches("duration_s = 27.0").count(), 2);
    let text = text.replace("duration_s = 27.0", "duration_s = 3020.0");
    let long = parse(&text);
    let report = check(&long, None).unwrap();
    assert!(report.ok(), "{:?}", refusals(&long, &report));
    let turn = &report.legs[1];
    assert_eq!(turn.window_s, (7.0, 3008.0));
    assert!((turn.closest.as_ref().unwrap().distance_m - 2.0).abs() < 1e-9, "{:?}", turn.closest);
    let rate = turn.peaks.get(Quantity::AngularRate).unwrap().value;
    assert!((rate - 1.5 * 90.0 / 3000.0).abs() < 1e-9, "{rate}");
}
