//! Prints the rotor thrusts the static allocation asks for when the paper's airframe holds
//! the paper's final attitude (Euler 1-2-3 (20, 5, 10)°) in hover, for several rotor tilts.
//! This is the table behind the choice of `tilt_deg` in `config/paper.toml`: a negative
//! thrust means the attitude cannot be held with fixed-pitch propellers.
//!
//! Run: `cargo run --release --example allocation_margin`

use formation_sitl::airframe::Airframe;
use formation_sitl::attitude::quaternion_from_euler123;
use formation_sitl::plant::GRAVITY_MPS2;
use nalgebra::{Vector3, Vector6};

fn main() {
    println!(
        "{:>8} {:>16} {:>26} {:>26}",
        "tilt", "hover per rotor", "min thrust at (20,5,10)°", "max thrust at (20,5,10)°"
    );
    for tilt_deg in [20.0f64, 30.0, 35.0, 40.0, 45.0, 50.0] {
        let airframe = Airframe { tilt_rad: tilt_deg.to_radians(), ..Airframe::reference() };
        let Some(inverse) = airframe.allocation_inverse() else {
            println!("{tilt_deg:>7}° singular allocation");
            continue;
        };
        let attitude = quaternion_from_euler123(20f64.to_radians(), 5f64.to_radians(), 10f64.to_radians());
        let lift_body = attitude.inverse_transform_vector(&Vector3::new(0.0, 0.0, airframe.mass_kg * GRAVITY_MPS2));
        let thrusts = inverse * Vector6::new(lift_body.x, lift_body.y, lift_body.z, 0.0, 0.0, 0.0);
        println!(
            "{:>7}° {:>14.3} N {:>24.3} N {:>24.3} N",
            tilt_deg,
            airframe.hover_thrusts_n(GRAVITY_MPS2)[0],
            thrusts.min(),
            thrusts.max()
        );
    }
}
