//! Mission files: every file in `config/` loads, the paper's file holds Table 1, and invalid
//! files get an error naming the file, the key path, the bad value and what is allowed.

use std::path::Path;

use formation::mission::{Endpoint, GainSource, Mission, MissionError, UdpAddress, VehicleLink};
use formation_sitl::attitude::{euler123_from_quaternion, quaternion_from_euler123, rotation_angle};
use formation_sitl::disturbance::Disturbance;
use nalgebra::{Vector3, Vector6};

const PAPER: &str = include_str!("../config/paper.toml");

fn load_text(text: &str) -> Result<Mission, MissionError> {
    Mission::parse(text, Path::new("missions/broken.toml"))
}

/// Replaces one exact line fragment of the paper's mission, failing if it is not there.
fn edit(from: &str, to: &str) -> String {
    assert!(PAPER.contains(from), "fragment {from:?} not in paper.toml");
    PAPER.replacen(from, to, 1)
}

fn error_of(text: &str) -> String {
    let error = load_text(text).expect_err("mission must be refused");
    let message = error.to_string();
    assert!(message.contains("missions/broken.toml"), "no file name in {message:?}");
    message
}

#[test]
fn every_config_file_loads() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config"));
    let mut count = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            Mission::load(&path).unwrap_or_else(|e| panic!("{e}"));
            count += 1;
        }
    }
    assert!(count >= 1);
}

