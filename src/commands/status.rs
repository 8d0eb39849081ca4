//! `formation status MISSION`: every shard's vehicles of a sharded flight (`fly --shard`),
//! heard over the cluster layer from a peer that listens nowhere (`StatusWatch::connect`),
//! as a table refreshed in place, or once (`--once`); and the formation's shape error across
//! shards from the vehicles' positions.

use std::process::ExitCode;

use anyhow::Result;

use crate::cli;

/// `status MISSION [--once] [--timeout S]`.
#[cfg(not(feature = "cluster"))]
pub fn run(args: cli::StatusArgs) -> Result<ExitCode> {
    anyhow::bail!(
        "status {}: this formation was built without the cargo feature `cluster`; build it with `--features cluster` to watch shards",
        args.mission.display()
    )
}

/// `status MISSION [--once] [--timeout S]`.
#[cfg(feature = "cluster")]
pub fn run(args: cli::StatusArgs) -> Result<ExitCode> {
    use anyhow::{bail, Context};
    use formation::cluster::{MissionDigest, StatusWatch};
    use std::time::{Duration, Instant};

    let mission = super::load(&args.mission)?;
    let Some(spec) = mission.cluster.clone() else {
        bail!("status: {} has no [cluster] section naming the shards' endpoints", args.mission.display());
    };
    if !(args.timeout > 0.0 && args.timeout <= 600.0) {
        bail!("--timeout {}: from more than 0 to 600 s", args.timeout);
    }
    let text = std::fs::read_to_string(&args.mission).with_context(|| format!("reading {}", args.mission.display()))?;
    let digest = MissionDigest::of_text(&text);
    super::runtime()?.block_on(async {
        let watch = StatusWatch::connect(&spec, &digest).await?;
        let deadline = Instant::now() + Duration::from_secs_f64(args.timeout);
        loop {
            tokio::time::sleep(Duration::from_millis(200)).await;
            let latest = watch.latest();
            let all = latest.len() == spec.endpoints.len();
            if args.once {
                if all || Instant::now() >= deadline {
                    println!("{}", table::render(&mission, &latest));
                    return Ok(ExitCode::from(if all { 0 } else { 1 }));
                }
            } else {
                // Home and clear: the table in place.
                print!("\x1b[H\x1b[2J{}", table::render(&mission, &latest));
                use std::io::Write;
                let _ = std::io::stdout().flush();
            }
        }
    })
}

#[cfg(feature = "cluster")]
mod table {
    use std::collections::BTreeMap;
    use std::fmt::Write;

    use formation::cluster::{partition, ShardStatus};
    use formation::mission::Mission;

    /// The table: one row per mission vehicle, under its shard (`not heard` for a vehicle
    /// whose shard published none of it), then the shape error across every vehicle heard.
    pub fn render(mission: &Mission, latest: &BTreeMap<u32, ShardStatus>) -> String {
        let shards = mission.cluster.as_ref().map_or(1, |c| c.endpoints.len());
        let mut out = format!(
            "{:>5}  {:>8}  {:>12}  {:>10}  {:>13}  {:>18}\n",
            "shard", "vehicle", "phase", "mode", "telemetry [ms]", "position error [mm]"
        );
        let mut positions = Vec::new();
        for (k, block) in partition(mission.vehicles.len(), shards).into_iter().enumerate() {
            let status = latest.get(&(k as u32 + 1));
            for i in block {
                let name = mission.vehicle_name(i);
                let heard = status.and_then(|s| s.vehicles.iter().find(|v| v.id == mission.vehicles[i].id));
                match heard {
                    Some(v) => {
                        let _ = writeln!(
                            out,
                            "{:>5}  {name:>8}  {:>12}  {:>10}  {:>13.0}  {:>18.2}",
                            k + 1,
                            v.phase,
                            v.mode,
                            v.telemetry_age_s * 1e3,
                            v.position_error_m * 1e3
                        );
                        positions.push((i, nalgebra::Vector3::from(v.position_enu_m)));
                    }
                    None => {
                        let _ = writeln!(out, "{:>5}  {name:>8}  {:>12}", k + 1, "not heard");
                    }
                }
            }
        }
        match shape_error_m(mission, &positions) {
            Some(e) => {
                let _ = write!(
                    out,
                    "shape error across shards (pair distances against the last leg's shape): {:.2} mm",
                    e * 1e3
                );
            }
            None => out.push_str("shape error across shards: fewer than two vehicles heard"),
        }
        out
    }

    /// The largest error of a pair's distance against the same pair's in the last leg's
    /// shape, m, over every pair of vehicles heard; `None` with fewer than two.
    fn shape_error_m(mission: &Mission, positions: &[(usize, nalgebra::Vector3<f64>)]) -> Option<f64> {
        let shape = &mission.legs.last()?.shape;
        let mut worst: Option<f64> = None;
        for (a, (i, p)) in positions.iter().enumerate() {
            for (j, q) in &positions[a + 1..] {
                let want = (shape.get(*i)?.offset_m - shape.get(*j)?.offset_m).norm();
                let error = ((p - q).norm() - want).abs();
                worst = Some(worst.map_or(error, |w: f64| w.max(error)));
            }
        }
        worst
    }
}
