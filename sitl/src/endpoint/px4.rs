//! The endpoint's part of the `px4` firmware ([`crate::px4`]): SET_ATTITUDE_TARGET read as stock
//! PX4 reads it, and what the vehicle flies, chosen by the latest setpoint message.

use mavlink::dialects::common::SET_ATTITUDE_TARGET_DATA;

use super::Endpoint;
use crate::attitude::quaternion_from_mrp;
use crate::autopilot::{AttitudeSetpoint, Control};
use crate::codec::{self, SetpointError};
use crate::plant::yaw_of;
use crate::px4::setpoint::px4_attitude_setpoint;
use crate::px4::{Firmware, Px4Control};

impl Endpoint {
    /// A received SET_ATTITUDE_TARGET, validated as the firmware takes it (the `px4` firmware
    /// also keeps its body thrust).
    pub(super) fn attitude_setpoint(
        &mut self,
        data: &SET_ATTITUDE_TARGET_DATA,
    ) -> Result<AttitudeSetpoint, SetpointError> {
        match self.config.autopilot.firmware {
            Firmware::Formation => codec::attitude_setpoint(data),
            Firmware::Px4 => {
                let setpoint = px4_attitude_setpoint(data)?;
                self.px4_attitude = Some(setpoint);
                Ok(setpoint.setpoint)
            }
        }
    }

