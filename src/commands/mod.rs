//! The binary's glue, one module per command: each reads its arguments, calls the library,
//! prints what the operator reads and returns the exit status. What several commands share
//! (loading a mission, the async runtime, `--fault`, the summary table)
//! is here; the one way of catching Ctrl-C and SIGTERM is [`shutdown`].

pub mod check;
pub mod ctl;
mod endpoints;
pub mod fly;
pub mod keygen;
pub mod provision;
pub mod report;
#[cfg(feature = "cluster")]
mod shard;
mod shutdown;
pub mod simulate;
pub mod sitl;
pub mod status;
pub mod study;

use std::path::Path;

use anyhow::{Context, Result};
use formation::mission::Mission;
use formation::summary::Summary;

/// The mission at `path`, validated; an error names the file and the bad value.
fn load(path: &Path) -> Result<Mission> {
    Ok(Mission::load(path)?)
}

/// The runtime of the commands that talk MAVLink (`fly`, `sitl`, `provision`), with the
/// daemon's count of network threads.
fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(formation::daemon::NETWORK_WORKER_THREADS)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// `--fault`s, each read as `sitl_world::parse_fault` reads it, the bad one named.
fn parse_faults(faults: &[String]) -> Result<Vec<formation_sitl::faults::ScriptedFault>> {
    faults.iter().map(|f| formation::sitl_world::parse_fault(f).map_err(|e| anyhow::anyhow!("--fault {e}"))).collect()
}

/// The shape error of a one-leg mission, from t2 to the end.
fn print_shape(summary: &Summary) {
    match (summary.shape_error_max_m, summary.shape_error_rms_m) {
        (Some(max_m), Some(rms_m)) => {
            println!("shape error (t ≥ {} s): max {:.3} mm, rms {:.3} mm", summary.t2_s, max_m * 1e3, rms_m * 1e3)
        }
        // Stopped before t2: no instant to measure the shape at, which is not an error of 0.
        _ => println!("shape error (t ≥ {} s): none, no instant of the run reached t2", summary.t2_s),
    }
    if let Some(max_m) = summary.true_shape_error_max_m {
        // A world file: the line above is what the companion saw, this where they really were.
        println!(
            "true shape error (t ≥ {} s): max {:.3} mm, rms {:.3} mm",
            summary.t2_s,
            max_m * 1e3,
            summary.true_shape_error_rms_m.unwrap_or(f64::NAN) * 1e3
        );
    }
}

/// `max … mm, rms … mm`, or `what` when the window had no sample.
fn shape_figures(max_m: Option<f64>, rms_m: Option<f64>, what: &str) -> String {
    match (max_m, rms_m) {
        (Some(max_m), Some(rms_m)) => format!("max {:.3} mm, rms {:.3} mm", max_m * 1e3, rms_m * 1e3),
        _ => what.to_owned(),
    }
}

/// The shape error of a mission with legs: over every leg's window, then one line per leg
/// (numbered from 0, as `legs[k]`), each from its t2 with its own pairs.
fn print_leg_shapes(summary: &Summary) {
    let none = "none, no instant of the run reached a leg's t2";
    let all = shape_figures(summary.shape_error_max_m, summary.shape_error_rms_m, none);
    println!("shape error (each leg from its t2): {all}");
    if summary.true_shape_error_max_m.is_some() {
        let truth = shape_figures(summary.true_shape_error_max_m, summary.true_shape_error_rms_m, none);
        println!("true shape error (each leg from its t2): {truth}");
    }
    for leg in &summary.legs {
        let none = format!("none, no instant of leg {} reached its t2", leg.index);
        let mut line = format!(
            "leg {} ({:.1}–{:.1} s): shape error (t ≥ {:.1} s): {}",
            leg.index,
            leg.t_start_s,
            leg.t_end_s,
            leg.shape_from_s,
            shape_figures(leg.shape_error_max_m, leg.shape_error_rms_m, &none)
        );
        if leg.true_shape_error_max_m.is_some() {
            let truth = shape_figures(leg.true_shape_error_max_m, leg.true_shape_error_rms_m, "none");
            line.push_str(&format!("; true {truth}"));
        }
        println!("{line}");
    }
}

/// The summary of `simulate` and of a flight: the shape error, the separation and one table
/// row per vehicle.
fn print_summary(summary: &Summary) {
    let s = &summary.settings;
    println!("mission {}: {}", summary.mission, s.label());
    if summary.legs.len() > 1 {
        print_leg_shapes(summary);
    } else {
        print_shape(summary);
    }
    if let Some(m) = &summary.min_separation_m {
        println!("min separation: {:.3} m between {} and {} at t = {:.3} s", m.value_m, m.pair[0], m.pair[1], m.t_s);
    }
    println!(
        "{:>7} {:>14} {:>14} {:>14} {:>14} {:>28} {:>10}",
        "vehicle", "pos rms [mm]", "pos max [mm]", "att rms [deg]", "att max [deg]", "final position [m]", "rotor sat"
    );
    for (k, id) in summary.vehicle_ids.iter().enumerate() {
        let f = summary.final_position_m.get(k).copied().unwrap_or([f64::NAN; 3]);
        let sat = summary
            .rotor_saturation_fraction
            .as_ref()
            .and_then(|v| v.get(k))
            .map(|x| format!("{:.2}%", x * 100.0))
            .unwrap_or_else(|| "-".to_owned());
        println!(
            "{:>7} {:>14.4} {:>14.4} {:>14.4} {:>14.4} {:>28} {:>10}",
            id,
            summary.position_error_rms_m.get(k).copied().unwrap_or(f64::NAN) * 1e3,
            summary.position_error_max_m.get(k).copied().unwrap_or(f64::NAN) * 1e3,
            summary.attitude_error_rms_deg.get(k).copied().unwrap_or(f64::NAN),
            summary.attitude_error_max_deg.get(k).copied().unwrap_or(f64::NAN),
            format!("({:.4}, {:.4}, {:.4})", f[0], f[1], f[2]),
            sat
        );
    }
    if let Some(clamps) = summary.thrust_body_clamps {
        let worst = summary.attitude_error_max_deg.iter().copied().fold(f64::NAN, f64::max);
        println!(
            "PX4 route: thrust_body clamped {clamps} times; attitude error max {worst:.2}° (PX4's attitude loop, \
             not the law's; docs/PX4.md)"
        );
    }
}
