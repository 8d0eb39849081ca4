//! Missions with legs: config/tour.toml loads as the three legs it writes, and every way a
//! leg, its shape or the `[limits]` beside them can be wrong is refused with the key path
//! (`legs[k]...`, as every array key of a mission, from 0) and the reason in the message.

use std::path::Path;

use formation::mission::{Geofence, Mission, MissionError};
use formation::shaper::ShapeChange;
use nalgebra::Vector3;

const TOUR: &str = include_str!("../config/tour.toml");
const PAPER: &str = include_str!("../config/paper.toml");

fn load_text(text: &str) -> Result<Mission, MissionError> {
    Mission::parse(text, Path::new("missions/broken.toml"))
}

/// `text` with one exact fragment replaced, failing if it is not there once.
fn edit(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "fragment {from:?} is not in the file exactly once");
    text.replacen(from, to, 1)
}

fn error_of(text: &str) -> String {
    let message = load_text(text).expect_err("mission must be refused").to_string();
    assert!(message.contains("missions/broken.toml"), "no file name in {message:?}");
    message
}

fn assert_refused(text: &str, fragments: &[&str]) {
    let message = error_of(text);
    for fragment in fragments {
        assert!(message.contains(fragment), "{fragment:?} not in {message:?}");
    }
}

/// The tour's leg 2 (`legs[2]`): the line into a square, its fourth slot the last.
const LAST_SLOT: &str = "[[legs.shape]]\nid = 4\noffset_m = [1.25, -1.25, 0.0]\n";
/// The tour's box geofence, both lines.
const BOX: &str = "min_m = [-1.0, -2.0, -0.5]\nmax_m = [7.0, 24.0, 7.0]\n";

#[test]
fn the_tour_loads_as_three_legs_at_0_7_and_18_s_with_the_turn_rigid() {
    let m = load_text(TOUR).unwrap();
    assert_eq!(m.legs.len(), 3);
    let starts: Vec<f64> = m.legs.iter().map(|l| l.start_s).collect();
    assert_eq!(starts, vec![0.0, 7.0, 18.0]);
    let changes: Vec<ShapeChange> = m.legs.iter().map(|l| l.shape_change).collect();
    assert_eq!(changes, vec![ShapeChange::Linear, ShapeChange::Rigid, ShapeChange::Linear]);
    // The first leg's slots are the vehicles' own; the second keeps them; the third is the square.
    assert_eq!(m.vehicles[3].offset_m, Vector3::new(3.0, 0.0, 0.0));
    assert_eq!(m.legs[1].shape, m.legs[0].shape);
    assert_eq!(m.legs[2].shape[3].offset_m, Vector3::new(1.25, -1.25, 0.0));
    // Leg 2 ends its motion at 18 + 6 s and holds 3 s: the 27 s of the flight.
    assert_eq!((m.legs[2].shape_from_s(), m.legs[2].motion_end_s() + m.legs[2].hold_s), (24.0, 27.0));
    assert_eq!(m.leg_end_s(1, m.fly.duration_s), 18.0);
    assert_eq!(m.leg_end_s(2, m.fly.duration_s), 27.0);
    assert_eq!(m.limits.max_speed_mps, Some(4.0));
    let fence = Geofence::Box { min_m: Vector3::new(-1.0, -2.0, -0.5), max_m: Vector3::new(7.0, 24.0, 7.0) };
    assert_eq!(m.limits.geofence, Some(fence));
}

#[test]
fn a_negative_hold_names_the_leg_and_its_hold() {
    assert_refused(&edit(TOUR, "hold_s = 3.0", "hold_s = -1.0"), &["legs[2].hold_s", "-1"]);
}

#[test]
fn a_shape_without_a_vehicle_names_the_vehicle() {
    let text = edit(TOUR, LAST_SLOT, "");
    assert_refused(&text, &["legs[2].shape", "3 entries", "a slot for every vehicle", "vehicle 4 has none"]);
}

#[test]
fn a_shape_with_an_unknown_vehicle_lists_the_mission_s_ids() {
    let text = edit(TOUR, LAST_SLOT, &LAST_SLOT.replace("id = 4", "id = 9"));
    assert_refused(&text, &["legs[2].shape[3].id", "9", "a vehicle of the mission (ids 1, 2, 3, 4)"]);
}

#[test]
fn a_shape_with_a_vehicle_twice_is_refused() {
    let text = edit(TOUR, LAST_SLOT, &LAST_SLOT.replace("id = 4", "id = 3"));
    assert_refused(&text, &["legs[2].shape[3].id", "3", "each vehicle once"]);
}

#[test]
fn a_leg_of_1e9_s_is_longer_than_a_battery() {
    let text = edit(TOUR, "t1_s = 10.0", "t1_s = 1e9");
    assert_refused(&text, &["legs[1].t1_s", "1000000000", "3600 s", "one battery"]);
}

#[test]
fn a_leg_that_starts_before_the_previous_one_ends_is_refused() {
    // Leg 1 ends its motion at 17 s and holds 1 s: leg 2 may start at 18 s at the earliest.
    let text = edit(TOUR, "hold_s = 3.0", "hold_s = 3.0\nstart_s = 10.0");
    assert_refused(&text, &["legs[2].start_s", "10", "the end of legs[1] and its hold, 18 s", "in the order written"]);
    // A later start is a pause before the leg, and loads.
    let later = load_text(&edit(TOUR, "hold_s = 3.0", "hold_s = 3.0\nstart_s = 18.5")).unwrap();
    assert_eq!(later.legs[2].start_s, 18.5);
}

