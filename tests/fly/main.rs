//! `formation fly` against the built-in SITL over real UDP, one module per subject, in one
//! test binary (each was its own link before):
//! - [`realtime`]: the short mission in real time, completed and recorded;
//! - [`busy_poll`]: the same with `--busy-poll` and no CPU wake-up latency bound;
//! - [`faults`]: a link down mid-flight under `hold-all` and `continue`, a refused start;
//! - [`estimator_reset`]: an estimator reset mid-flight, taken through ODOMETRY's
//!   `reset_counter` on both firmwares, in lockstep;
//! - [`gcs`]: a ground station's view of a lockstep flight (`--gcs`);
//! - [`safety`]: forged telemetry refused by the innovation gate; a broken safety bound;
//! - [`kill`]: the daemon process killed or terminated mid-flight;
//! - [`land`]: `on_complete = "land"`, in lockstep;
//! - [`lockstep`]: the paper mission in lockstep, against `simulate` and against itself;
//! - [`networks`]: config/networks.toml in lockstep: two networks whose ids repeat, named
//!   NAME/ID in every record, drawn by `report`;
//! - [`operator`]: `formation ctl` in lockstep: the tour paused and resumed twice (still while
//!   stopped, its shape and pair distances held, ended the pauses later), landed mid-turn;
//! - [`preflight`]: a 20 ms link refused for `gsmc` before arming, never flown out of bound;
//! - [`recording`]: a file-size limit mid-flight: whole records, exit 6;
//! - [`px4`]: the handshake's refusals, and the PX4 route against the SITL as stock PX4;
//! - [`real_link`]: `discrete-gsmc` over a slow, delayed, lossy link, in lockstep;
//! - [`signing`]: MAVLink 2 signing: a signed lockstep flight against an unsigned one and
//!   against injected copies of its frames; provisioning keys;
//! - [`spoofing`]: a forged, future-stamped second stream from vehicle 1's address: the
//!   alarm, `safety.on_spoofing`, and nothing at all under signing;
//! - [`tour`]: config/tour.toml's three legs in lockstep: each leg's shape against
//!   `simulate`'s, the rigid turn's pair distances, the landing;
//! - [`world`]: lockstep flights in world files: the truth recorded, repeated exactly; the
//!   heavy world within 5 mm at 100 Hz / 5 ms, the mocap world within 5 mm at 1 kHz;
//! - [`world_hold`]: the daemon killed mid-flight in the outdoor world, the vehicles' hold
//!   against the wind for 30 s (ignored: real time; run by hand).
//!
//! The tests of one binary run on parallel threads, but these take turns: every test holds
//! [`common::alone`] for its whole length (and [`common::fly`] refuses to fly without it).
//! A real-time flight is a 1 kHz SITL world and a 1 kHz control loop; on this 2-core machine
//! two of them, or one beside a lockstep flight or an offline simulation (both take all the
//! CPU they can), delay each other's ticks beyond the bounds these tests assert.

#[path = "../common/mod.rs"]
mod common;

mod busy_poll;
mod estimator_reset;
mod faults;
mod gcs;
mod kill;
mod land;
mod lockstep;
mod networks;
mod operator;
mod preflight;
mod px4;
mod real_link;
mod realtime;
mod recording;
mod safety;
mod signing;
mod spoofing;
mod tour;
mod world;
mod world_hold;
