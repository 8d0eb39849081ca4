//! `formation check`: a mission's gains against eq. 35, its reference's closest approach and
//! peaks leg by leg against its `[limits]`, its key files, and from which instants the
//! operator's `land` and `return` are certified, printed as a table; exit status 2 when a check
//! fails, each failure then said on stderr (the operator's lines are no check that fails).

use std::process::ExitCode;

use anyhow::Result;
use formation::check::{
    check, intervals_text, Certificate, CheckReport, LegCheck, Quantity, COMPONENT_NAMES as COMPONENTS,
    OPERATOR_SAMPLE_S, RETURN_PAIR_INSTANTS_MAX,
};
use formation::mission::GainSource;

use super::load;
use crate::cli;

/// `check MISSION`: 0 every check passed, 2 one failed, 1 the mission does not load.
pub fn run(args: cli::CheckArgs) -> Result<ExitCode> {
    let mission = load(&args.mission)?;
    let report = check(&mission, args.min_separation_m)?;
    println!("mission {} ({}): {} vehicles, valid", mission.name, args.mission.display(), mission.vehicles.len());
    print_gains(&report);
    print_lumped_bound(&mission, &report);
    print_separation_and_keys(&report);
    print_legs(&report);
    print_operator(&report, (mission.vehicles.len(), mission.reference_end_s()));
    if report.ok() {
        Ok(ExitCode::SUCCESS)
    } else {
        print_refusals(&mission, &report);
        Ok(ExitCode::from(2))
    }
}

/// Where the sliding gain came from, and each component against its eq. 35 bound.
fn print_gains(report: &CheckReport) {
    match &report.gain_source {
        GainSource::Given => println!("sliding gain K given by the mission"),
        GainSource::Computed { margin } => {
            println!("sliding gain K computed by eq. 35 with margin δ = {:?}", margin.as_slice())
        }
    }
    println!("{:>9} {:>10} {:>18} {:>10}", "component", "K", "eq. 35 bound", "margin");
    let violations = report.gain_violations();
    for (j, name) in COMPONENTS.iter().enumerate() {
        println!(
            "{:>9} {:>10.4} {:>18.4} {:>10.4}{}",
            name,
            report.gain[j],
            report.minimum_gain[j],
            report.gain[j] - report.minimum_gain[j],
            if violations.contains(&j) { "  VIOLATED" } else { "" }
        );
    }
}

/// The lumped disturbance's bound without and with the mission's `[uncertainty]`, when it
/// states one, and the warnings of what it leaves uncovered (on stderr).
fn print_lumped_bound(mission: &formation::mission::Mission, report: &CheckReport) {
    if mission.guidance.uncertainty.is_none() {
        return;
    }
    let u = &mission.guidance.uncertainty;
    println!(
        "uncertainty: mass ±{:.0} %, inertia ±{:.0} %, rotor lag ±{:.1} ms, wind {:.1} m/s (drag area {:.3} m²)",
        u.mass_fraction * 100.0,
        u.inertia_fraction * 100.0,
        u.rotor_time_constant_s * 1e3,
        u.wind_mps,
        u.drag_area_m2
    );
    let lumped = &report.lumped;
    println!(
        "{:>9} {:>14} {:>14} {:>14} {:>18}",
        "component", "external", "model error", "lumped bound", "eq. 35 bound with"
    );
    for (j, name) in COMPONENTS.iter().enumerate() {
        println!(
            "{:>9} {:>14.4} {:>14.4} {:>14.4} {:>18.4}",
            name,
            lumped.external[j],
            lumped.model_error[j],
            lumped.external[j] + lumped.model_error[j],
            lumped.minimum_gain[j]
        );
    }
    println!("(ground m/s² for x, y, z; body rad/s² for p1..p3; discrete-gsmc's estimate is projected onto 1.5 × the lumped bound)");
    for warning in &report.uncertainty_warnings {
        eprintln!("warning: {warning}");
    }
}

/// The reference's closest approach against the minimum separation, and each key file.
fn print_separation_and_keys(report: &CheckReport) {
    match &report.closest {
        Some(c) => println!(
            "closest reference approach: {:.4} m between vehicles {} and {} at t = {:.3} s (minimum separation {:.3} m): {}",
            c.distance_m,
            c.pair.0,
            c.pair.1,
            c.t_s,
            report.min_separation_m,
            if report.separation_ok() { "ok" } else { "TOO CLOSE" }
        ),
        None => println!("one vehicle: no separation to check"),
    }
    for (path, problem) in &report.key_files {
        println!("signing key file {}: {}", path.display(), if problem.is_none() { "ok" } else { "REFUSED" });
    }
}

/// The peaks of a one-leg mission's reference on one line; a mission of legs: one line per
/// leg, its window, closest approach and peaks.
fn print_legs(report: &CheckReport) {
    if let [leg] = report.legs.as_slice() {
        println!("peaks of the reference: {}{}", peaks_text(leg), leg_flags(leg, report.min_separation_m));
        return;
    }
    for leg in &report.legs {
        let closest = match &leg.closest {
            Some(c) => {
                format!("closest {:.3} m between {} and {} at t = {:.3} s", c.distance_m, c.pair.0, c.pair.1, c.t_s)
            }
            None => "one vehicle".to_owned(),
        };
        println!(
            "leg {} ({:.1}–{:.1} s, {}): {closest}; peaks: {}{}",
            leg.index,
            leg.window_s.0,
            leg.window_s.1,
            leg.shape_change,
            peaks_text(leg),
            leg_flags(leg, report.min_separation_m)
        );
    }
}

