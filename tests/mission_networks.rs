//! Missions with `[[networks]]`: config/networks.toml loads as two networks whose vehicles
//! share system ids, named `NAME/ID`; every way a network or a vehicle's `network` can be
//! wrong is refused with the key path and what is allowed; a mission without networks keeps
//! its names.

use std::path::Path;

use formation::mission::{Mission, MissionError};

const NETWORKS: &str = include_str!("../config/networks.toml");
const SHORT: &str = include_str!("../config/short.toml");
const TOUR: &str = include_str!("../config/tour.toml");

fn load_text(text: &str) -> Result<Mission, MissionError> {
    Mission::parse(text, Path::new("missions/broken.toml"))
}

/// `text` with one exact fragment replaced, failing if it is not there once.
fn edit(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "fragment {from:?} is not in the file exactly once");
    text.replacen(from, to, 1)
}

fn assert_refused(text: &str, fragments: &[&str]) {
    let message = load_text(text).expect_err("mission must be refused").to_string();
    assert!(message.contains("missions/broken.toml"), "no file name in {message:?}");
    for fragment in fragments {
        assert!(message.contains(fragment), "{fragment:?} not in {message:?}");
    }
}

/// The third vehicle's entry (`b/1`), which the mutations move between networks.
const B1: &str = "network = \"b\"\nid = 1\ninitial_position_m = [0.0, -1.5, 0.0]";

#[test]
fn two_networks_share_ids_and_name_their_vehicles() {
    let m = load_text(NETWORKS).unwrap();
    assert!(m.has_networks());
    assert_eq!(m.vehicle_names(), ["a/1", "a/2", "b/1", "b/2"]);
    let ids: Vec<u8> = m.vehicles.iter().map(|v| v.id).collect();
    assert_eq!(ids, [1, 2, 1, 2]);
    assert_eq!(m.network_groups(), vec![vec![0, 1], vec![2, 3]]);
    assert_eq!((m.index_in_network(1), m.index_in_network(2), m.index_in_network(3)), (1, 0, 1));
    // b names its own companion id; a takes fly.system_id's default, PROTOCOL.md's 245.
    assert_eq!((m.companion_system_id(0), m.companion_system_id(3)), (245, 246));
    assert_eq!(m.network_of(2).map(|n| (n.name.as_str(), n.port_base)), Some(("b", 14640)));
    assert_eq!(m.network_of(0).and_then(|n| n.listen.clone()), None);
}

#[test]
fn a_mission_without_networks_names_vehicles_by_id() {
    let m = load_text(SHORT).unwrap();
    assert!(!m.has_networks());
    assert_eq!(m.vehicle_names(), ["1", "2", "3"]);
    assert_eq!(m.network_groups(), vec![vec![0, 1, 2]]);
    assert_eq!(m.companion_system_id(2), 245);
    assert_eq!(m.index_in_network(2), 2);
}

#[test]
fn one_network_needs_no_vehicle_to_name_it() {
    let one = format!("{SHORT}\n[[networks]]\nname = \"north\"\nlisten = \"127.0.0.1\"\nport_base = 20000\n");
    let m = load_text(&one).unwrap();
    assert_eq!(m.vehicle_names(), ["north/1", "north/2", "north/3"]);
    assert_eq!(m.network_of(1).and_then(|n| n.listen.clone()).as_deref(), Some("127.0.0.1"));
}

#[test]
fn ids_are_unique_within_a_network_only() {
    // b/1 moved to a collides with a/1.
    let text = edit(NETWORKS, B1, &B1.replace("\"b\"", "\"a\""));
    assert_refused(&text, &["vehicles[2].id", "= 1", "unique in network \"a\"", "vehicles[0] has it"]);
    // The companion's id on b (246) is no id of b's vehicles, but may be one of a's.
    let text = edit(NETWORKS, B1, &B1.replace("id = 1", "id = 246"));
    assert_refused(&text, &["vehicles[2].id", "246", "the companion's on network \"b\""]);
    let text = edit(NETWORKS, "network = \"a\"\nid = 1\n", "network = \"a\"\nid = 246\n");
    assert_eq!(load_text(&text).unwrap().vehicle_name(0), "a/246");
}

