//! The innovation gate on a vehicle's telemetry: a state sample is taken only if it lies within
//! what the airframe can do since the last sample taken — its position within half the largest
//! acceleration times the interval squared of the constant-velocity prediction, its velocity
//! within the largest acceleration times the interval, its attitude within half the largest
//! angular acceleration times the interval squared of the constant-rate prediction — plus the
//! mission's tolerances for measurement noise. A sample beyond that did not come from the
//! vehicle (a forged or corrupted datagram) or the vehicle is not the model (a collision): it is
//! not used, and a vehicle whose samples keep failing has no fresh data and is lost by its
//! telemetry timeout. Pure.

use formation_physics::airframe::{Airframe, ROTOR_COUNT};
use formation_physics::plant::{RigidBodyState, GRAVITY_MPS2};
use nalgebra::{UnitQuaternion, Vector3};

/// The most an estimator reset may move a vehicle's reported position for the gate to take it
/// as one (beyond the gate's own allowance), m: an EKF re-aligning on its aiding, not a
/// relocation; a larger step with the counter raised is refused like any other.
pub(crate) const RESET_POSITION_M: f64 = 1.0;
/// ... its reported velocity, m/s (a heading reset turns the velocity with it).
pub(crate) const RESET_VELOCITY_MPS: f64 = 1.0;
/// ... its reported attitude, degrees.
pub(crate) const RESET_ATTITUDE_DEG: f64 = 30.0;
/// The most `reset_counter` may rise between two samples taken and still count as resets:
/// PX4's is the sum of EKF2's five reset counters (quaternion, NE and D velocity, NE and D
/// position), each raised at most once per filter update. A larger rise, or a fall (which
/// wraps to a rise above 250), is not a reset and re-baselines nothing.
pub(crate) const RESET_COUNTER_STEP: u8 = 5;

/// Past this interval (or a clock that went back: a reboot) the sample before says nothing
/// about this one: the next sample is taken and becomes the gate's reference.
const FORGET_AFTER_US: u64 = 1_000_000;

/// What the gate allows, fixed for a flight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GateLimits {
    /// Largest acceleration the vehicle can have, m/s²: all rotors at full thrust, the
    /// disturbance bound, and gravity (a free fall).
    pub(crate) acceleration_mps2: f64,
    /// Largest angular acceleration, rad/s²: the rotors' torque about any axis at full thrust
    /// difference, with the disturbance bound, over the smallest inertia.
    pub(crate) angular_acceleration_radps2: f64,
    /// Measurement noise allowed on the position, m (`safety.gate_position_m`).
    pub(crate) position_m: f64,
    /// ... on the velocity, m/s (`safety.gate_velocity_mps`).
    pub(crate) velocity_mps: f64,
    /// ... on the attitude, rad (`safety.gate_attitude_deg`).
    pub(crate) attitude_rad: f64,
}

impl GateLimits {
    /// The envelope of `airframe` under a disturbance of at most `force_bound_n` (ground) and
    /// `torque_bound_nm` (body), with the given tolerances.
    pub(crate) fn for_airframe(
        airframe: &Airframe,
        force_bound_n: &Vector3<f64>,
        torque_bound_nm: &Vector3<f64>,
        tolerances: (f64, f64, f64),
    ) -> GateLimits {
        let thrust_n = ROTOR_COUNT as f64 * airframe.rotor_max_thrust_n;
        let acceleration_mps2 = (thrust_n + force_bound_n.norm()) / airframe.mass_kg + GRAVITY_MPS2;
        // Each rotor's thrust acts at most an arm's length from the centre, and its drag
        // torque is `c_τ f`: a bound on the torque about any axis.
        let lever_m = airframe.arm_length_m + airframe.drag_torque_per_thrust_m;
        let torque_nm = thrust_n * lever_m + torque_bound_nm.norm();
        let smallest_inertia = airframe.inertia_kgm2.symmetric_eigenvalues().min().max(f64::MIN_POSITIVE);
        GateLimits {
            acceleration_mps2,
            angular_acceleration_radps2: torque_nm / smallest_inertia,
            position_m: tolerances.0,
            velocity_mps: tolerances.1,
            attitude_rad: tolerances.2,
        }
    }
}

