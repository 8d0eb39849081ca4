//! The text of `report.md` and `compare.md`: settings, the metrics of `summary.json` with
//! their units, and the figures inline. Pure string building, no I/O.

use std::fmt::Write as _;

use super::plot::trim_number;
use super::run::Run;
use crate::summary::Summary;

/// A metric for a table: four significant digits without trailing zeros, scientific when
/// very small or large, "—" when absent or NaN.
pub(crate) fn number(value: f64) -> String {
    if !value.is_finite() {
        return "—".to_string();
    }
    if value == 0.0 {
        return "0".to_string();
    }
    let trim = |text: &str| -> String {
        if text.contains('.') {
            text.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            text.to_string()
        }
    };
    let magnitude = value.abs();
    if !(1e-3..1e5).contains(&magnitude) {
        let text = format!("{value:.3e}");
        return match text.split_once('e') {
            Some((mantissa, exponent)) => format!("{}e{exponent}", trim(mantissa)),
            None => text,
        };
    }
    let decimals = (3 - magnitude.log10().floor() as i32).clamp(0, 6) as usize;
    trim(&format!("{value:.decimals$}"))
}

fn optional(value: Option<f64>) -> String {
    value.map_or_else(|| "—".to_string(), number)
}

/// Per-vehicle values in one table cell.
fn joined(values: &[f64]) -> String {
    if values.is_empty() {
        return "—".to_string();
    }
    values.iter().map(|v| number(*v)).collect::<Vec<_>>().join(" / ")
}

fn cell(text: &str) -> String {
    text.replace('|', "\\|")
}

/// Vehicle numbers in the order of the summary's per-vehicle arrays.
fn summary_vehicle_ids(run: &Run) -> Vec<crate::mission::VehicleName> {
    if run.summary.vehicle_ids.is_empty() {
        run.trace.vehicle_ids()
    } else {
        run.summary.vehicle_ids.clone()
    }
}

fn at(values: &[f64], k: usize) -> String {
    values.get(k).copied().map_or_else(|| "—".to_string(), number)
}

/// Why a summary has no rotor saturation: the actuators were ideal, or the run could not see
/// the rotors (a flight: the companion only sees telemetry).
fn no_saturation(summary: &Summary) -> String {
    match summary.settings.actuators.as_deref() {
        Some("ideal") => "— (ideal)".to_string(),
        _ => "— (not measured)".to_string(),
    }
}

fn saturation_percent_at(summary: &Summary, k: usize) -> String {
    match &summary.rotor_saturation_fraction {
        None => no_saturation(summary),
        Some(values) => values.get(k).copied().map_or_else(|| "—".to_string(), |f| number(100.0 * f)),
    }
}

fn final_position(summary: &Summary, k: usize) -> String {
    summary
        .final_position_m
        .get(k)
        .map_or_else(|| "—".to_string(), |p| format!("({}, {}, {})", number(p[0]), number(p[1]), number(p[2])))
}

fn min_separation(summary: &Summary) -> String {
    match &summary.min_separation_m {
        None => "—".to_string(),
        Some(m) => format!("{} m, vehicles {}–{} at t = {} s", number(m.value_m), m.pair[0], m.pair[1], number(m.t_s)),
    }
}

/// How the run ended: `outcome.json`'s outcome where the run has one (a flight), in full
/// (`long`) or as a table cell; without one, killed when the trace was recovered from its
/// crash copy, else completed for a `simulate` run.
fn outcome(run: &Run, long: bool) -> String {
    let last_t_s = run.t_s.last().copied().unwrap_or(f64::NAN);
    match &run.outcome {
        Some(recorded) if long => recorded.describe(last_t_s),
        Some(recorded) => recorded.headline(last_t_s),
        None => match &run.trace.recovered {
            Some(recovered) if long => format!(
                "killed before the end: `trace.parquet` has no footer, the trace was recovered from the \
                 {} closed parts of its crash copy (`trace.parts/`), up to t = {} s",
                recovered.parts,
                number(recovered.span_s[1])
            ),
            Some(_) => "killed (trace recovered)".to_string(),
            None => completed_or_unknown(run, long),
        },
    }
}

