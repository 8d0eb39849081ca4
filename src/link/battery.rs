//! What a vehicle says of its battery: SYS_STATUS (`voltage_battery`, `battery_remaining`) and
//! BATTERY_STATUS (`voltages[]`, `voltages_ext[]`, `battery_remaining`) read into plain values,
//! each `None` where the message marks it unknown or it is out of its physical range, and the
//! two combined into one [`BatteryReading`] per vehicle. Pure: no sockets, no clocks; nothing
//! here can panic on network data.
//!
//! The rules are common.xml's (the mavlink crate's `message_definitions/v1.0/common.xml`,
//! messages SYS_STATUS and BATTERY_STATUS): `UINT16_MAX` is an unknown voltage and -1 an
//! unknown remaining charge; BATTERY_STATUS's unused cells are `UINT16_MAX` in `voltages` and 0
//! in `voltages_ext`, and a battery that does not measure its cells puts the pack's voltage in
//! cell 0 (split over cells 0, 1, ... in steps of `UINT16_MAX - 1` mV above 65.534 V).

use std::time::Instant;

use mavlink::dialects::common::{BATTERY_STATUS_DATA, SYS_STATUS_DATA};

/// The highest voltage one cell can show, mV (a LiHV cell charges to 4.35 V): a lone
/// BATTERY_STATUS "cell" above it is the pack's voltage, by common.xml's rule for batteries
/// that do not measure their cells.
const MAX_CELL_MV: u16 = 5000;

/// `UINT16_MAX - 1`: a BATTERY_STATUS cell 0 of this value carries the first part of a pack
/// voltage above 65.534 V, the next cells the rest.
const SPLIT_VOLTAGE_MV: u16 = u16::MAX - 1;

/// One message's account of the vehicle's battery.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BatteryReport {
    /// The pack's voltage, V; `None`: unknown (`UINT16_MAX`, 0, or no cells reported).
    pub voltage_v: Option<f64>,
    /// Remaining charge, percent from 0 to 100; `None`: unknown (-1) or out of range.
    pub remaining_percent: Option<f64>,
    /// The lowest cell's voltage, V; BATTERY_STATUS with its cells measured only.
    pub cell_voltage_v: Option<f64>,
}

impl BatteryReport {
    /// True when the message said nothing usable.
    pub fn is_empty(&self) -> bool {
        self.voltage_v.is_none() && self.remaining_percent.is_none() && self.cell_voltage_v.is_none()
    }
}

/// `battery_remaining` in percent, when it is one (0 to 100).
fn remaining_percent(remaining: i8) -> Option<f64> {
    (0..=100).contains(&remaining).then(|| f64::from(remaining))
}

/// SYS_STATUS's battery: the pack's voltage and the remaining charge.
pub fn sys_status(s: &SYS_STATUS_DATA) -> BatteryReport {
    let voltage_v =
        (s.voltage_battery != u16::MAX && s.voltage_battery > 0).then(|| f64::from(s.voltage_battery) * 1e-3);
    BatteryReport { voltage_v, remaining_percent: remaining_percent(s.battery_remaining), cell_voltage_v: None }
}

/// BATTERY_STATUS's battery: the pack's voltage (the cells' sum, or the pack's own in cell 0),
/// the lowest cell, and the remaining charge. Cells that contradict each other (a value above
/// [`MAX_CELL_MV`] among several) leave both voltages unknown.
pub fn battery_status(b: &BATTERY_STATUS_DATA) -> BatteryReport {
    let cells: Vec<u16> = b
        .voltages
        .iter()
        .copied()
        .filter(|&mv| mv != u16::MAX)
        .chain(b.voltages_ext.iter().copied().filter(|&mv| mv != 0))
        .collect();
    let sum_v = cells.iter().map(|&mv| f64::from(mv)).sum::<f64>() * 1e-3;
    let (voltage_v, cell_voltage_v) = match cells.as_slice() {
        [] => (None, None),
        [first, ..] if *first == SPLIT_VOLTAGE_MV => (Some(sum_v), None),
        [pack] if *pack > MAX_CELL_MV => (Some(sum_v), None),
        _ if cells.iter().all(|&mv| mv > 0 && mv <= MAX_CELL_MV) => {
            (Some(sum_v), cells.iter().min().map(|&mv| f64::from(mv) * 1e-3))
        }
        _ => (None, None),
    };
    BatteryReport { voltage_v, remaining_percent: remaining_percent(b.battery_remaining), cell_voltage_v }
}

