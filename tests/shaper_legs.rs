//! The legs' shaper (MATH.md section 4.1): the rigid and linear legs' derivatives against
//! central differences, config/tour.toml's rigid turn holding every pair distance where the
//! linear rule closes the line by cos 45°, continuity and rest at every leg boundary, every
//! leg's final pose, the one-leg mission bit for bit the paper's eqs. 36–41, which leg holds
//! a boundary instant, and the two rules alike where the formation does not turn.

use std::path::Path;

use formation::mission::Mission;
use formation::shaper::{
    closest_approach_within, expected_starts, formation_references, plan_references, unit_s_curve, FormationSlot,
    FormationSpec, LegSpec, Reference, ShapeChange, StartPose, VehicleReference,
};
use formation_sitl::attitude::quaternion_from_euler123;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Central-difference step, s: truncation `h² |f'''| / 6` ≈ 1e-9 of the leg's figures, rounding
/// `ε |f| / h` ≈ 1e-11 m/s for positions of tens of metres.
const H: f64 = 1e-4;

/// Relative tolerance of a derivative against its central difference.
const RELATIVE: f64 = 1e-6;

/// Absolute floor of that tolerance, in the derivative's units: where a derivative is exactly
/// zero (a linear leg's acceleration in every cruise phase) the difference's rounding remains.
const FLOOR: f64 = 1e-9;

fn config(name: &str) -> Mission {
    Mission::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join(name)).unwrap()
}

fn euler_deg(phi: f64, theta: f64, psi: f64) -> UnitQuaternion<f64> {
    quaternion_from_euler123(phi.to_radians(), theta.to_radians(), psi.to_radians())
}

fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(x, y, z)
}

/// The rotation angle between two attitudes, rad: `2 |Im(a⁻¹ ⊗ b)|`, exact near zero (where
/// `2 acos w` resolves nothing below 1e-8).
fn attitude_gap(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    2.0 * (a.inverse() * b).imag().norm()
}

fn slot(offset_m: Vector3<f64>, attitude: UnitQuaternion<f64>) -> FormationSlot {
    FormationSlot { offset_m, attitude_in_formation: attitude }
}

/// Three vehicles, none level, none where a formation's slot would put it.
fn starts() -> Vec<StartPose> {
    vec![
        StartPose { position_m: v(0.0, 0.0, 0.0), attitude: euler_deg(5.0, -3.0, 10.0) },
        StartPose { position_m: v(2.0, 0.5, 0.0), attitude: UnitQuaternion::identity() },
        StartPose { position_m: v(-1.0, 2.0, 0.3), attitude: euler_deg(-8.0, 4.0, -20.0) },
    ]
}

fn leg(
    position: Vector3<f64>,
    attitude: UnitQuaternion<f64>,
    (t1_s, t2_s, t3_s): (f64, f64, f64),
    shape: Vec<FormationSlot>,
    shape_change: ShapeChange,
) -> LegSpec {
    let formation = FormationSpec { final_position_m: position, final_attitude: attitude, t1_s, t2_s, t3_s };
    LegSpec { formation, shape, shape_change, start_s: 0.0, hold_s: 0.0 }
}