/// The outcome of a run without `outcome.json` whose trace was closed. A `simulate` run
/// whose summary has no metrics at all still has the provisional summary written before its
/// first step: it was interrupted (Ctrl-C or SIGTERM), at the trace's last row.
fn completed_or_unknown(run: &Run, long: bool) -> String {
    let s = &run.summary;
    let provisional = s.shape_error_max_m.is_none() && s.position_error_rms_m.is_empty();
    let last_t_s = number(run.t_s.last().copied().unwrap_or(f64::NAN));
    match (s.source == "simulate", provisional, long) {
        (true, true, true) => format!(
            "interrupted at t = {last_t_s} s, the time of the trace's last row (Ctrl-C or SIGTERM): summary.json \
             is still the provisional one written before the first step, without metrics"
        ),
        (true, true, false) => format!("interrupted at t = {last_t_s} s"),
        (true, false, true) => "completed (its trace was closed, which a killed run's is not)".to_string(),
        (true, false, false) => "completed".to_string(),
        (false, ..) => "not recorded (no outcome.json)".to_string(),
    }
}

/// The flight times of the trace's first and last rows, what was recorded (not the
/// planned duration).
fn recorded_span(run: &Run) -> String {
    match (run.t_s.first(), run.t_s.last()) {
        (Some(&first), Some(&last)) => format!("t = {} to {} s", number(first), number(last)),
        _ => "—".to_string(),
    }
}

/// The intervals of flight time over which the operator's pause held the mission clock below
/// rate 1, `2.10–6.00 s, 9.00–9.50 s`; `None` for a run never paused.
fn paused_intervals(run: &Run) -> Option<String> {
    let paused = run.clock.paused_s();
    (!paused.is_empty()).then(|| paused.iter().map(|[a, b]| format!("{a:.2}–{b:.2} s")).collect::<Vec<_>>().join(", "))
}