/// Why a sample was not taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GateRejection {
    /// What was off: `position`, `velocity` or `attitude`.
    pub(crate) what: &'static str,
    /// By how much beyond the prediction (m, m/s or rad).
    pub(crate) innovation: f64,
    /// What the gate allowed over that interval.
    pub(crate) allowed: f64,
}

impl std::fmt::Display for GateRejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {:.4} from the prediction, allowed {:.4}", self.what, self.innovation, self.allowed)
    }
}

/// The step an estimator reset put into a vehicle's reported state, as the gate saw it: the
/// sample against the prediction from the last sample taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ResetJump {
    /// How many resets `reset_counter` rose by.
    pub(crate) resets: u8,
    /// Position less the predicted position, ground ENU, m.
    pub(crate) position_m: Vector3<f64>,
    /// Attitude's angle from the predicted attitude, rad.
    pub(crate) attitude_rad: f64,
}

impl std::fmt::Display for ResetJump {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = self.position_m;
        write!(
            f,
            "{} reset(s): position moved by ({:.3}, {:.3}, {:.3}) m ENU ({:.3} m), attitude turned by {:.2}°",
            self.resets,
            p.x,
            p.y,
            p.z,
            p.norm(),
            self.attitude_rad.to_degrees()
        )
    }
}

/// [`check`] for an ODOMETRY that carries the estimator's `reset_counter`, against the last
/// sample taken and its counter. A rise of 1 to [`RESET_COUNTER_STEP`] is an estimator reset:
/// the sample is taken if it lies within the gate widened by [`RESET_POSITION_M`],
/// [`RESET_VELOCITY_MPS`] and [`RESET_ATTITUDE_DEG`], and becomes the gate's new reference
/// (`Ok(Some(jump))`). Any other counter (the same, a fall, a larger rise) is gated as usual
/// (`Ok(None)` or the rejection); so is every sample without a reference to compare.
pub(crate) fn check_with_resets(
    limits: &GateLimits,
    last: Option<(u64, &RigidBodyState, u8)>,
    time_us: u64,
    sample: &RigidBodyState,
    reset_counter: u8,
) -> Result<Option<ResetJump>, GateRejection> {
    let reference = last.map(|(last_us, state, _)| (last_us, state));
    let resets = last.map_or(0, |(.., counter)| reset_counter.wrapping_sub(counter));
    if !(1..=RESET_COUNTER_STEP).contains(&resets) {
        return check(limits, reference, time_us, sample).map(|()| None);
    }
    let widened = GateLimits {
        position_m: limits.position_m + RESET_POSITION_M,
        velocity_mps: limits.velocity_mps + RESET_VELOCITY_MPS,
        attitude_rad: limits.attitude_rad + RESET_ATTITUDE_DEG.to_radians(),
        ..*limits
    };
    check(&widened, reference, time_us, sample)?;
    let Some((last_us, last, _)) = last else {
        return Ok(None);
    };
    let dt = time_us.saturating_sub(last_us) as f64 * 1e-6;
    let predicted = last.attitude * UnitQuaternion::from_scaled_axis(last.angular_velocity_radps * dt);
    Ok(Some(ResetJump {
        resets,
        position_m: sample.position_m - (last.position_m + last.velocity_mps * dt),
        attitude_rad: predicted.angle_to(&sample.attitude),
    }))
}

/// The interval from the last sample taken to `time_us`, s, when that sample says something
/// about this one.
fn interval_s(last_us: u64, time_us: u64) -> Option<f64> {
    (time_us > last_us && time_us - last_us <= FORGET_AFTER_US).then(|| (time_us - last_us) as f64 * 1e-6)
}