/// Three legs with three different times each: into a tilted triangle (`first`), then a rigid
/// leg whose formation turns about all three axes while the triangle changes its size and every
/// vehicle its attitude in it, then a linear leg from that leg's end to a third shape, started
/// 2 s after the earliest it could.
fn three_legs(first: ShapeChange) -> Vec<LegSpec> {
    let mut legs = vec![
        leg(
            v(1.0, 2.0, 4.0),
            euler_deg(10.0, -5.0, 30.0),
            (6.0, 4.2, 7.7),
            vec![
                slot(v(0.0, 0.0, 0.0), UnitQuaternion::identity()),
                slot(v(2.0, 0.0, 0.0), euler_deg(3.0, 2.0, 1.0)),
                slot(v(0.0, 2.0, 0.5), euler_deg(0.0, -4.0, 10.0)),
            ],
            first,
        ),
        leg(
            v(4.0, 6.0, 5.0),
            euler_deg(-20.0, 15.0, 120.0),
            (5.0, 3.7, 6.4),
            vec![
                slot(v(-1.0, 0.0, 0.0), euler_deg(0.0, 0.0, 15.0)),
                slot(v(2.5, 0.3, 0.0), euler_deg(-6.0, 5.0, -25.0)),
                slot(v(0.0, 3.0, -0.4), euler_deg(8.0, 0.0, 40.0)),
            ],
            ShapeChange::Rigid,
        ),
        leg(
            v(0.0, 8.0, 3.0),
            euler_deg(0.0, 0.0, -45.0),
            (4.4, 5.3, 3.1),
            vec![
                slot(v(0.0, 0.0, 0.0), UnitQuaternion::identity()),
                slot(v(0.0, -2.0, 0.0), euler_deg(0.0, 0.0, 30.0)),
                slot(v(2.0, 0.0, 1.0), euler_deg(0.0, 10.0, 0.0)),
            ],
            ShapeChange::Linear,
        ),
    ];
    legs[0].hold_s = 1.0;
    legs[1].start_s = legs[0].motion_end_s() + legs[0].hold_s;
    legs[1].hold_s = 0.5;
    legs[2].start_s = legs[1].motion_end_s() + legs[1].hold_s + 2.0;
    legs
}

/// Leg times inside every phase of every S-curve of `leg`, each at least `10 H` from every
/// break of the three (`T/3`, `2T/3`, `T`), two per phase.
fn inside_phases(leg: &LegSpec) -> Vec<f64> {
    let f = &leg.formation;
    let times = [f.t1_s, f.t2_s, f.t3_s];
    let breaks: Vec<f64> = times.iter().flat_map(|t| [t / 3.0, 2.0 * t / 3.0, *t]).collect();
    let mut instants = Vec::new();
    for t in times {
        for phase in 0..3 {
            let chosen: Vec<f64> = [0.2, 0.55, 0.85, 0.4, 0.7, 0.1, 0.95]
                .iter()
                .map(|fraction| t * (phase as f64 + fraction) / 3.0)
                .filter(|tau| breaks.iter().all(|b| (tau - b).abs() > 10.0 * H))
                .take(2)
                .collect();
            assert_eq!(chosen.len(), 2, "phase {phase} of T = {t}: no instant clear of the breaks {breaks:?}");
            instants.extend(chosen);
        }
    }
    instants
}

/// `|difference − analytic| / (RELATIVE |analytic| + FLOOR)`: at most 1 within tolerance.
fn scaled_error(difference: Vector3<f64>, analytic: Vector3<f64>) -> f64 {
    (difference - analytic).norm() / (RELATIVE * analytic.norm() + FLOOR)
}

/// Body rate of the attitude by `2 Im(q⁻¹ q̇)`, `q̇` by central difference.
fn body_rate_of_attitude(before: &Reference, now: &Reference, after: &Reference) -> Vector3<f64> {
    let (minus, plus) = (before.attitude.into_inner(), after.attitude.into_inner());
    // The same rotation either sign: difference the hemisphere of `now`.
    let align = |q: Quaternion<f64>| if q.dot(now.attitude.quaternion()) < 0.0 { -q } else { q };
    let rate = (align(plus) - align(minus)) / (2.0 * H);
    (now.attitude.into_inner().conjugate() * rate * 2.0).imag()
}

/// The largest scaled errors over `instants` (mission time) of velocity, acceleration, body
/// rate and body angular acceleration against central differences of position, velocity,
/// attitude and body rate.
fn derivative_errors(reference: &VehicleReference, instants: &[f64]) -> [f64; 4] {
    let mut worst = [0.0f64; 4];
    for &t in instants {
        let (before, now, after) = (reference.at(t - H), reference.at(t), reference.at(t + H));
        let central = |a: Vector3<f64>, b: Vector3<f64>| (b - a) / (2.0 * H);
        let errors = [
            scaled_error(central(before.position_m, after.position_m), now.velocity_mps),
            scaled_error(central(before.velocity_mps, after.velocity_mps), now.acceleration_mps2),
            scaled_error(body_rate_of_attitude(&before, &now, &after), now.angular_velocity_radps),
            scaled_error(
                central(before.angular_velocity_radps, after.angular_velocity_radps),
                now.angular_acceleration_radps2,
            ),
        ];
        for (w, e) in worst.iter_mut().zip(errors) {
            *w = w.max(e);
        }
    }
    worst
}

