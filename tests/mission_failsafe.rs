//! The failsafes' mission keys: `safety.min_battery_percent`, `safety.min_battery_v_per_cell`
//! with `safety.battery_cells`, `fly.on_low_battery` and `fly.on_geofence` load as written,
//! default as documented, and a bad word or a value out of range is refused naming the key,
//! the value and what is allowed.

use std::path::Path;

use formation::mission::{FailsafeAction, Mission, MissionError};

const PAPER: &str = include_str!("../config/paper.toml");

fn load_text(text: &str) -> Result<Mission, MissionError> {
    Mission::parse(text, Path::new("missions/failsafe.toml"))
}

/// The paper's mission with `safety` appended to its `[safety]` section and `fly` to its
/// `[fly]` section.
fn with(safety: &str, fly: &str) -> String {
    assert!(PAPER.contains("\n[safety]\n") && PAPER.contains("\n[fly]\n"), "paper.toml has [safety] and [fly]");
    PAPER.replacen("\n[safety]\n", &format!("\n[safety]\n{safety}\n"), 1).replacen(
        "\n[fly]\n",
        &format!("\n[fly]\n{fly}\n"),
        1,
    )
}

fn error_of(text: &str) -> String {
    let message = load_text(text).expect_err("mission must be refused").to_string();
    assert!(message.contains("missions/failsafe.toml"), "no file name in {message:?}");
    message
}

#[test]
fn the_paper_mission_watches_no_battery_and_takes_the_default_actions() {
    let mission = load_text(PAPER).unwrap();
    let safety = &mission.safety;
    assert_eq!((safety.min_battery_percent, safety.min_battery_v_per_cell, safety.battery_cells), (None, None, None));
    assert_eq!((mission.fly.on_low_battery, mission.fly.on_geofence), (FailsafeAction::Land, FailsafeAction::HoldAll));
}

#[test]
fn every_bound_and_action_loads_as_written() {
    let text = with(
        "min_battery_percent = 30.0\nmin_battery_v_per_cell = 3.3\nbattery_cells = 4",
        "on_low_battery = \"return\"\non_geofence = \"land\"",
    );
    let mission = load_text(&text).unwrap();
    let safety = &mission.safety;
    assert_eq!(
        (safety.min_battery_percent, safety.min_battery_v_per_cell, safety.battery_cells),
        (Some(30.0), Some(3.3), Some(4))
    );
    assert_eq!((mission.fly.on_low_battery, mission.fly.on_geofence), (FailsafeAction::Return, FailsafeAction::Land));
    let hold = load_text(&with("", "on_low_battery = \"hold-all\"\non_geofence = \"hold-all\"")).unwrap();
    assert_eq!((hold.fly.on_low_battery, hold.fly.on_geofence), (FailsafeAction::HoldAll, FailsafeAction::HoldAll));
    // 100 % is a bound (any discharge at all trips it); the cell count alone is accepted.
    let full = load_text(&with("min_battery_percent = 100.0\nbattery_cells = 14", "")).unwrap();
    assert_eq!((full.safety.min_battery_percent, full.safety.battery_cells), (Some(100.0), Some(14)));
}

#[test]
fn a_bad_word_or_a_bound_out_of_range_is_refused_naming_the_key_and_what_is_allowed() {
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "",
            "on_low_battery = \"rtl\"",
            &["line ", "on_low_battery = \"rtl\"", "\"rtl\": expected", "\"return\"", "\"land\"", "\"hold-all\""],
        ),
        (
            "",
            "on_geofence = \"continue\"",
            &["line ", "on_geofence = \"continue\"", "\"continue\": expected", "\"hold-all\""],
        ),
        ("", "on_geofence = 2", &["on_geofence = 2", "invalid type", "string"]),
        (
            "min_battery_percent = 0.0",
            "",
            &["`safety.min_battery_percent` = 0", "a percentage from 0 (excluded) to 100"],
        ),
        ("min_battery_percent = 120.0", "", &["`safety.min_battery_percent` = 120", "to 100"]),
        ("min_battery_percent = nan", "", &["`safety.min_battery_percent` = NaN"]),
        (
            "min_battery_v_per_cell = 1.2\nbattery_cells = 4",
            "",
            &["`safety.min_battery_v_per_cell` = 1.2", "a cell voltage from 2.5 to 4.35 V"],
        ),
        (
            "min_battery_v_per_cell = 3.3",
            "",
            &["`safety.min_battery_v_per_cell` = 3.3", "given with safety.battery_cells"],
        ),
        (
            "min_battery_v_per_cell = 3.3\nbattery_cells = 0",
            "",
            &["`safety.battery_cells` = 0", "1 to 14 cells in series"],
        ),
        ("battery_cells = 15", "", &["`safety.battery_cells` = 15", "1 to 14 cells in series"]),
        ("battery_cells = 3.5", "", &["battery_cells = 3.5", "invalid type"]),
        ("min_battery_volts = 14.0", "", &["unknown field `min_battery_volts`"]),
    ];
    for (safety, fly, fragments) in cases {
        let message = error_of(&with(safety, fly));
        for fragment in *fragments {
            assert!(message.contains(fragment), "{safety:?} / {fly:?}: {fragment:?} not in {message:?}");
        }
    }
}