/// The per-vehicle metrics table.
fn vehicle_table(out: &mut String, run: &Run) {
    let s = &run.summary;
    let variation = s.command_total_variation_per_s.as_ref();
    out.push_str(
        "| vehicle | position error rms (m) | position error max (m) | attitude error rms (deg) \
         | attitude error max (deg) | last recorded position (m) | command variation r̄ (m/s) \
         | command variation p̄ (1/s) | rotor saturation (% of time) |\n",
    );
    out.push_str("| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
    for (k, id) in summary_vehicle_ids(run).iter().enumerate() {
        let _ = writeln!(
            out,
            "| {id} | {} | {} | {} | {} | {} | {} | {} | {} |",
            at(&s.position_error_rms_m, k),
            at(&s.position_error_max_m, k),
            at(&s.attitude_error_rms_deg, k),
            at(&s.attitude_error_max_deg, k),
            final_position(s, k),
            variation.map_or_else(|| "—".to_string(), |v| at(&v.position_m, k)),
            variation.map_or_else(|| "—".to_string(), |v| at(&v.attitude_mrp, k)),
            saturation_percent_at(s, k),
        );
    }
}

/// The formation's table: its shape time and shape error, separation and desired distances.
/// With several legs the shape time and distances are the first leg's (each leg's error is in
/// [`leg_table`]) and the shape error is over every leg's window.
fn formation_table(out: &mut String, run: &Run) {
    let s = &run.summary;
    let (first, window) = if run.legs.len() > 1 { (" (leg 0)", "every leg from its t2") } else { ("", "t ≥ t2") };
    out.push_str("| formation | value |\n| --- | --- |\n");
    let _ = writeln!(out, "| shape time t2{first} | {} s |", trim_number(s.t2_s));
    // A simulated world: the shape error the companion saw from its estimates, and the true one.
    let truth = s.true_shape_error_max_m.is_some() || s.true_shape_error_rms_m.is_some();
    let seen = if truth { " (seen)" } else { "" };
    let _ = writeln!(out, "| shape error max, {window}{seen} | {} m |", optional(s.shape_error_max_m));
    let _ = writeln!(out, "| shape error rms, {window}{seen} | {} m |", optional(s.shape_error_rms_m));
    if truth {
        let _ = writeln!(out, "| true shape error max, {window} | {} m |", optional(s.true_shape_error_max_m));
        let _ = writeln!(out, "| true shape error rms, {window} | {} m |", optional(s.true_shape_error_rms_m));
    }
    let _ = writeln!(out, "| minimum separation | {} |", min_separation(s));
    let _ = writeln!(out, "| separation limit | {} m |", optional(s.min_separation_limit_m));
    let _ = writeln!(out, "| vehicle radius | {} m |", optional(s.vehicle_radius_m));
    for pair in &s.pairs {
        let _ = writeln!(
            out,
            "| desired distance {}–{}{first} | {} m |",
            pair.pair[0],
            pair.pair[1],
            number(pair.desired_distance_m)
        );
    }
}

/// A leg's shape error for a table: "no samples" where no instant of the run fell in its
/// window.
fn leg_error(value: Option<f64>) -> String {
    value.map_or_else(|| "no samples".to_string(), number)
}

/// The per-leg table of a run of several legs (a run of one leg has its figures in the
/// formation table already): each leg's window and its shape error over `[shape from, to)`
/// with its own pairs; the true figures too in a simulated world.
fn leg_table(out: &mut String, run: &Run) {
    if run.legs.len() <= 1 {
        return;
    }
    let truth = run.legs.iter().any(|leg| leg.true_shape_error_max_m.is_some());
    out.push_str("Each leg's shape error, over `[shape from, to)` with the distances of its own shape:\n\n");
    out.push_str("| leg | from (s) | to (s) | shape from (s) | shape error max (m) | rms (m) |");
    out.push_str(if truth { " true max (m) | true rms (m) |\n" } else { "\n" });
    out.push_str("| --- | --- | --- | --- | --- | --- |");
    out.push_str(if truth { " --- | --- |\n" } else { "\n" });
    for leg in &run.legs {
        let _ = write!(
            out,
            "| {} | {} | {} | {} | {} | {} |",
            leg.index,
            number(leg.t_start_s),
            number(leg.t_end_s),
            number(leg.shape_from_s),
            leg_error(leg.shape_error_max_m),
            leg_error(leg.shape_error_rms_m),
        );
        if truth {
            let _ =
                write!(out, " {} | {} |", leg_error(leg.true_shape_error_max_m), leg_error(leg.true_shape_error_rms_m));
        }
        out.push('\n');
    }
    out.push('\n');
}

/// `report.md` for one run; `images` are the file names written, in figure order.
pub(crate) fn report(run: &Run, vehicle_id: &crate::mission::VehicleName, images: &[(String, &str)]) -> String {
    let s = &run.summary;
    let mut out = String::new();
    let mission = if s.mission.is_empty() { "(unnamed)" } else { &s.mission };
    let _ = writeln!(out, "# Formation report: {mission}\n");
    let ids = run.trace.vehicle_ids().iter().map(ToString::to_string).collect::<Vec<_>>().join(", ");
    let source = if s.source.is_empty() { "unknown" } else { &s.source };
    let _ = writeln!(
        out,
        "Source: {source}. Trace: {} rows, vehicles {ids}. Position and attitude figures: vehicle {vehicle_id}.\n",
        run.trace.rows,
    );
    let _ = writeln!(out, "**Outcome:** {}.\n", outcome(run, true));
    let planned = s.settings.duration_s.map_or(String::new(), |d| format!(" (planned duration {} s)", number(d)));
    let _ = writeln!(out, "**Recorded:** {}{planned}.\n", recorded_span(run));
    if let Some(paused) = paused_intervals(run) {
        let _ = writeln!(
            out,
            "**Paused (clock rate below 1):** {paused} of flight time, shaded in the figures; their time axis is \
             flight time, the leg times of summary.json and of the tables are mission time.\n"
        );
    }

    out.push_str("## Settings\n\n");
    let settings = s.settings.entries();
    if settings.is_empty() {
        out.push_str("No settings recorded in summary.json.\n\n");
    } else {
        out.push_str("| setting | value |\n| --- | --- |\n");
        for (name, value) in settings {
            let _ = writeln!(out, "| {} | {} |", cell(&name), cell(&value));
        }
        out.push('\n');
    }

    out.push_str("## Summary\n\n");
    vehicle_table(&mut out, run);
    out.push('\n');
    formation_table(&mut out, run);
    out.push('\n');
    leg_table(&mut out, run);

    out.push_str("## Figures\n\n");
    for (file, caption) in images {
        let _ = writeln!(out, "### {caption}\n\n![{caption}]({file})\n");
    }
    out
}

/// `compare.md` for several runs, side by side; `image` is the figure's file name.
pub(crate) fn comparison(runs: &[Run], image: &str) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Comparison of {} runs\n", runs.len());
    out.push_str("| |");
    for run in runs {
        let _ = write!(out, " {} |", cell(&run.label));
    }
    out.push_str("\n| --- |");
    for _ in runs {
        out.push_str(" --- |");
    }
    out.push('\n');

    let mut row = |name: &str, value: &dyn Fn(&Run) -> String| {
        let _ = write!(out, "| {name} |");
        for run in runs {
            let _ = write!(out, " {} |", cell(&value(run)));
        }
        out.push('\n');
    };
    row("directory", &|r| format!("`{}`", r.dir.display()));
    row("mission", &|r| r.summary.mission.clone());
    row("source", &|r| r.summary.source.clone());
    row("outcome", &|r| outcome(r, false));
    row("recorded span", &recorded_span);
    if runs.iter().any(|r| !r.clock.paused_s().is_empty()) {
        row("paused (clock rate below 1)", &|r| paused_intervals(r).unwrap_or_else(|| "—".to_string()));
    }
    let mut setting_names: Vec<String> = Vec::new();
    for run in runs {
        for (name, _) in run.summary.settings.entries() {
            if !setting_names.contains(&name) {
                setting_names.push(name);
            }
        }
    }
    for name in &setting_names {
        row(name, &|r| {
            r.summary
                .settings
                .entries()
                .into_iter()
                .find(|(n, _)| n == name)
                .map_or_else(|| "—".to_string(), |(_, v)| v)
        });
    }
    // Runs of several legs measure the shape over each leg's window, with its own pairs.
    let window = if runs.iter().any(|r| r.legs.len() > 1) { "every leg from its t2" } else { "t ≥ t2" };
    row(&format!("shape error max, {window} (m)"), &|r| optional(r.summary.shape_error_max_m));
    row(&format!("shape error rms, {window} (m)"), &|r| optional(r.summary.shape_error_rms_m));
    if runs.iter().any(|r| r.summary.true_shape_error_max_m.is_some()) {
        row(&format!("true shape error max, {window} (m)"), &|r| optional(r.summary.true_shape_error_max_m));
        row(&format!("true shape error rms, {window} (m)"), &|r| optional(r.summary.true_shape_error_rms_m));
    }
    row("minimum separation", &|r| min_separation(&r.summary));
    row("position error rms (m), per vehicle", &|r| joined(&r.summary.position_error_rms_m));
    row("position error max (m), per vehicle", &|r| joined(&r.summary.position_error_max_m));
    row("attitude error rms (deg), per vehicle", &|r| joined(&r.summary.attitude_error_rms_deg));
    row("attitude error max (deg), per vehicle", &|r| joined(&r.summary.attitude_error_max_deg));
    row("command variation r̄ (m/s), per vehicle", &|r| {
        r.summary.command_total_variation_per_s.as_ref().map_or_else(|| "—".to_string(), |v| joined(&v.position_m))
    });
    row("command variation p̄ (1/s), per vehicle", &|r| {
        r.summary.command_total_variation_per_s.as_ref().map_or_else(|| "—".to_string(), |v| joined(&v.attitude_mrp))
    });
    row("rotor saturation (% of time), per vehicle", &|r| match &r.summary.rotor_saturation_fraction {
        None => no_saturation(&r.summary),
        Some(values) => joined(&values.iter().map(|f| 100.0 * f).collect::<Vec<_>>()),
    });
    let _ = writeln!(
        out,
        "\nPer-vehicle values are in the order of each run's vehicle_ids. \
         The figure overlays the runs; position and attitude errors are those of the worst \
         vehicle at each time.\n\n![comparison]({image})"
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_keep_four_significant_digits_and_mark_missing_values() {
        assert_eq!(number(1.16), "1.16");
        assert_eq!(number(1.23456), "1.235");
        assert_eq!(number(0.0012), "0.0012");
        assert_eq!(number(0.0004), "4e-4");
        assert_eq!(number(0.000_412_34), "4.123e-4");
        assert_eq!(number(12.0), "12");
        assert_eq!(number(123_456.0), "1.235e5");
        assert_eq!(number(-2.5), "-2.5");
        assert_eq!(number(f64::NAN), "—");
        assert_eq!(number(0.0), "0");
    }

    #[test]
    fn missing_rotor_saturation_says_why() {
        let summary = |source: &str, actuators: &str, saturation: &str| -> Summary {
            serde_json::from_str(&format!(
                r#"{{"mission": "m", "source": "{source}", "settings": {{"actuators": "{actuators}"}},
                    "t2_s": 3.0, "pairs": [], "rotor_saturation_fraction": {saturation}}}"#
            ))
            .unwrap()
        };
        assert_eq!(saturation_percent_at(&summary("simulate", "ideal", "null"), 0), "— (ideal)");
        assert_eq!(saturation_percent_at(&summary("fly", "rotors", "null"), 0), "— (not measured)");
        assert_eq!(saturation_percent_at(&summary("simulate", "rotors", "[0.0011]"), 0), "0.11");
    }

    #[test]
    fn a_run_of_legs_has_a_row_per_leg_and_says_where_a_leg_had_no_samples() {
        let text = report(&crate::report::run::tests::two_leg_run(), &1.into(), &[]);
        let table = "| leg | from (s) | to (s) | shape from (s) | shape error max (m) | rms (m) |\n\
                     | --- | --- | --- | --- | --- | --- |\n\
                     | 0 | 0 | 4.5 | 3 | 0.004 | 0.002 |\n\
                     | 1 | 4.5 | 6 | 5 | no samples | no samples |\n";
        assert!(text.contains(table), "{text}");
        assert!(text.contains("| shape error max, every leg from its t2 | 0.0061 m |"), "{text}");
        assert!(text.contains("| desired distance 1–2 (leg 0) | 2 m |"), "{text}");
        let compared = comparison(&[crate::report::run::tests::two_leg_run()], "compare.png");
        assert!(compared.contains("| shape error max, every leg from its t2 (m) | 0.0061 |"), "{compared}");
    }

    #[test]
    fn a_summary_without_legs_has_no_leg_table() {
        let synthetic = crate::report::synthetic::SyntheticRun { duration_s: 1.0, ..Default::default() };
        let trace = crate::report::trace::Trace::parse(std::path::Path::new("trace.csv"), &synthetic.trace_csv())
            .expect("trace parses");
        let summary: Summary = serde_json::from_str(&synthetic.summary_json()).expect("summary parses");
        let run = Run::new(std::path::Path::new("one-leg"), summary, trace).expect("run derives");
        let text = report(&run, &1.into(), &[]);
        assert!(!text.contains("| leg |"), "{text}");
        assert!(text.contains("| shape error max, t ≥ t2 | 0.0061 m |"), "{text}");
        assert!(text.contains("| desired distance 1–2 | 2 m |"), "{text}");
    }
}