/// Every vehicle's derivatives over leg `k` of `legs` within tolerance; the worst scaled errors.
fn check_leg_derivatives(legs: &[LegSpec], k: usize) -> [f64; 4] {
    let references = plan_references(legs, &starts());
    let instants: Vec<f64> = inside_phases(&legs[k]).iter().map(|tau| legs[k].start_s + tau).collect();
    let mut worst = [0.0f64; 4];
    for (i, reference) in references.iter().enumerate() {
        assert!(instants.iter().all(|&t| reference.leg_index(t) == k));
        let errors = derivative_errors(reference, &instants);
        for (name, e) in ["velocity", "acceleration", "body rate", "angular acceleration"].iter().zip(errors) {
            assert!(e <= 1.0, "legs[{k}] vehicle {i}: {name} off its central difference by {e} tolerances");
        }
        for (w, e) in worst.iter_mut().zip(errors) {
            *w = w.max(e);
        }
    }
    worst
}

#[test]
fn a_rigid_leg_turning_about_three_axes_has_the_derivatives_of_its_pose() {
    // legs[1] turns the formation from (10, -5, 30)° to (-20, 15, 120)°, scales the triangle and
    // turns every vehicle within it; legs[0] rigid starts from the ground frame at vehicle 1.
    let legs = three_legs(ShapeChange::Linear);
    let turn = (legs[0].formation.final_attitude.inverse() * legs[1].formation.final_attitude).scaled_axis();
    assert!(turn.iter().all(|c| c.abs() > 0.2), "not a turn about three axes: {turn:?} rad");
    let worst_later = check_leg_derivatives(&three_legs(ShapeChange::Linear), 1);
    let worst_first = check_leg_derivatives(&three_legs(ShapeChange::Rigid), 0);
    println!("rigid legs[1] worst scaled errors {worst_later:?}, rigid legs[0] {worst_first:?}");
}

#[test]
fn a_linear_later_leg_from_a_rigid_legs_end_has_the_derivatives_of_its_pose() {
    let worst = check_leg_derivatives(&three_legs(ShapeChange::Linear), 2);
    let worst_first = check_leg_derivatives(&three_legs(ShapeChange::Linear), 0);
    // The turning legs[1] flown linear, from legs[0]'s end.
    let mut legs = three_legs(ShapeChange::Linear);
    legs[1].shape_change = ShapeChange::Linear;
    let worst_second = check_leg_derivatives(&legs, 1);
    println!("linear worst scaled errors: legs[2] {worst:?}, legs[1] {worst_second:?}, legs[0] {worst_first:?}");
}

/// Every pair's distance at mission time `t_s`, pairs in order (0, 1), (0, 2), … .
fn pair_distances(references: &[VehicleReference], t_s: f64) -> Vec<f64> {
    let r: Vec<Vector3<f64>> = references.iter().map(|r| r.at(t_s).position_m).collect();
    (0..r.len()).flat_map(|i| (i + 1..r.len()).map(move |j| (i, j))).map(|(i, j)| (r[i] - r[j]).norm()).collect()
}

/// Mission times from `from_s` to `to_s` every 10 ms, both ends included.
fn every_10_ms(from_s: f64, to_s: f64) -> impl Iterator<Item = f64> {
    let steps = ((to_s - from_s) / 0.01).round() as usize;
    (0..=steps).map(move |k| from_s + (to_s - from_s) * k as f64 / steps as f64)
}

