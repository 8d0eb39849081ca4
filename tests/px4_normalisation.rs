//! Golden test of PX4's per-axis normalisation (PX4 1.14 and later): the PX4 route's
//! `px4_normalisation` and the SITL's `Px4Allocation` against figures computed here by PX4's
//! algorithm written out on its own (`ActuatorEffectivenessRotors::computeEffectivenessMatrix`,
//! the weak-row rule of `ControlAllocator::update_effectiveness_matrix_if_needed`, the
//! pseudo-inverse, `ControlAllocationPseudoInverse::updateControlAllocationMatrixScale`), as
//! plain loops over rotors sharing no code with either. Three geometries: this project's
//! tilted hexacopter (config/paper.toml's airframe), PX4's omnicopter (airframe 10019, 8
//! rotors, `CA_ROTORn_CT` at its default 6.5), and a flat hexacopter the route refuses. The
//! pre-1.14 formula (one scale for all three thrust axes, the mean of each rotor's thrust-row
//! norm) is computed too, and must differ.

use formation::daemon::control::route::{px4_normalisation, AllocationError, CaRotor};
use formation::mission::Mission;
use formation_sitl::airframe::Airframe;
use formation_sitl::px4::allocation::{px4_rotors, Px4Allocation};
use nalgebra::Vector3;

/// One rotor's `CA_ROTORn_PX, PY, PZ, AX, AY, AZ, CT, KM`.
type Params = [f64; 8];

/// PX4's `FLT_EPSILON`.
const FLT_EPSILON: f64 = f32::EPSILON as f64;

/// What one normalised unit of each axis is, N along FRD x, y, z and N·m about roll, pitch, yaw.
#[derive(Debug, Clone, Copy)]
struct Units {
    thrust_n: [f64; 3],
    torque_nm: [f64; 3],
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// The effectiveness matrix, 6 rows of one entry per rotor, weak rows zeroed.
fn effectiveness(rotors: &[Params]) -> Vec<Vec<f64>> {
    let mut b = vec![vec![0.0; rotors.len()]; 6];
    for (i, r) in rotors.iter().enumerate() {
        let norm = (r[3] * r[3] + r[4] * r[4] + r[5] * r[5]).sqrt();
        let (ct, km) = (r[6], r[7]);
        if norm <= FLT_EPSILON || ct.abs() < FLT_EPSILON {
            continue;
        }
        let axis = [r[3] / norm, r[4] / norm, r[5] / norm];
        let arm = cross([r[0], r[1], r[2]], axis);
        for j in 0..3 {
            b[j][i] = ct * arm[j] - ct * km * axis[j];
            b[3 + j][i] = ct * axis[j];
        }
    }
    for row in &mut b {
        if row.iter().all(|e| e.abs() <= 0.05) {
            row.iter_mut().for_each(|e| *e = 0.0);
        }
    }
    b
}

/// The inverse of a square matrix by Gauss-Jordan elimination with partial pivoting.
fn invert(mut a: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
    let n = a.len();
    let mut inv: Vec<Vec<f64>> = (0..n).map(|i| (0..n).map(|j| f64::from(u8::from(i == j))).collect()).collect();
    for col in 0..n {
        let pivot = (col..n).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs())).unwrap();
        a.swap(col, pivot);
        inv.swap(col, pivot);
        let p = a[col][col];
        assert!(p.abs() > 1e-12, "singular");
        for j in 0..n {
            a[col][j] /= p;
            inv[col][j] /= p;
        }
        for row in 0..n {
            if row != col {
                let f = a[row][col];
                for j in 0..n {
                    a[row][j] -= f * a[col][j];
                    inv[row][j] -= f * inv[col][j];
                }
            }
        }
    }
    inv
}

/// The Moore-Penrose pseudo-inverse of `b` (rows linearly independent once the zero ones are
/// left out): `Bᵣᵀ (Bᵣ Bᵣᵀ)⁻¹` of the non-zero rows `Bᵣ`, a zero column for each zero row.
/// `mix[i][j]`: rotor `i`, axis `j`.
fn pseudo_inverse(b: &[Vec<f64>]) -> Vec<[f64; 6]> {
    let kept: Vec<usize> = (0..6).filter(|&j| b[j].iter().any(|e| *e != 0.0)).collect();
    let n = b[0].len();
    let gram: Vec<Vec<f64>> =
        kept.iter().map(|&p| kept.iter().map(|&q| (0..n).map(|i| b[p][i] * b[q][i]).sum()).collect()).collect();
    let gram_inv = invert(gram);
    (0..n)
        .map(|i| {
            let mut row = [0.0; 6];
            for (a, &j) in kept.iter().enumerate() {
                row[j] = kept.iter().enumerate().map(|(c, &p)| b[p][i] * gram_inv[c][a]).sum();
            }
            row
        })
        .collect()
}