/// What the companion knows of one vehicle's battery (`VehicleLink::battery`): the newest
/// known value of each quantity over SYS_STATUS and BATTERY_STATUS.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryReading {
    /// The pack's voltage under load, V.
    pub voltage_v: Option<f64>,
    /// Remaining charge, percent from 0 to 100.
    pub remaining_percent: Option<f64>,
    /// The lowest cell's voltage under load, V (only a vehicle that reports its cells in
    /// BATTERY_STATUS gives it; PX4 sends BATTERY_STATUS at 0.5 Hz, SYS_STATUS at 5 Hz).
    pub cell_voltage_v: Option<f64>,
    /// When the newest of the messages it comes from arrived (companion's monotonic clock).
    pub at: Instant,
}

/// The two messages' newest reports (each with when it arrived) combined: each quantity from
/// the newer report that knows it; `None` when neither knows anything.
pub(crate) fn reading(
    sys_status: Option<(&BatteryReport, Instant)>,
    battery_status: Option<(&BatteryReport, Instant)>,
) -> Option<BatteryReading> {
    let mut reports: Vec<(&BatteryReport, Instant)> =
        [sys_status, battery_status].into_iter().flatten().filter(|(r, _)| !r.is_empty()).collect();
    reports.sort_by_key(|(_, at)| std::cmp::Reverse(*at));
    let newest = |field: fn(&BatteryReport) -> Option<f64>| reports.iter().find_map(|(r, _)| field(r));
    Some(BatteryReading {
        voltage_v: newest(|r| r.voltage_v),
        remaining_percent: newest(|r| r.remaining_percent),
        cell_voltage_v: newest(|r| r.cell_voltage_v),
        at: reports.first()?.1,
    })
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    fn battery_status_of(voltages: [u16; 10], voltages_ext: [u16; 4], remaining: i8) -> BATTERY_STATUS_DATA {
        BATTERY_STATUS_DATA { voltages, voltages_ext, battery_remaining: remaining, ..Default::default() }
    }

    #[test]
    fn sys_status_gives_the_pack_voltage_and_the_charge_and_unknowns_as_none() {
        let status = SYS_STATUS_DATA { voltage_battery: 15_912, battery_remaining: 42, ..Default::default() };
        assert_eq!(
            sys_status(&status),
            BatteryReport { voltage_v: Some(15.912), remaining_percent: Some(42.0), cell_voltage_v: None }
        );
        let unknown = SYS_STATUS_DATA { voltage_battery: u16::MAX, battery_remaining: -1, ..Default::default() };
        assert!(sys_status(&unknown).is_empty());
        let nonsense = SYS_STATUS_DATA { voltage_battery: 0, battery_remaining: 101, ..Default::default() };
        assert!(sys_status(&nonsense).is_empty());
        assert_eq!(sys_status(&SYS_STATUS_DATA { battery_remaining: -100, ..status }).remaining_percent, None);
    }

    #[test]
    fn battery_status_gives_the_lowest_cell_and_the_sum_of_the_cells() {
        let mut voltages = [u16::MAX; 10];
        voltages[..4].copy_from_slice(&[3_812, 3_790, 3_805, 3_799]);
        let report = battery_status(&battery_status_of(voltages, [0; 4], 37));
        assert_eq!(report.cell_voltage_v, Some(3.79));
        assert!((report.voltage_v.unwrap() - 15.206).abs() < 1e-9, "{report:?}");
        assert_eq!(report.remaining_percent, Some(37.0));
        // Fourteen cells: ten in `voltages`, four in the extension.
        let fourteen = battery_status(&battery_status_of([4_000; 10], [4_000, 4_000, 4_000, 3_500], 80));
        assert_eq!(fourteen.cell_voltage_v, Some(3.5));
        assert!((fourteen.voltage_v.unwrap() - 55.5).abs() < 1e-9);
    }

    #[test]
    fn a_pack_voltage_in_cell_0_is_no_cell_and_contradictory_cells_are_nothing() {
        let mut voltages = [u16::MAX; 10];
        voltages[0] = 22_200;
        let pack = battery_status(&battery_status_of(voltages, [0; 4], -1));
        assert_eq!(pack, BatteryReport { voltage_v: Some(22.2), remaining_percent: None, cell_voltage_v: None });
        // 70 V in two parts: 65.534 V and 4.466 V.
        voltages[0] = SPLIT_VOLTAGE_MV;
        voltages[1] = 4_466;
        let split = battery_status(&battery_status_of(voltages, [0; 4], 50));
        assert_eq!((split.voltage_v, split.cell_voltage_v), (Some(70.0), None));
        // A 22 V "cell" beside 3.8 V cells; a 0 mV cell in `voltages`.
        voltages[..3].copy_from_slice(&[3_800, 22_000, 3_800]);
        assert_eq!(battery_status(&battery_status_of(voltages, [0; 4], 50)).voltage_v, None);
        voltages[..3].copy_from_slice(&[3_800, 0, 3_800]);
        let zero = battery_status(&battery_status_of(voltages, [0; 4], 50));
        assert_eq!((zero.voltage_v, zero.cell_voltage_v, zero.remaining_percent), (None, None, Some(50.0)));
        assert!(battery_status(&battery_status_of([u16::MAX; 10], [0; 4], -1)).is_empty());
    }

    #[test]
    fn the_reading_takes_each_quantity_from_the_newer_report_that_knows_it() {
        let t0 = Instant::now();
        let at = |ms: u64, value: BatteryReport| (value, t0 + Duration::from_millis(ms));
        let sys = at(200, BatteryReport { voltage_v: Some(15.1), remaining_percent: Some(41.0), cell_voltage_v: None });
        let bat =
            at(100, BatteryReport { voltage_v: Some(15.3), remaining_percent: Some(42.0), cell_voltage_v: Some(3.8) });
        let both = reading(Some((&sys.0, sys.1)), Some((&bat.0, bat.1))).unwrap();
        assert_eq!((both.voltage_v, both.remaining_percent, both.cell_voltage_v), (Some(15.1), Some(41.0), Some(3.8)));
        assert_eq!(both.at, t0 + Duration::from_millis(200));
        let unknown = at(300, BatteryReport::default());
        let with_unknown = reading(Some((&unknown.0, unknown.1)), Some((&bat.0, bat.1))).unwrap();
        assert_eq!((with_unknown.voltage_v, with_unknown.at), (Some(15.3), t0 + Duration::from_millis(100)));
        assert_eq!(reading(Some((&unknown.0, unknown.1)), None), None);
        assert_eq!(reading(None, None), None);
    }

    /// SYS_STATUS and BATTERY_STATUS frames, encoded by the mavlink crate, through a link's
    /// receive path over UDP: the reading follows the newest of each, another battery's and
    /// another component's reports are ignored, and nothing is counted as rejected.
    #[tokio::test(flavor = "current_thread")]
    async fn a_link_reads_its_vehicles_battery_from_both_messages() {
        use std::sync::Arc;

        use mavlink::dialects::common::MavMessage;

        use crate::link::codec::{self, Identity};
        use crate::link::{CompanionClock, LinkConfig, TelemetrySignal, VehicleLink, DATAGRAM_MAX};

        let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let companion = Identity { system_id: 245, component_id: 191 };
        let config = LinkConfig::new(1, companion, Some(vehicle.local_addr().unwrap()));
        let link =
            VehicleLink::start(socket, config, CompanionClock::start(), None, Arc::new(TelemetrySignal::default()))
                .unwrap();
        let mut buffer = vec![0u8; DATAGRAM_MAX];
        let mut sequence = 0u8;
        let mut send = |component_id: u8, message: MavMessage| {
            let mut bytes = Vec::new();
            codec::encode_into(&mut bytes, Identity { system_id: 1, component_id }, sequence, &message);
            sequence = sequence.wrapping_add(1);
            vehicle.send_to(&bytes, link.local_address()).unwrap();
            let deadline = Instant::now() + Duration::from_secs(2);
            while link.poll_receive(&mut buffer) == 0 {
                assert!(Instant::now() < deadline, "no datagram reached the link");
                std::thread::yield_now();
            }
        };
        assert_eq!(link.battery(), None);
        let status = SYS_STATUS_DATA { voltage_battery: 15_912, battery_remaining: 42, ..Default::default() };
        send(1, MavMessage::SYS_STATUS(status.clone()));
        let first = link.battery().expect("SYS_STATUS read");
        assert_eq!((first.voltage_v, first.remaining_percent, first.cell_voltage_v), (Some(15.912), Some(42.0), None));
        let mut voltages = [u16::MAX; 10];
        voltages[..4].copy_from_slice(&[3_812, 3_790, 3_805, 3_799]);
        send(1, MavMessage::BATTERY_STATUS(battery_status_of(voltages, [0; 4], 41)));
        let both = link.battery().unwrap();
        assert_eq!((both.remaining_percent, both.cell_voltage_v), (Some(41.0), Some(3.79)));
        assert!((both.voltage_v.unwrap() - 15.206).abs() < 1e-9 && both.at > first.at, "{both:?}");
        // A second battery's report, and a battery monitor's own component: neither is read.
        let other = BATTERY_STATUS_DATA { id: 1, ..battery_status_of([3_000; 10], [0; 4], 5) };
        send(1, MavMessage::BATTERY_STATUS(other));
        send(100, MavMessage::SYS_STATUS(SYS_STATUS_DATA { battery_remaining: 3, ..status.clone() }));
        assert_eq!(link.battery(), Some(both));
        // SYS_STATUS without a battery monitor: the cells' report still stands.
        send(1, MavMessage::SYS_STATUS(SYS_STATUS_DATA { voltage_battery: u16::MAX, battery_remaining: -1, ..status }));
        assert_eq!(link.battery(), Some(both));
        let counters = link.state().counters;
        assert_eq!((counters.frames_in, counters.rejected_telemetry, counters.undecodable_frames), (5, 0, 0));
    }
}