/// Checks `sample` (at `time_us`) against the last sample taken (`last`, at `last_us`).
pub(crate) fn check(
    limits: &GateLimits,
    last: Option<(u64, &RigidBodyState)>,
    time_us: u64,
    sample: &RigidBodyState,
) -> Result<(), GateRejection> {
    check_translation(limits, last, time_us, &sample.position_m, &sample.velocity_mps)?;
    check_rotation(limits, last, time_us, &sample.attitude)
}

/// The position and velocity part of [`check`] (LOCAL_POSITION_NED).
pub(crate) fn check_translation(
    limits: &GateLimits,
    last: Option<(u64, &RigidBodyState)>,
    time_us: u64,
    position_m: &Vector3<f64>,
    velocity_mps: &Vector3<f64>,
) -> Result<(), GateRejection> {
    let Some((last, dt)) = last.and_then(|(last_us, last)| Some((last, interval_s(last_us, time_us)?))) else {
        return Ok(());
    };
    let position = (position_m - (last.position_m + last.velocity_mps * dt)).norm();
    let allowed = 0.5 * limits.acceleration_mps2 * dt * dt + limits.position_m;
    if position.is_nan() || position > allowed {
        return Err(GateRejection { what: "position (m)", innovation: position, allowed });
    }
    let velocity = (velocity_mps - last.velocity_mps).norm();
    let allowed = limits.acceleration_mps2 * dt + limits.velocity_mps;
    if velocity.is_nan() || velocity > allowed {
        return Err(GateRejection { what: "velocity (m/s)", innovation: velocity, allowed });
    }
    Ok(())
}