#[test]
fn both_a_formation_and_legs_are_refused() {
    let formation = "[formation]\nfinal_position_m = [3.0, 0.0, 5.0]\nfinal_attitude_euler123_deg = [0.0, 0.0, 0.0]\n\
                     t1_s = 6.0\nt2_s = 6.0\nt3_s = 6.0\n\n[limits]";
    let text = edit(TOUR, "[limits]\n", &format!("{formation}\n"));
    assert_refused(&text, &["legs", "3 legs", "no [[legs]] beside [formation]"]);
}

#[test]
fn neither_a_formation_nor_legs_is_refused() {
    let start = TOUR.find("# Leg 1").expect("the first leg's comment");
    let end = TOUR.find("[limits]").expect("the limits");
    let text = format!("{}{}", &TOUR[..start], &TOUR[end..]);
    assert!(!text.contains("[[legs]]"));
    assert_refused(&text, &["no [formation] (or [[legs]]) section"]);
}

#[test]
fn an_unknown_key_in_a_leg_is_refused_on_its_line() {
    let text = edit(TOUR, "shape_change = \"rigid\"", "shape_change = \"rigid\"\nspeed_mps = 2.0");
    let line = text.lines().position(|l| l.starts_with("speed_mps")).unwrap() + 1;
    assert_refused(&text, &[&format!("line {line}"), "speed_mps = 2.0", "unknown field `speed_mps`", "hold_s"]);
}

#[test]
fn an_unknown_shape_change_lists_the_allowed_names() {
    let text = edit(TOUR, "shape_change = \"rigid\"", "shape_change = \"bent\"");
    assert_refused(&text, &["shape_change = \"bent\"", "\"bent\": expected \"linear\" or \"rigid\""]);
}

#[test]
fn a_last_leg_that_reaches_its_shape_after_the_flight_is_refused_and_says_why() {
    // Leg 2 starts at 18 s in a 27 s flight: its shape must be reached within 9 s.
    let text = edit(TOUR, "t2_s = 6.0\nt3_s = 6.0\nhold_s = 3.0", "t2_s = 10.0\nt3_s = 6.0\nhold_s = 3.0");
    let why = "no instant of it measures the shape error";
    assert_refused(&text, &["legs[2].t2_s", "10", "duration_s = 27 s", "which starts at 18 s", "by 9 s", why]);
    // The paper's one leg, 30 s to its shape in a 12 s mission: its key is formation.t2_s.
    let paper = edit(PAPER, "t2_s = 3.0 ", "t2_s = 30.0 ");
    assert_refused(&paper, &["formation.t2_s", "30", "duration_s = 12 s", "by 12 s", why]);
    let message = error_of(&paper);
    assert!(!message.contains("legs["), "a [formation] mission's message speaks of no legs: {message:?}");
}

#[test]
fn a_geofence_box_with_min_not_below_max_names_the_axis() {
    let text = edit(TOUR, "min_m = [-1.0, -2.0, -0.5]", "min_m = [-1.0, 24.0, -0.5]");
    assert_refused(&text, &["limits.geofence.max_m[1]", "24", "more than min_m[1] = 24"]);
}

#[test]
fn a_crossed_polygon_is_refused() {
    // A bow tie: the edges (10, 10)-(10, 0) and (0, 10)-(0, 0) are joined crosswise.
    let polygon = "polygon_m = [[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]]\nfloor_m = -1.0\nceiling_m = 7.0\n";
    assert_refused(&edit(TOUR, BOX, polygon), &["limits.geofence.polygon_m", "4 vertices", "no two edges cross"]);
    // The same corners in order are a square, and load.
    let square =
        "polygon_m = [[-1.0, -2.0], [7.0, -2.0], [7.0, 24.0], [-1.0, 24.0]]\nfloor_m = -1.0\nceiling_m = 7.0\n";
    let fence = load_text(&edit(TOUR, BOX, square)).unwrap().limits.geofence;
    assert!(matches!(fence, Some(Geofence::Polygon { ref vertices_m, .. }) if vertices_m.len() == 4), "{fence:?}");
}

#[test]
fn a_polygon_with_its_floor_not_below_its_ceiling_is_refused() {
    let prism = "polygon_m = [[-1.0, -2.0], [7.0, -2.0], [7.0, 24.0], [-1.0, 24.0]]\nfloor_m = 7.0\nceiling_m = 7.0\n";
    assert_refused(&edit(TOUR, BOX, prism), &["limits.geofence.ceiling_m", "7", "more than floor_m = 7"]);
}

#[test]
fn a_geofence_both_box_and_polygon_is_refused() {
    let both = format!("{BOX}polygon_m = [[-1.0, -2.0], [7.0, -2.0], [7.0, 24.0]]\nfloor_m = -1.0\nceiling_m = 7.0\n");
    let text = edit(TOUR, BOX, &both);
    assert_refused(
        &text,
        &["limits.geofence", "either min_m and max_m (a box) or polygon_m with floor_m and ceiling_m"],
    );
}