    /// What a `px4` vehicle flies under the autopilot's `control` (idle, its own hold, or a
    /// live Offboard stream): in the stream, the latest message's controller.
    pub fn px4_control(&self, control: &Control) -> Px4Control {
        match *control {
            Control::Idle => Px4Control::Idle,
            Control::Hold(reference) => Px4Control::Hold(reference),
            Control::Pd { position_m, mrp } => match self.px4_attitude {
                Some(attitude) if self.autopilot.latest_is_attitude() => {
                    Px4Control::Attitude { attitude: attitude.attitude, thrust_frd: attitude.thrust_frd }
                }
                // A position stream's level attitude carries the yaw it flies.
                _ => Px4Control::Position { position_m, yaw_rad: yaw_of(&quaternion_from_mrp(&mrp)) },
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::common::{
        MavFrame, MavMessage, MavParamType, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA, TIMESYNC_DATA,
    };
    use nalgebra::{UnitQuaternion, Vector3};

    use super::super::testing::{at_rest, decoded, deliver, endpoint, px4_endpoint, texts};
    use super::super::{Endpoint, VehicleView};
    use crate::airframe::ROTOR_COUNT;
    use crate::parameters::encode_id;
    use crate::plant::RigidBodyState;
    use crate::telemetry::{IntervalRequest, Stream, TelemetryConfig};

    fn quiet() -> TelemetryConfig {
        TelemetryConfig::default().with_state_rate_hz(0.0)
    }

    /// ODOMETRY asked at 1 kHz, 40 ms of 1 ms steps of a vehicle yawed 90° flying north at 1
    /// m/s: the samples' `time_usec` and the messages.
    fn odometry_samples(ep: &mut Endpoint) -> Vec<mavlink::dialects::common::ODOMETRY_DATA> {
        ep.schedule.set_interval(Stream::Odometry, IntervalRequest::Every(1_000), 0);
        let failed = [false; ROTOR_COUNT];
        let mut out = Vec::new();
        for step in 0..=40u64 {
            let yawed = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
            let body = RigidBodyState {
                velocity_mps: Vector3::new(0.0, 1.0, 0.0),
                ..RigidBodyState::at_rest(Vector3::new(0.0, step as f64, 5.0), yawed)
            };
            let view = VehicleView { time_us: step * 1_000, body: &body, landed: false, rotor_failed: &failed };
            ep.telemetry(&view, &mut out);
        }
        decoded(&out)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::ODOMETRY(o) => Some(o),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn px4_sends_each_ekf_update_once_in_ned() {
        let mut ep = px4_endpoint(quiet(), at_rest(Vector3::zeros()));
        let samples = odometry_samples(&mut ep);
        let stamps: Vec<_> = samples.iter().map(|o| o.time_usec).collect();
        assert_eq!(stamps, [0, 10_000, 20_000, 30_000, 40_000], "EKF2_PREDICT_US 10 000 µs: 100 Hz");
        let o = &samples[1];
        // The state of the update's step (ENU y = 10 m is NED x), velocity NED: north 1 m/s.
        assert_eq!((o.frame_id, o.child_frame_id), (MavFrame::MAV_FRAME_LOCAL_NED, MavFrame::MAV_FRAME_LOCAL_NED));
        assert_eq!((o.x, o.vx, o.vy, o.vz), (10.0, 1.0, 0.0, -0.0));
        // A boot-time EKF2_PREDICT_US of 4000 µs: 250 Hz.
        let mut ep = px4_endpoint(quiet(), at_rest(Vector3::zeros()));
        ep.set_startup_param("EKF2_PREDICT_US", "4000").unwrap();
        let stamps: Vec<_> = odometry_samples(&mut ep).iter().map(|o| o.time_usec).collect();
        assert_eq!(stamps, (0..=10).map(|k| k * 4_000).collect::<Vec<_>>());
        // This project's firmware: every step, velocity in body FRD (yawed 90° left, north is
        // body right).
        let mut ep = endpoint(quiet(), at_rest(Vector3::zeros()));
        let samples = odometry_samples(&mut ep);
        assert_eq!(samples.len(), 41);
        assert_eq!(samples[0].child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
        assert!((samples[0].vy - 1.0).abs() < 1e-6 && samples[0].vx.abs() < 1e-6, "{:?}", samples[0]);
    }

    fn timesync_targets(ep: &mut Endpoint) -> Vec<(u8, u8, i64)> {
        let mut out = Vec::new();
        for k in 1..=8 {
            let request = MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: k, target_system: 1, target_component: 1 });
            deliver(ep, 1_000, &at_rest(Vector3::zeros()), &request, &mut out);
        }
        decoded(&out)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::TIMESYNC(t) => Some((t.target_system, t.target_component, t.ts1)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn px4_leaves_a_timesync_answers_target_bytes_arbitrary() {
        let px4 = timesync_targets(&mut px4_endpoint(quiet(), at_rest(Vector3::zeros())));
        assert_eq!(px4.iter().map(|t| t.2).collect::<Vec<_>>(), (1..=8).collect::<Vec<_>>(), "ts1 mirrored");
        assert!(px4.iter().filter(|t| (t.0, t.1) == (245, 191)).count() < 2, "{px4:?}");
        assert!(px4.windows(2).any(|w| (w[0].0, w[0].1) != (w[1].0, w[1].1)), "{px4:?}");
        // Seeded: the same bytes every run.
        assert_eq!(px4, timesync_targets(&mut px4_endpoint(quiet(), at_rest(Vector3::zeros()))));
        let ours = timesync_targets(&mut endpoint(quiet(), at_rest(Vector3::zeros())));
        assert!(ours.iter().all(|t| (t.0, t.1) == (245, 191)));
    }

    #[test]
    fn px4_answers_an_unknown_parameter_without_param_error() {
        let mut ep = px4_endpoint(quiet(), at_rest(Vector3::zeros()));
        let mut out = Vec::new();
        let read = |id: &str, param_index| {
            MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index,
                target_system: 1,
                target_component: 1,
                param_id: encode_id(id).into(),
            })
        };
        let set = |id: &str, param_value, param_type| {
            MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value,
                target_system: 1,
                target_component: 1,
                param_id: encode_id(id).into(),
                param_type,
            })
        };
        let body = at_rest(Vector3::zeros());
        for message in [
            read("FMT_PROTO", -1),
            read("", 500),
            set("FMT_PROTO", 1.0, MavParamType::MAV_PARAM_TYPE_REAL32),
            set("COM_OBL_RC_ACT", 5.0, MavParamType::MAV_PARAM_TYPE_REAL32),
        ] {
            deliver(&mut ep, 0, &body, &message, &mut out);
        }
        let answers = decoded(&out);
        assert!(answers.iter().all(|m| matches!(m, MavMessage::STATUSTEXT(_))), "{answers:?}");
        assert_eq!(
            texts(&out),
            [
                "[pm] unknown param ID: 500",
                "[pm] unknown param: FMT_PROTO",
                "[pm] param types mismatch param: COM_OBL_RC_ACT"
            ]
        );
        out.clear();
        deliver(
            &mut ep,
            0,
            &body,
            &set("COM_OBL_RC_ACT", f32::from_bits(5), MavParamType::MAV_PARAM_TYPE_INT32),
            &mut out,
        );
        let value = decoded(&out).into_iter().find_map(|m| match m {
            MavMessage::PARAM_VALUE(v) => Some(v.param_value.to_bits()),
            _ => None,
        });
        assert_eq!(value, Some(5));
        assert_eq!(ep.autopilot().config().offboard_loss_action, crate::autopilot::OffboardLossAction::Hold);
    }
}