#[test]
// Table 1 writes 1.4142, not √2: the test checks the value as the paper gives it.
#[allow(clippy::approx_constant)]
fn paper_mission_holds_table_1() {
    let m = load_text(PAPER).unwrap();
    assert_eq!(m.vehicles.len(), 3);
    assert_eq!(m.legs[0].formation.final_position_m, Vector3::new(4.0, 6.0, 10.0));
    assert_eq!((m.legs[0].formation.t1_s, m.legs[0].formation.t2_s, m.legs[0].formation.t3_s), (9.0, 3.0, 5.0));
    let starts: Vec<_> = m.vehicles.iter().map(|v| v.initial_position_m).collect();
    assert_eq!(starts, vec![Vector3::zeros(), Vector3::new(-1.0, -1.0, 0.0), Vector3::new(-2.0, -2.0, 0.0)]);
    assert_eq!(m.vehicles[1].offset_m, Vector3::new(1.4142, -1.4142, 0.0));
    let desired = quaternion_from_euler123(20f64.to_radians(), 5f64.to_radians(), 10f64.to_radians());
    for v in &m.vehicles {
        assert!(rotation_angle(&(v.attitude_in_formation.inverse() * desired)) < 1e-12);
        let angles = euler123_from_quaternion(&v.attitude_in_formation).map(f64::to_degrees);
        assert!((angles - Vector3::new(20.0, 5.0, 10.0)).norm() < 1e-9);
    }
    assert_eq!(m.airframe.mass_kg, 1.0);
    assert_eq!(m.airframe.arm_length_m, 0.5);
    assert_eq!(m.airframe.inertia_kgm2[(0, 0)], 0.015);
    assert_eq!(m.guidance.gains.sliding, Vector6::new(1.32, 1.1, 0.88, 17.33, 13.33, 10.67));
    assert_eq!(m.guidance.gain_source, GainSource::Given);
    assert_eq!(m.pd_gains.k2, Vector3::repeat(2.0));
    assert_eq!(m.pd_gains.k3, Vector3::repeat(3.0));
    assert_eq!(m.simulation.dt_s, 0.001);
    match m.disturbance {
        Disturbance::Cosine { amplitude, angular_frequency_radps, phase_step_rad } => {
            assert_eq!(amplitude, Vector6::new(-0.6, 0.5, -0.4, -0.1, 0.08, -0.05));
            assert_eq!(angular_frequency_radps, 1.0);
            assert!((phase_step_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        }
        other => panic!("paper disturbance is the cosine, got {other:?}"),
    }
}

#[test]
fn gains_computed_from_bounds_by_eq_35() {
    let text =
        edit("gain = [1.32, 1.1, 0.88, 17.33, 13.33, 10.67]  # paper: K", "margin = [0.1, 0.1, 0.1, 1.0, 1.0, 1.0]");
    let m = load_text(&text).unwrap();
    // K_r = |ν_f| / m + δ, K_p = ½ Σ|J⁻¹| τ_max + δ = 7.667 + 1.
    let k = m.guidance.gains.sliding;
    assert!(
        (k - Vector6::new(0.7, 0.6, 0.5, 8.666_666_666_666_666, 8.666_666_666_666_666, 8.666_666_666_666_666)).amax()
            < 1e-9,
        "{k:?}"
    );
    assert!(matches!(m.guidance.gain_source, GainSource::Computed { .. }));
}

/// (edit from, edit to, fragments the message must contain)
const CASES: &[(&str, &str, &[&str])] = &[
    ("mass_kg = 1.0 ", "mass_kg = 1.0\nmass_g = 1000.0 ", &["unknown field", "mass_g"]),
    ("mass_kg = 1.0 ", "mass_kg = \"heavy\" ", &["mass_kg", "invalid type"]),
    ("mass_kg = 1.0 ", "mass_kg = -1.0 ", &["airframe.mass_kg", "-1", "> 0"]),
    ("t2_s = 3.0 ", "t2_s = 0.0 ", &["formation.t2_s", "from 0 (excluded) to 3600 s"]),
    ("t1_s = 9.0 ", "t1_s = 1e308 ", &["formation.t1_s", "1e308", "3600 s"]),
    ("rotor_time_constant_s = 0.015", "rotor_time_constant_s = 15", &["airframe.rotor_time_constant_s", "0.5 s"]),
    ("rotor_time_constant_s = 0.015", "rotor_time_constant_s = 0.2", &["rotor_time_constant_s", "at most 0.1000 s"]),
    ("mass_kg = 1.0 ", "mass_kg = 1000.0 ", &["airframe.mass_kg", "2.595 kg", "rotor_max_thrust_n = 6 N"]),
    ("[airframe]", "[airframe_typo]", &["no [airframe] section"]),
    ("id = 3\n", "id = 2\n", &["vehicles[2].id", "unique", "vehicles[1]"]),
    ("id = 3\n", "id = 0\n", &["vehicles[2].id", "1 to 255"]),
    ("id = 3\n", "id = 300\n", &["vehicles[2].id", "300", "1 to 255"]),
    ("tilt_deg = 45.0", "tilt_deg = 0.0", &["airframe.tilt_deg", "not fully actuated"]),
    (
        "switching = \"sign\" ",
        "switching = \"tanh\" ",
        &["line ", "switching = \"tanh\"", "\"tanh\": expected \"sign\" or \"boundary-layer:PHI\""],
    ),
    (
        "integrator = \"euler\" ",
        "integrator = \"rk5\" ",
        &["line ", "integrator = \"rk5\"", "\"rk5\": expected \"euler\" or \"rk4\""],
    ),
    (
        "actuators = \"rotors\" ",
        "actuators = \"perfect\" ",
        &["line ", "actuators = \"perfect\"", "\"perfect\": expected \"ideal\" or \"rotors\""],
    ),
    ("rotor_max_thrust_n = 6.0", "rotor_max_thrust_n = 2.0", &["airframe.rotor_max_thrust_n", "hover thrust"]),
    ("rate_hz = 1000.0 ", "rate_hz = 0.0 ", &["guidance.rate_hz", "> 0"]),
    ("dt_s = 0.001 ", "dt_s = nan ", &["simulation.dt_s", "NaN", "finite"]),
    (
        "on_vehicle_lost = \"hold-all\"",
        "on_vehicle_lost = \"panic\"",
        &["line ", "on_vehicle_lost = \"panic\"", "\"panic\": expected \"hold-all\" or \"continue\""],
    ),
    ("on_vehicle_lost = \"hold-all\"", "on_vehicle_lost = 1", &["on_vehicle_lost = 1", "invalid type", "string"]),
    ("model = \"cosine\" ", "model = \"gusty\" ", &["gusty", "cosine"]),
    ("initial_position_m = [0.0, 0.0, 0.0] ", "initial_position_m = [0.0, 0.0] ", &["initial_position_m"]),
    ("min_separation_m = 1.0", "min_separation_m = -0.5", &["safety.min_separation_m", "≥ 0"]),
    (
        "min_separation_m = 1.0",
        "min_separation_m = 1.0\non_spoofing = \"ignore\"",
        &["line ", "on_spoofing = \"ignore\"", "\"ignore\": expected \"hold-all\" or \"warn\""],
    ),
    ("gain = [1.32, 1.1, 0.88, 17.33, 13.33, 10.67]  # paper: K", "", &["guidance", "gain", "margin"]),
    (
        "gain = [1.32, 1.1, 0.88, 17.33, 13.33, 10.67]  # paper: K",
        "gain = [1.32, 1.1, 0.88, 17.33, 13.33, 10.67]\nmargin = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]",
        &["guidance.margin", "not both"],
    ),
    ("id = 1\n", "id = 1\naddress = \"localhost\"\n", &["vehicles[0].address", "localhost", "expected HOST:PORT"]),
    (
        "[safety]",
        "[[faults]]\nkind = \"rotor-failure\"\nvehicle = 9\nrotor = 2\nat_s = 1.0\n\n[safety]",
        &["faults[0].vehicle", "9", "[[vehicles]]"],
    ),
    (
        "[safety]",
        "[[faults]]\nkind = \"rotor-failure\"\nvehicle = 3\nrotor = 7\nat_s = 1.0\n\n[safety]",
        &["faults[0].rotor", "7", "1 to 6"],
    ),
    (
        "[safety]",
        "[[faults]]\nkind = \"link-down\"\nvehicle = 2\nfrom_s = 5.0\nto_s = 4.0\n\n[safety]",
        &["faults[0].to_s", "after from_s"],
    ),
    (
        "[safety]",
        "[[faults]]\nkind = \"estimator-reset\"\nvehicle = 1\nat_s = -1.0\nposition_m = [0.5, 0.0, 0.0]\nyaw_deg = 10.0\n\n[safety]",
        &["faults[0].at_s", "-1"],
    ),
    (
        "[safety]",
        "[[faults]]\nkind = \"estimator-reset\"\nvehicle = 1\nat_s = 6.0\nposition_m = [8.0, 8.0, 0.0]\nyaw_deg = 10.0\n\n[safety]",
        &["faults[0].position_m", "at most 10 m", "11.314 m"],
    ),
    (
        "[safety]",
        "[[faults]]\nkind = \"estimator-reset\"\nvehicle = 1\nat_s = 6.0\nposition_m = [0.5, 0.0, 0.0]\nyaw_deg = 200.0\n\n[safety]",
        &["faults[0].yaw_deg", "200", "-180 to 180"],
    ),
    (
        "[safety]",
        "[[faults]]\nkind = \"estimator-reset\"\nvehicle = 4\nat_s = 6.0\nposition_m = [0.5, 0.0, 0.0]\nyaw_deg = 10.0\n\n[safety]",
        &["faults[0].vehicle", "4", "[[vehicles]]"],
    ),
    (
        "[safety]",
        "[[faults]]\nkind = \"estimator-reset\"\nvehicle = 1\nat_s = 6.0\nposition_m = [0.5, 0.0, 0.0]\n\n[safety]",
        &["missing field `yaw_deg`"],
    ),
    (
        "[safety]",
        "[[faults]]\nkind = \"estimator-reset\"\nvehicle = 1\nat_s = 6.0\nposition_m = [0.5, 0.0, 0.0]\nyaw_deg = 10.0\nheading_deg = 3.0\n\n[safety]",
        &["unknown field `heading_deg`"],
    ),
];

#[test]
fn an_estimator_reset_fault_loads_as_written() {
    let text = edit(
        "[safety]",
        "[[faults]]\nkind = \"estimator-reset\"\nvehicle = 2\nat_s = 6.0\nposition_m = [0.5, 0.0, -0.2]\nyaw_deg = -10.0\n\n[safety]",
    );
    let faults = load_text(&text).unwrap().faults;
    assert_eq!(
        faults,
        vec![formation::mission::FaultSpec::EstimatorReset {
            vehicle: 2,
            at_s: 6.0,
            position_m: [0.5, 0.0, -0.2],
            yaw_deg: -10.0
        }]
    );
}

#[test]
fn invalid_missions_name_the_key_the_value_and_what_is_allowed() {
    for (from, to, fragments) in CASES {
        let message = error_of(&edit(from, to));
        for fragment in *fragments {
            assert!(message.contains(fragment), "for {to:?}: {fragment:?} not in {message:?}");
        }
    }
    assert!(CASES.len() >= 12);
}

#[test]
fn a_wrong_enumerated_setting_gets_the_line_the_column_and_the_allowed_values() {
    let text = edit("on_complete = \"hold\"", "on_complete = \"crash\"");
    let line = text.lines().position(|l| l.starts_with("on_complete")).expect("the edited line") + 1;
    let message = error_of(&text);
    let gutter = " ".repeat(line.to_string().len() + 1);
    let expected = format!(
        "mission missions/broken.toml: TOML parse error at line {line}, column 15\n\
         {gutter}|\n\
         {line} | on_complete = \"crash\"\n\
         {gutter}|               ^^^^^^^\n\
         \"crash\": expected \"hold\" or \"land\""
    );
    assert_eq!(message, expected);
}

#[test]
fn unreadable_file_names_the_path() {
    let error = Mission::load(Path::new("/nonexistent/mission.toml")).unwrap_err();
    assert!(error.to_string().contains("/nonexistent/mission.toml"));
}

#[test]
fn signing_names_key_files_relative_to_the_mission() {
    let unsigned = load_text(PAPER).unwrap();
    assert!(!unsigned.signing.enabled() && !unsigned.signing.require);
    assert_eq!(unsigned.signing.key_files, vec![None, None, None]);

    // The formation's key for all, vehicle 2's own, relative paths from missions/.
    let text = edit("id = 2\n", "id = 2\nsigning_key_file = \"/etc/formation/v2.key\"\n")
        + "\n[signing]\nkey_file = \"keys/fleet.key\"\nrequire = true\n";
    let mission = load_text(&text).unwrap();
    assert!(mission.signing.require && mission.signing.enabled());
    let fleet = Some(Path::new("missions/keys/fleet.key").to_owned());
    assert_eq!(mission.signing.key_files, vec![fleet.clone(), Some("/etc/formation/v2.key".into()), fleet]);

    // A vehicle's own key alone signs only its link.
    let own = load_text(&edit("id = 3\n", "id = 3\nsigning_key_file = \"v3.key\"\n")).unwrap();
    assert_eq!(own.signing.key_files, vec![None, None, Some("missions/v3.key".into())]);
}

#[test]
fn signing_refuses_keys_in_the_mission_and_require_without_a_key() {
    let message = error_of(&(PAPER.to_owned() + "\n[signing]\nrequire = true\n"));
    assert!(message.contains("signing.require") && message.contains("vehicles[0] has none"), "{message}");
    let message = error_of(
        &edit("id = 3\n", "id = 3\nsigning_key_file = \"v3.key\"\n")
            .replace("[safety]", "[signing]\nrequire = true\n\n[safety]"),
    );
    assert!(message.contains("vehicles[0] has none"), "{message}");
    let message = error_of(&(PAPER.to_owned() + "\n[signing]\nkey_file = \" \"\n"));
    assert!(message.contains("signing.key_file") && message.contains("formation keygen"), "{message}");
    // The key itself has no place in a mission.
    let message = error_of(&(PAPER.to_owned() + "\n[signing]\nkey = \"00112233\"\n"));
    assert!(message.contains("unknown field `key`"), "{message}");
}

#[test]
fn addresses_are_parsed_not_resolved_and_ground_stations_are_udpout() {
    let id_1 = "id = 1\n";
    let mission = load_text(
        &edit(id_1, "id = 1\naddress = \"localhost:14580\"\nlisten = \"0.0.0.0:14540\"\n")
            .replace("[fly]\n", "[fly]\ngcs = [\"udpout:localhost:14550\", \"udpout:10.0.0.7:14551\"]\n"),
    )
    .unwrap();
    let localhost = |port| UdpAddress::Name { host: "localhost".to_owned(), port };
    assert_eq!(mission.links[0].address, Some(Endpoint::Udp(localhost(14580))));
    assert_eq!(mission.links[0].listen, Some(UdpAddress::Ip("0.0.0.0:14540".parse().unwrap())));
    assert_eq!(mission.links[1], VehicleLink::default());
    assert_eq!(mission.fly.gcs, vec![localhost(14550), UdpAddress::Ip("10.0.0.7:14551".parse().unwrap())]);

    // Loading asks no resolver: a name that does not resolve is the link's to refuse, when
    // `fly` binds (tests/cli.rs).
    let unresolved = load_text(&edit(id_1, "id = 1\naddress = \"no-such-host.invalid:14580\"\n")).unwrap();
    let name = UdpAddress::Name { host: "no-such-host.invalid".to_owned(), port: 14580 };
    assert_eq!(unresolved.links[0].address, Some(Endpoint::Udp(name)));
    // A serial device is a vehicle's address, bridged; its baud rate must be a standard one.
    let serial =
        Mission::parse(&edit(id_1, "id = 1\naddress = \"serial:/dev/ttyUSB0:921600\"\n"), Path::new("m.toml")).unwrap();
    let Some(Endpoint::Serial(device)) = &serial.links[0].address else { panic!("a serial vehicle") };
    assert_eq!((device.path.to_str(), device.baud), (Some("/dev/ttyUSB0"), 921_600));
    let baud = error_of(&edit(id_1, "id = 1\naddress = \"serial:/dev/ttyUSB0:12345\"\n"));
    assert!(baud.contains("vehicles[0].address") && baud.contains("baud rate \"12345\""), "{baud}");
    let listen = error_of(&edit(id_1, "id = 1\nlisten = \"serial:/dev/ttyUSB0:921600\"\n"));
    assert!(listen.contains("vehicles[0].listen") && listen.contains("only a vehicle's address"), "{listen}");
    let gcs = error_of(&PAPER.replacen("[fly]\n", "[fly]\ngcs = [\"localhost:14550\"]\n", 1));
    assert!(gcs.contains("fly.gcs[0]") && gcs.contains("udpout:HOST:PORT"), "{gcs}");
}

/// A fleet's telemetry rates: the paper's defaults (the autopilot's fallback rates, echoes at
/// 50 Hz), a rate or 0 (off) each, anything else refused naming the key.
#[test]
fn telemetry_rates_are_a_rate_from_0_to_1000_hz() {
    let paper = load_text(PAPER).unwrap();
    assert_eq!((paper.fly.fallback_telemetry_hz, paper.fly.echo_rate_hz), (None, 50.0));
    let set =
        load_text(&PAPER.replacen("[fly]\n", "[fly]\nfallback_telemetry_hz = 5.0\necho_rate_hz = 0\n", 1)).unwrap();
    assert_eq!((set.fly.fallback_telemetry_hz, set.fly.echo_rate_hz), (Some(5.0), 0.0));
    for (key, value) in
        [("fallback_telemetry_hz", "-1.0"), ("echo_rate_hz", "2000.0"), ("fallback_telemetry_hz", "nan")]
    {
        let error = error_of(&PAPER.replacen("[fly]\n", &format!("[fly]\n{key} = {value}\n"), 1));
        assert!(error.contains(&format!("fly.{key}")) && error.contains("from 0 (off) to 1000 Hz"), "{error}");
    }
}

#[test]
fn the_px4_pair_mission_flies_two_px4_vehicles_at_a_rate_px4_serves_and_lands() {
    use formation::mission::{AutopilotKind, OnComplete};
    let m = Mission::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/px4-pair.toml"))).unwrap();
    assert_eq!(m.vehicles.iter().map(|v| v.id).collect::<Vec<_>>(), vec![1, 2]);
    assert!((0..2).all(|i| m.autopilot(i) == AutopilotKind::Px4));
    // PX4's default estimator period, 10000 µs: ODOMETRY at 100 Hz at most.
    assert_eq!(m.guidance.rate_hz, 100.0);
    assert_eq!(m.fly.on_complete, OnComplete::Land);
    assert!(!m.px4.allow_rtl_on_offboard_loss);
    // Every value says where it comes from, on its line or in the comment just above it.
    let text = include_str!("../config/px4-pair.toml");
    let values = text.lines().filter(|l| l.contains(" = ") && !l.starts_with('#'));
    for line in values.filter(|l| !l.starts_with("name =") && !l.starts_with("description =")) {
        assert!(line.contains('#') || is_after_comment(text, line), "unmarked: {line}");
    }
    // The key is validated as a boolean and refused under an unknown name.
    let refused = edit("[fly]", "[px4]\nallow_rtl_on_offboard_loss = \"yes\"\n\n[fly]");
    assert!(error_of(&refused).contains("allow_rtl_on_offboard_loss"), "{}", error_of(&refused));
    let misspelt = edit("[fly]", "[px4]\nallow_rtl = true\n\n[fly]");
    assert!(error_of(&misspelt).contains("allow_rtl"), "{}", error_of(&misspelt));
    let allowed = load_text(&edit("[fly]", "[px4]\nallow_rtl_on_offboard_loss = true\n\n[fly]")).unwrap();
    assert!(allowed.px4.allow_rtl_on_offboard_loss);
}

#[test]
fn the_open_loop_drift_bound_defaults_to_0_3_m_and_is_a_positive_distance() {
    let paper = load_text(PAPER).unwrap();
    assert_eq!(paper.px4.max_open_loop_drift_m, 0.3);
    let set = load_text(&edit("[fly]", "[px4]\nmax_open_loop_drift_m = 1.5\n\n[fly]")).unwrap();
    assert_eq!(set.px4.max_open_loop_drift_m, 1.5);
    for bad in ["0.0", "-1.0", "nan", "inf", "101.0"] {
        let refused = edit("[fly]", &format!("[px4]\nmax_open_loop_drift_m = {bad}\n\n[fly]"));
        let error = error_of(&refused);
        assert!(error.contains("px4.max_open_loop_drift_m"), "{error}");
        assert!(error.contains("a distance from 0 (excluded) to 100 m"), "{error}");
    }
}

/// Whether the line just above `line` in `text` is a comment (a value explained above it).
fn is_after_comment(text: &str, line: &str) -> bool {
    let lines: Vec<&str> = text.lines().collect();
    lines.iter().position(|l| *l == line).is_some_and(|i| i > 0 && lines[i - 1].trim_start().starts_with('#'))
}