#[test]
fn the_tours_rigid_turn_holds_every_pair_distance() {
    let mission = config("tour.toml");
    let turn = &mission.legs[1];
    assert_eq!((turn.shape_change, turn.start_s, turn.motion_end_s()), (ShapeChange::Rigid, 7.0, 17.0));
    let references = mission.references(&expected_starts(&mission.vehicles));
    // The line 2 m apart: neighbours 2 m, next-but-one 4 m, the ends 6 m.
    let line = [2.0, 4.0, 6.0, 2.0, 4.0, 2.0];
    let mut worst = 0.0f64;
    for t in every_10_ms(7.0, 18.0) {
        for (d, expected) in pair_distances(&references, t).iter().zip(line) {
            worst = worst.max((d - expected).abs());
        }
    }
    println!("rigid turn: largest pair distance change {worst:e} m");
    assert!(worst < 1e-9, "a pair distance moved by {worst} m during the rigid turn");
    let ids = mission.vehicle_labels();
    let closest = closest_approach_within(&references, &ids, (7.0, 18.0), 0.01).unwrap();
    assert!((closest.distance_m - 2.0).abs() < 1e-9, "{closest:?}");
}

#[test]
fn the_same_turn_by_the_linear_rule_closes_the_line_by_cos_45() {
    let mut mission = config("tour.toml");
    mission.legs[1].shape_change = ShapeChange::Linear;
    let references = mission.references(&expected_starts(&mission.vehicles));
    // Linear in ground axes, the offset difference Δ runs along the chord from Δ to R_z(90°) Δ:
    // |Δ| √((1 − σ)² + σ²), with σ the leg's one S-curve (t1 = t2 = 10 s), least at σ = ½.
    let mut smallest = (f64::INFINITY, 0.0);
    for t in every_10_ms(7.0, 18.0) {
        let sigma = unit_s_curve(10.0, t - 7.0).0;
        let shrink = ((1.0 - sigma).powi(2) + sigma * sigma).sqrt();
        for (d, line) in pair_distances(&references, t).iter().zip([2.0, 4.0, 6.0, 2.0, 4.0, 2.0]) {
            assert!((d - line * shrink).abs() < 1e-9, "t = {t}: {d} m where the chord gives {}", line * shrink);
            if *d < smallest.0 {
                smallest = (*d, t);
            }
        }
    }
    let neighbours = 2.0 * std::f64::consts::FRAC_1_SQRT_2;
    println!("linear turn: smallest pair distance {:.12} m at t = {} s (rigid: 2 m)", smallest.0, smallest.1);
    assert!((smallest.0 - neighbours).abs() < 1e-9 && (smallest.1 - 12.0).abs() < 1e-9, "{smallest:?}");
    let ids = mission.vehicle_labels();
    let closest = closest_approach_within(&references, &ids, (7.0, 18.0), 0.01).unwrap();
    println!("linear turn: closest approach {closest:?}");
    assert!((closest.distance_m - neighbours).abs() < 1e-9, "{closest:?}");
    assert!((closest.t_s - 12.0).abs() < 1e-3, "{closest:?}");
    assert!([(1, 2), (2, 3), (3, 4)].map(|(a, b)| (a.into(), b.into())).contains(&closest.pair), "{closest:?}");
}

/// Leg `k`'s start pose in `references` against the reference an instant before it, and every
/// rate zero at the start and over the rest before it (`rest_from_s`, the previous leg's motion
/// end, excluded: eq. 39 decelerates up to and including `T`).
fn assert_continuous_at_rest(references: &[VehicleReference], rest_from_s: f64, start_s: f64) {
    for (i, reference) in references.iter().enumerate() {
        let (before, at) = (reference.at(start_s - 1e-9), reference.at(start_s));
        let jump = (at.position_m - before.position_m).norm();
        let turn = attitude_gap(&before.attitude, &at.attitude);
        assert!(jump < 1e-12 && turn < 1e-12, "vehicle {i} at {start_s} s: jumps {jump} m, {turn} rad");
        let resting: Vec<f64> = every_10_ms(rest_from_s, start_s).skip(1).collect();
        assert!(!resting.is_empty());
        for t in resting {
            let r = reference.at(t);
            let rates = [r.velocity_mps, r.acceleration_mps2, r.angular_velocity_radps, r.angular_acceleration_radps2];
            assert!(rates.iter().all(|x| x.norm() == 0.0), "vehicle {i} moves at {t} s: {r:?}");
        }
    }
}