/// The attitude part of [`check`] (ATTITUDE_QUATERNION).
pub(crate) fn check_rotation(
    limits: &GateLimits,
    last: Option<(u64, &RigidBodyState)>,
    time_us: u64,
    attitude: &UnitQuaternion<f64>,
) -> Result<(), GateRejection> {
    let Some((last, dt)) = last.and_then(|(last_us, last)| Some((last, interval_s(last_us, time_us)?))) else {
        return Ok(());
    };
    let predicted = last.attitude * UnitQuaternion::from_scaled_axis(last.angular_velocity_radps * dt);
    let angle = predicted.angle_to(attitude);
    let allowed = 0.5 * limits.angular_acceleration_radps2 * dt * dt + limits.attitude_rad;
    if angle.is_nan() || angle > allowed {
        return Err(GateRejection { what: "attitude (rad)", innovation: angle, allowed });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> GateLimits {
        GateLimits::for_airframe(
            &Airframe::reference(),
            &Vector3::new(0.6, 0.5, 0.4),
            &Vector3::new(0.1, 0.08, 0.05),
            (0.05, 0.5, 5f64.to_radians()),
        )
    }

    #[test]
    fn the_envelope_is_the_airframes() {
        let l = limits();
        // Six rotors of 6 N on 1 kg, the disturbance's 0.88 N, gravity.
        let expected = 36.0 + 0.77f64.sqrt() + GRAVITY_MPS2;
        assert!((l.acceleration_mps2 - expected).abs() < 1e-9, "{}", l.acceleration_mps2);
        assert!(l.angular_acceleration_radps2 > 1000.0 && l.angular_acceleration_radps2 < 2000.0);
    }

    #[test]
    fn a_jump_of_two_metres_is_refused_a_flight_at_2_mps_is_not() {
        let l = limits();
        let mut last = RigidBodyState::at_rest(Vector3::new(1.0, 2.0, 5.0), UnitQuaternion::identity());
        last.velocity_mps = Vector3::new(2.0, 0.0, 0.0);
        // 10 ms later, 2 cm on, a little slower: what the vehicle does.
        let mut next = last;
        next.position_m.x += 0.02;
        next.velocity_mps.x = 1.9;
        assert_eq!(check(&l, Some((1_000_000, &last)), 1_010_000, &next), Ok(()));
        // 2 m off: refused, by the position.
        let mut forged = next;
        forged.position_m.y += 2.0;
        let rejection = check(&l, Some((1_000_000, &last)), 1_010_000, &forged).unwrap_err();
        assert_eq!(rejection.what, "position (m)");
        assert!(rejection.innovation > 1.99 && rejection.allowed < 0.06, "{rejection}");
        // A turned attitude, at rest: refused by the attitude.
        let mut turned = next;
        turned.attitude = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5);
        assert_eq!(check(&l, Some((1_000_000, &last)), 1_010_000, &turned).unwrap_err().what, "attitude (rad)");
        // After a second without telemetry, or a reboot, anything is taken.
        assert_eq!(check(&l, Some((1_000_000, &last)), 2_500_000, &forged), Ok(()));
        assert_eq!(check(&l, Some((1_000_000, &last)), 5_000, &forged), Ok(()));
        // NaN is never within a gate.
        let mut nan = next;
        nan.position_m.z = f64::NAN;
        assert!(check(&l, Some((1_000_000, &last)), 1_010_000, &nan).is_err());
    }

    #[test]
    fn a_raised_reset_counter_re_baselines_the_gate_within_its_bound_and_nothing_else_does() {
        let l = limits();
        let mut last = RigidBodyState::at_rest(Vector3::new(1.0, 2.0, 5.0), UnitQuaternion::identity());
        last.velocity_mps = Vector3::new(1.0, 0.0, 0.0);
        // 10 ms later the estimate has jumped 0.5 m east and turned 10° about up: the scripted
        // reset of the acceptance flight (the velocity turns with the heading).
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 10f64.to_radians());
        let mut reset = last;
        reset.position_m += Vector3::new(0.01 + 0.5, 0.0, 0.0);
        reset.velocity_mps = turn * last.velocity_mps;
        reset.attitude = turn;
        let at = |counter: u8| Some((1_000_000, &last, counter));
        // The counter rose by one: taken, and the jump is what the estimate did.
        let jump = check_with_resets(&l, at(7), 1_010_000, &reset, 8).unwrap().expect("a reset");
        assert_eq!(jump.resets, 1);
        assert!((jump.position_m - Vector3::new(0.5, 0.0, 0.0)).norm() < 1e-9, "{jump}");
        assert!((jump.attitude_rad.to_degrees() - 10.0).abs() < 1e-9, "{jump}");
        // A wrap from 255 to 1 is a rise of two (EKF2's counters sum into a u8).
        assert_eq!(check_with_resets(&l, at(255), 1_010_000, &reset, 1).unwrap().map(|j| j.resets), Some(2));
        // The same jump with the counter unchanged, fallen, or risen past five: refused.
        for counter in [7, 6, 0, 13] {
            let rejection = check_with_resets(&l, at(7), 1_010_000, &reset, counter).unwrap_err();
            assert_eq!(rejection.what, "position (m)", "counter {counter}");
        }
        // A rise with a jump beyond the bound (1.2 m, or 50°): refused as well.
        let mut far = reset;
        far.position_m.x += 0.7;
        assert!(check_with_resets(&l, at(7), 1_010_000, &far, 8).unwrap_err().innovation > 1.2 - 1e-9);
        let mut turned = reset;
        turned.attitude = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 50f64.to_radians());
        assert_eq!(check_with_resets(&l, at(7), 1_010_000, &turned, 8).unwrap_err().what, "attitude (rad)");
        // Without a jump a steady counter is an ordinary sample; without a reference, anything is.
        let mut next = last;
        next.position_m.x += 0.01;
        assert_eq!(check_with_resets(&l, at(7), 1_010_000, &next, 7), Ok(None));
        assert_eq!(check_with_resets(&l, None, 1_010_000, &far, 8), Ok(None));
    }
}