/// `speed …, acceleration …, angular rate …, altitude …` and, with a geofence, its excursion.
fn peaks_text(leg: &LegCheck) -> String {
    let value = |quantity| leg.peaks.get(quantity).map_or(f64::NAN, |p| p.value);
    let mut text = format!(
        "speed {:.3} m/s, acceleration {:.3} m/s², angular rate {:.3} deg/s, altitude {:.3} m",
        value(Quantity::Speed),
        value(Quantity::Acceleration),
        value(Quantity::AngularRate),
        value(Quantity::Altitude)
    );
    if let Some(outside) = leg.peaks.get(Quantity::GeofenceExcursion) {
        text += &if outside.value > 0.0 {
            format!(", {:.3} m outside the geofence", outside.value)
        } else {
            ", inside the geofence".to_owned()
        };
    }
    text
}

/// What the leg breaks, as the gain table's `VIOLATED`.
fn leg_flags(leg: &LegCheck, min_separation_m: f64) -> &'static str {
    let close = leg.closest.as_ref().is_some_and(|c| c.distance_m.is_nan() || c.distance_m < min_separation_m);
    match (close, leg.violations.is_empty()) {
        (true, true) => "  TOO CLOSE",
        (true, false) => "  TOO CLOSE, LIMITS BROKEN",
        (false, false) => "  LIMITS BROKEN",
        (false, true) => "",
    }
}

/// `land`'s and `return`'s lines: certified from every instant, or from which not, each with
/// its worst instant; then the failsafes that would fall back to hold-all (on stderr).
fn print_operator(report: &CheckReport, fleet: (usize, f64)) {
    let land = &report.operator.land;
    let worst = land.worst.as_ref().map(|w| {
        let c = &w.closest;
        format!(
            "closest side by side {:.3} m, vehicles {} and {} at t = {:.2} s",
            c.distance_m, c.pair.0, c.pair.1, w.tau_s
        )
    });
    let way_back = &report.operator.return_home;
    // fly lands a formation it cannot land in place by the way back, where that is certified.
    let land_then = if way_back.certified() {
        "fly moves the formation aside first then: the way back to the start poses, certified from every instant, \
         and lands there"
    } else {
        REFUSED_THEN
    };
    println!("operator land: {}", operator_text(land, worst, land_then, fleet));
    let worst = way_back.worst.as_ref().map(|w| {
        let c = &w.closest;
        format!(
            "vehicles {} and {} within {:.3} m on the way back from t = {:.2} s, {:.2} s into it",
            c.pair.0, c.pair.1, c.distance_m, w.tau_s, c.t_s
        )
    });
    println!("operator return: {}", operator_text(way_back, worst, REFUSED_THEN, fleet));
    for warning in &report.operator_warnings {
        eprintln!("warning: {warning}");
    }
}

/// What `fly` does when asked an operation at an instant it does not certify.
const REFUSED_THEN: &str = "fly refuses it then (DENIED: the mission flies on, hold is always taken)";

/// One operation's verdict with its worst instant (`None`: one vehicle), what `fly` does where
/// it is not certified (`then`) and, when it was sampled more coarsely than
/// [`OPERATOR_SAMPLE_S`], how and why; `fleet`: the vehicles and the reference's end, s.
fn operator_text(
    certificate: &Certificate,
    worst: Option<String>,
    then: &str,
    (vehicles, end_s): (usize, f64),
) -> String {
    let mut text = match (certificate.certified(), worst) {
        (_, None) => "certified from every instant (one vehicle)".to_owned(),
        (true, Some(worst)) => format!("certified from every instant ({worst})"),
        (false, Some(worst)) => {
            format!("not certified from {} ({worst}); {then}", intervals_text(&certificate.uncertified, end_s))
        }
    };
    let pairs = vehicles * vehicles.saturating_sub(1) / 2;
    let (step_s, instants) = (certificate.step_s, certificate.instants);
    if certificate.fleet_bound {
        text += &format!(
            " [from {instants} instants, every {step_s:.2} s: the way back of {pairs} pairs is sampled from at \
             most {RETURN_PAIR_INSTANTS_MAX} pairs × instants]"
        );
    } else if step_s > OPERATOR_SAMPLE_S {
        text += &format!(" [from {instants} instants, every {step_s:.2} s: a long mission]");
    }
    text
}

/// Every failed check, one `error: refused:` line each on stderr.
fn print_refusals(mission: &formation::mission::Mission, report: &CheckReport) {
    for leg in &report.legs {
        for refusal in leg.refusals(report.min_separation_m, mission.legs.len() > 1) {
            eprintln!("error: refused: {refusal}");
        }
    }
    for problem in report.key_problems() {
        eprintln!("error: refused: {problem}");
    }
    if let Some(problem) = &report.rate_problem {
        eprintln!("error: refused: {problem}");
    }
    if !report.gain_violations().is_empty() {
        eprintln!(
            "error: refused: sliding gain components {:?} do not exceed the eq. 35 bound",
            report.gain_violations().iter().map(|&j| COMPONENTS[j]).collect::<Vec<_>>()
        );
    }
}