#[test]
fn the_tour_is_continuous_and_at_rest_at_every_leg_boundary() {
    let mission = config("tour.toml");
    let references = mission.references(&expected_starts(&mission.vehicles));
    for k in 1..mission.legs.len() {
        assert_continuous_at_rest(&references, mission.legs[k - 1].motion_end_s(), mission.legs[k].start_s);
    }
    // The last leg holds to the end of the flight.
    let last = &mission.legs[mission.legs.len() - 1];
    assert_continuous_at_rest(&references, last.motion_end_s(), mission.simulation.duration_s);
    // The same in the three-leg mission, whose last leg starts 2 s after its predecessor's hold,
    // and which starts where its vehicles are (Assumption 1), a rigid first leg too.
    for first in [ShapeChange::Linear, ShapeChange::Rigid] {
        let legs = three_legs(first);
        let references = plan_references(&legs, &starts());
        for (reference, start) in references.iter().zip(starts()) {
            let at = reference.at(0.0);
            assert!((at.position_m - start.position_m).norm() < 1e-12);
            assert!(attitude_gap(&at.attitude, &start.attitude) < 1e-12);
        }
        for k in 1..legs.len() {
            assert_continuous_at_rest(&references, legs[k - 1].motion_end_s(), legs[k].start_s);
        }
    }
}

/// Every leg of `legs` ends with vehicle `i` at `ř_f + R_f ř_i/f`, attitude `q_f ⊗ q_i/f`.
fn assert_every_leg_ends_in_its_formation(legs: &[LegSpec], references: &[VehicleReference]) {
    for (k, leg) in legs.iter().enumerate() {
        let f = &leg.formation;
        for (i, (reference, slot)) in references.iter().zip(&leg.shape).enumerate() {
            let end = reference.at(leg.motion_end_s());
            let goal = f.final_position_m + f.final_attitude * slot.offset_m;
            let miss = (end.position_m - goal).norm();
            let turn = attitude_gap(&end.attitude, &(f.final_attitude * slot.attitude_in_formation));
            assert!(miss < 1e-12 && turn < 1e-12, "legs[{k}] vehicle {i}: {miss} m, {turn} rad from its slot");
        }
    }
}

#[test]
fn every_leg_ends_in_its_formation() {
    let mission = config("tour.toml");
    assert_every_leg_ends_in_its_formation(&mission.legs, &mission.references(&expected_starts(&mission.vehicles)));
    for first in [ShapeChange::Linear, ShapeChange::Rigid] {
        let legs = three_legs(first);
        assert_every_leg_ends_in_its_formation(&legs, &plan_references(&legs, &starts()));
    }
}

/// The short-way rotation vector of `q`, as MATH.md section 4 writes `log`, operation for
/// operation as the shaper computes it.
fn log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let (w, im) = if q.w < 0.0 { (-q.w, -q.imag()) } else { (q.w, q.imag()) };
    let sin_half = im.norm();
    if sin_half < 1e-15 {
        return im * 2.0;
    }
    im * (2.0 * sin_half.atan2(w) / sin_half)
}

/// Vehicle `i`'s reference by MATH.md section 4 (eqs. 36–41) as written there, with `r_f(0)`
/// the first vehicle's start.
fn paper_reference(f: &FormationSpec, slot: &FormationSlot, starts: &[StartPose], i: usize, t: f64) -> Reference {
    let start = &starts[i];
    let z1 = f.final_position_m - starts[0].position_m;
    let z2 = f.final_attitude * slot.offset_m - (start.position_m - starts[0].position_m);
    let phi = log(&(start.attitude.inverse() * (f.final_attitude * slot.attitude_in_formation)));
    let ((s1, ds1, dds1), (s2, ds2, dds2)) = (unit_s_curve(f.t1_s, t), unit_s_curve(f.t2_s, t));
    let (s3, ds3, dds3) = unit_s_curve(f.t3_s, t);
    Reference {
        position_m: start.position_m + z1 * s1 + z2 * s2,
        velocity_mps: z1 * ds1 + z2 * ds2,
        acceleration_mps2: z1 * dds1 + z2 * dds2,
        attitude: start.attitude * UnitQuaternion::from_scaled_axis(phi * s3),
        angular_velocity_radps: phi * ds3,
        angular_acceleration_radps2: phi * dds3,
    }
}