/// PX4's scales, then what one normalised unit is on each axis.
fn px4_units(rotors: &[Params]) -> Units {
    let mix = pseudo_inverse(&effectiveness(rotors));
    let mut roll_pitch: f64 = 0.0;
    for j in 0..2 {
        let mut counted = 0;
        let mut norm_sq = 0.0;
        for row in &mix {
            norm_sq += row[j] * row[j];
            if row[j].abs() > 1e-3 {
                counted += 1;
            }
        }
        let scale = if counted > 0 { (norm_sq / (counted as f64 / 2.0)).sqrt() } else { 1.0 };
        roll_pitch = roll_pitch.max(scale);
    }
    let mut yaw: f64 = 0.0;
    for row in &mix {
        yaw = yaw.max(row[2]);
    }
    let mut thrust = [1.0; 3];
    for axis in [2, 1, 0] {
        let mut counted = 0;
        let mut sum = 0.0;
        for row in &mix {
            sum += row[3 + axis].abs();
            if row[3 + axis].abs() > FLT_EPSILON {
                counted += 1;
            }
        }
        thrust[axis] = if counted > 0 { sum / counted as f64 } else { thrust[2] };
    }
    Units { thrust_n: thrust.map(|s| 1.0 / s), torque_nm: [1.0 / roll_pitch, 1.0 / roll_pitch, 1.0 / yaw] }
}

/// The pre-1.14 thrust unit, N, the same on every axis: one over the mean of each rotor's
/// thrust-row norm of the pseudo-inverse.
fn old_thrust_unit_n(rotors: &[Params]) -> f64 {
    let mix = pseudo_inverse(&effectiveness(rotors));
    let norms: Vec<f64> = mix.iter().map(|r| (r[3] * r[3] + r[4] * r[4] + r[5] * r[5]).sqrt()).collect();
    let counted = norms.iter().filter(|n| **n > FLT_EPSILON).count();
    counted as f64 / norms.iter().sum::<f64>()
}

/// config/paper.toml's airframe as CA_ROTORn_*, written out from its definition: arms of
/// 0.5 m at 0°, 60°, … from body FRD y (RFU x), rotors tilted +45° / -45° alternately about
/// their arms, `CT` the 6 N maximum, `KM` ±0.016 m (counter-clockwise positive).
fn paper_hexacopter() -> Vec<Params> {
    (0..6)
        .map(|k| {
            let azimuth = (60.0 * k as f64).to_radians();
            let tilt = if k % 2 == 0 { 45f64.to_radians() } else { -45f64.to_radians() };
            let (s, c) = azimuth.sin_cos();
            let km = if k % 2 == 0 { 0.016 } else { -0.016 };
            [0.5 * s, 0.5 * c, 0.0, -tilt.sin() * c, tilt.sin() * s, -tilt.cos(), 6.0, km]
        })
        .collect()
}

/// PX4's airframe 10019_omnicopter (ROMFS/px4fmu_common/init.d-posix/airframes): its eight
/// CA_ROTORn_P* / A* / KM, `CT` at the parameter's default 6.5.
fn px4_omnicopter() -> Vec<Params> {
    let (p, a, b, c) = (0.14435, 0.788675, 0.211325, 0.57735);
    [
        [p, -p, -p, -a, -b, -c],
        [-p, -p, -p, b, -a, c],
        [p, p, -p, -b, a, c],
        [-p, p, -p, a, b, -c],
        [p, -p, p, a, b, -c],
        [-p, -p, p, -b, a, c],
        [p, p, p, b, -a, c],
        [-p, p, p, -a, -b, -c],
    ]
    .iter()
    .map(|r| [r[0], r[1], r[2], r[3], r[4], r[5], 6.5, 0.05])
    .collect()
}

fn ca_rotors(rotors: &[Params]) -> Vec<CaRotor> {
    rotors
        .iter()
        .map(|r| CaRotor {
            position_m: Vector3::new(r[0], r[1], r[2]),
            axis: Vector3::new(r[3], r[4], r[5]),
            thrust_coefficient: r[6],
            moment_ratio: r[7],
        })
        .collect()
}

fn assert_close(what: &str, got: [f64; 3], want: [f64; 3]) {
    for k in 0..3 {
        assert!((got[k] - want[k]).abs() <= 1e-6 * want[k].abs(), "{what}[{k}]: {} against PX4's {}", got[k], want[k]);
    }
}