#[test]
fn a_vehicles_network_must_exist_and_is_required_beside_two() {
    assert_refused(
        &edit(NETWORKS, B1, &B1.replace("\"b\"", "\"c\"")),
        &["vehicles[2].network", "\"c\"", "one of \"a\", \"b\""],
    );
    assert_refused(
        &edit(NETWORKS, B1, &B1.replace("network = \"b\"\n", "")),
        &["vehicles[2].network", "(missing)", "the mission has several"],
    );
    let named = edit(SHORT, "[[vehicles]]\nid = 1\n", "[[vehicles]]\nnetwork = \"a\"\nid = 1\n");
    assert_refused(&named, &["vehicles[0].network", "no [[networks]] entry"]);
}

#[test]
fn a_network_is_refused_by_its_key() {
    let cases = [
        ("name = \"b\"\n", "name = \"a\"\n", "networks[1].name", "networks[0] has it already"),
        ("name = \"b\"\n", "name = \"b c\"\n", "networks[1].name", "letters, digits"),
        ("port_base = 14640\n", "port_base = 0\n", "networks[1].port_base", "from 1 to 65535"),
        ("port_base = 14640\n", "port_base = 65535\n", "networks[1].port_base", "at most 65534"),
        (
            "port_base = 14640\n",
            "port_base = 14541\n",
            "networks[1].port_base",
            "apart from network \"a\"'s, ports 14540 to 14541",
        ),
        ("system_id = 246 ", "system_id = 0 ", "networks[1].system_id", "from 1 to 255"),
        ("port_base = 14640\n", "port_base = 14640\nlisten = \"a b\"\n", "networks[1].listen", "host name or an IP"),
        ("port_base = 14640\n", "port_base = 14640\nspeed = 1\n", "unknown field `speed`", "port_base"),
    ];
    for (from, to, key, allowed) in cases {
        assert_refused(&edit(NETWORKS, from, to), &[key, allowed]);
    }
    // The same ports on another listen address are apart.
    let apart = edit(NETWORKS, "port_base = 14640\n", "port_base = 14540\nlisten = \"127.0.0.2\"\n");
    assert!(load_text(&apart).is_ok());
}

#[test]
fn an_id_two_networks_share_is_ambiguous_in_faults_and_shapes() {
    let fault = format!("{NETWORKS}\n[[faults]]\nkind = \"link-down\"\nvehicle = 1\nfrom_s = 1.0\nto_s = 2.0\n");
    assert_refused(&fault, &["faults[0].vehicle", "a/1 and b/1 have it"]);
    let unique = edit(&fault, "network = \"b\"\nid = 2\n", "network = \"b\"\nid = 7\n")
        .replace("vehicle = 1\n", "vehicle = 7\n");
    assert_eq!(load_text(&unique).unwrap().faults.len(), 1);
    // The tour's vehicles on two networks, 3 and 4 renumbered 1 and 2 on the second.
    let tour = format!(
        "{TOUR}\n[[networks]]\nname = \"a\"\nport_base = 14540\n[[networks]]\nname = \"b\"\nport_base = 14640\n"
    );
    let tour = tour.replace("[[vehicles]]\nid = 1\n", "[[vehicles]]\nnetwork = \"a\"\nid = 1\n");
    let tour = tour.replace("[[vehicles]]\nid = 2\n", "[[vehicles]]\nnetwork = \"a\"\nid = 2\n");
    let tour = tour.replace("[[vehicles]]\nid = 3\n", "[[vehicles]]\nnetwork = \"b\"\nid = 1\n");
    let tour = tour.replace("[[vehicles]]\nid = 4\n", "[[vehicles]]\nnetwork = \"b\"\nid = 2\n");
    assert_refused(&tour, &["legs[2].shape[0].id", "a/1 and b/1 have it"]);
}

/// `check`'s closest approach names the pair by network: on config/networks.toml, whose
/// networks share ids 1 and 2, an id alone would name two vehicles at once.
#[test]
fn the_closest_approach_names_its_pair_by_network() {
    let mission = Mission::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/networks.toml")).unwrap();
    let report = formation::check::check(&mission, None).unwrap();
    let closest = report.closest.expect("a closest approach");
    let names = [closest.pair.0.to_string(), closest.pair.1.to_string()];
    assert!(names.iter().all(|n| n.starts_with("a/") || n.starts_with("b/")), "{names:?}");
    assert_ne!(names[0], names[1]);
}