/// Every figure of a reference as its bits.
fn bits(r: &Reference) -> Vec<u64> {
    let vectors =
        [r.position_m, r.velocity_mps, r.acceleration_mps2, r.angular_velocity_radps, r.angular_acceleration_radps2];
    let attitude = r.attitude.coords;
    vectors.iter().flat_map(|x| x.iter().map(|c| c.to_bits())).chain(attitude.iter().map(|c| c.to_bits())).collect()
}

#[test]
fn a_one_leg_mission_is_the_papers_shaper_bit_for_bit() {
    let mut mission = config("paper.toml");
    for (attitude, starts) in [
        (mission.legs[0].formation.final_attitude, expected_starts(&mission.vehicles)),
        (euler_deg(10.0, -20.0, 70.0), starts()),
    ] {
        mission.legs[0].formation.final_attitude = attitude;
        let f = &mission.legs[0].formation;
        let single = plan_references(&[LegSpec::single(f, &mission.vehicles)], &starts);
        let paper = formation_references(f, &mission.vehicles, &starts);
        let loaded = mission.references(&starts);
        assert_eq!(loaded.len(), 3);
        for k in -10..=1100 {
            let t = k as f64 * 0.0107;
            for (i, vehicle) in mission.vehicles.iter().enumerate() {
                let written = bits(&paper_reference(f, &FormationSlot::of(vehicle), &starts, i, t));
                for (what, reference) in
                    [("plan_references", &single), ("formation_references", &paper), ("Mission::references", &loaded)]
                {
                    assert_eq!(bits(&reference[i].at(t)), written, "{what}, vehicle {i}, t = {t}");
                }
            }
        }
    }
}

#[test]
fn a_boundary_instant_belongs_to_the_next_leg() {
    let mission = config("tour.toml");
    let reference = &mission.references(&expected_starts(&mission.vehicles))[0];
    let cases =
        [(-1.0, 0), (0.0, 0), (6.999_999, 0), (7.0, 1), (17.5, 1), (18.0 - 1e-9, 1), (18.0, 2), (27.0, 2), (1e6, 2)];
    for (t, leg) in cases {
        assert_eq!(reference.leg_index(t), leg, "t = {t}");
    }
    assert_eq!(reference.end_s(), 24.0);
}

#[test]
fn a_leg_whose_formation_does_not_turn_is_the_same_by_either_rule() {
    // The tour's square leg keeps the formation's attitude: φ_f = 0.
    let mut mission = config("tour.toml");
    let linear = mission.references(&expected_starts(&mission.vehicles));
    assert_eq!(mission.legs[2].shape_change, ShapeChange::Linear);
    mission.legs[2].shape_change = ShapeChange::Rigid;
    let rigid = mission.references(&expected_starts(&mission.vehicles));
    let mut worst = 0.0f64;
    for t in every_10_ms(18.0, 27.0) {
        for (a, b) in linear.iter().zip(&rigid) {
            let (a, b) = (a.at(t), b.at(t));
            let gaps = [
                (a.position_m - b.position_m).norm(),
                (a.velocity_mps - b.velocity_mps).norm(),
                (a.acceleration_mps2 - b.acceleration_mps2).norm(),
                attitude_gap(&a.attitude, &b.attitude),
                (a.angular_velocity_radps - b.angular_velocity_radps).norm(),
                (a.angular_acceleration_radps2 - b.angular_acceleration_radps2).norm(),
            ];
            worst = gaps.iter().fold(worst, |w, g| w.max(*g));
        }
    }
    assert!(worst < 1e-12, "the rules differ by {worst} where the formation does not turn");
}