fn hundredths(v: [f64; 3]) -> [f64; 3] {
    v.map(|u| (u * 100.0).round() / 100.0)
}

/// The route's figures for `rotors` against PX4's, and the old formula's against them.
fn check_route(name: &str, rotors: &[Params]) -> Units {
    let want = px4_units(rotors);
    let got = px4_normalisation(&ca_rotors(rotors)).expect("fully actuated");
    assert_close(&format!("{name} thrust unit, N"), got.thrust_unit_n().into(), want.thrust_n);
    assert_close(&format!("{name} torque unit, N·m"), got.torque_per_nm.map(|s| 1.0 / s).into(), want.torque_nm);
    let old = old_thrust_unit_n(rotors);
    for (k, unit) in want.thrust_n.iter().enumerate() {
        assert!((unit - old).abs() > 0.05 * old, "{name}: axis {k} is {unit} N, the old formula {old} N");
    }
    eprintln!(
        "{name}: one unit is {:?} N (old formula {old:.2} N on every axis), {:?} N·m",
        want.thrust_n, want.torque_nm
    );
    want
}

#[test]
fn the_papers_hexacopter_normalises_each_axis_as_px4_does() {
    let rotors = paper_hexacopter();
    let mission =
        Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap();
    // The geometry written out above is the one the SITL's PX4 publishes for the mission.
    for (k, (mine, sitl)) in rotors.iter().zip(px4_rotors(&mission.airframe)).enumerate() {
        let theirs = [
            sitl.position_m.x,
            sitl.position_m.y,
            sitl.position_m.z,
            sitl.axis.x,
            sitl.axis.y,
            sitl.axis.z,
            sitl.thrust_coefficient_n,
            sitl.moment_ratio_m,
        ];
        assert!(mine.iter().zip(theirs).all(|(a, b)| (a - b).abs() < 1e-12), "rotor {k}: {mine:?} / {theirs:?}");
    }
    let want = check_route("paper hexacopter", &rotors);
    // The figures, to 0.01 N: 19.1 / 14.7 / 25.5 N where the old formula made 11.4 N of each.
    assert_eq!(hundredths(want.thrust_n), [19.09, 14.70, 25.46], "{:?}", want.thrust_n);
    assert_eq!(hundredths(want.torque_nm), [5.03, 5.03, 13.14], "{:?}", want.torque_nm);
    assert!((old_thrust_unit_n(&rotors) - 11.39).abs() < 0.01, "{}", old_thrust_unit_n(&rotors));
    // The SITL's PX4 firmware normalises its airframe the same way.
    let sitl = Px4Allocation::of(&mission.airframe).expect("fully actuated");
    assert_close("SITL thrust unit, N", sitl.thrust_unit_n().into(), want.thrust_n);
    assert_close("SITL torque unit, N·m", sitl.torque_unit_nm().into(), want.torque_nm);
}

#[test]
fn px4s_omnicopter_normalises_each_axis_as_px4_does() {
    let rotors = px4_omnicopter();
    let want = check_route("PX4 omnicopter", &rotors);
    assert_eq!(hundredths(want.thrust_n), [34.67, 34.67, 30.02], "{:?}", want.thrust_n);
    assert_eq!(hundredths(want.torque_nm), [5.31, 5.31, 7.51], "{:?}", want.torque_nm);
    assert!((old_thrust_unit_n(&rotors) - 17.00).abs() < 0.005, "{}", old_thrust_unit_n(&rotors));
}

#[test]
fn a_flat_hexacopter_is_refused_though_px4_would_copy_z_onto_x_and_y() {
    let flat: Vec<Params> = paper_hexacopter()
        .iter()
        .map(|r| {
            let km = r[7];
            [r[0], r[1], r[2], 0.0, 0.0, -1.0, 6.0, km]
        })
        .collect();
    // PX4 zeroes the x and y thrust rows (all 0): no entry in their mix columns, so their
    // scales are z's.
    let px4 = px4_units(&flat);
    assert_eq!(px4.thrust_n[0], px4.thrust_n[2]);
    assert_eq!(px4.thrust_n[1], px4.thrust_n[2]);
    // Six upright rotors of 6 N: one unit along z is all of them at full command.
    assert!((px4.thrust_n[2] - 36.0).abs() < 1e-9, "{:?}", px4.thrust_n);
    assert_eq!(px4_normalisation(&ca_rotors(&flat)), Err(AllocationError::NotFullyActuated { rotors: 6, rank: 4 }));
    let flat_airframe = Airframe { tilt_rad: 0.0, ..Airframe::reference() };
    assert!(Px4Allocation::of(&flat_airframe).is_none());
}
