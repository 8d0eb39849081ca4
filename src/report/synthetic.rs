//! Synthetic runs for the report's tests and benchmark: a seeded, deterministic imitation
//! of the paper's run (three vehicles reaching the delta shape at t2 = 3 s on S-curves,
//! small tracking errors, commands and wrench chattering at the sample rate).
//!
//! Standard library only, because it is compiled three times: as a test module of the
//! library, and by path from `tests/report.rs` and `benches/report.rs` (the generator is
//! not part of the public API).
#![allow(dead_code)]

use std::fmt::Write as _;
use std::path::Path;

/// Parameters of a synthetic run.
#[derive(Debug, Clone)]
pub(crate) struct SyntheticRun {
    /// Number of vehicles (the paper: 3).
    pub(crate) vehicles: u8,
    /// Duration, s.
    pub(crate) duration_s: f64,
    /// Rows per vehicle per second (the paper's guidance rate: 1000).
    pub(crate) rate_hz: f64,
    /// Whether the force and torque cells are filled (false: empty, as in a flight).
    pub(crate) record_wrench: bool,
    /// Seed of the chattering and noise.
    pub(crate) seed: u64,
    /// Guidance name written to the summary's settings (the runs' label).
    pub(crate) guidance: &'static str,
    /// Multiplies the tracking errors (a "PD only" look-alike: 30).
    pub(crate) error_scale: f64,
    /// A run in a simulated world: the position columns are estimates, the true position
    /// (in the `true_*` columns) plus a seeded uniform error of up to this many metres on
    /// each axis. `None`: no true columns.
    pub(crate) estimate_error_m: Option<f64>,
}

impl Default for SyntheticRun {
    fn default() -> Self {
        Self {
            vehicles: 3,
            duration_s: 3.0,
            rate_hz: 1000.0,
            record_wrench: true,
            seed: 0x00c0_ffee,
            guidance: "gsmc",
            error_scale: 1.0,
            estimate_error_m: None,
        }
    }
}

/// xorshift64*: deterministic and dependency-free (the trace benchmark's noise too).
pub(crate) struct Rng(pub u64);

impl Rng {
    /// Uniform in [0, 1).
    pub(crate) fn unit(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// −1 or +1.
    fn sign(&mut self) -> f64 {
        if self.unit() < 0.5 {
            -1.0
        } else {
            1.0
        }
    }
}

/// Unit S-curve of MATH.md section 4 over `duration_s`.
fn s_curve(t_s: f64, duration_s: f64) -> f64 {
    if t_s <= 0.0 {
        return 0.0;
    }
    if t_s >= duration_s {
        return 1.0;
    }
    let a = 4.5 / (duration_s * duration_s);
    let third = duration_s / 3.0;
    if t_s < third {
        0.5 * a * t_s * t_s
    } else if t_s < 2.0 * third {
        0.25 + a * third * (t_s - third)
    } else {
        let left = duration_s - t_s;
        1.0 - 0.5 * a * left * left
    }
}

fn quaternion_product(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// Quaternion of R = Rx(φ)·Ry(θ)·Rz(ψ) (Euler 1-2-3).
fn quaternion_euler123(angles_rad: [f64; 3]) -> [f64; 4] {
    let [phi, theta, psi] = angles_rad.map(|a| a / 2.0);
    let qx = [phi.cos(), phi.sin(), 0.0, 0.0];
    let qy = [theta.cos(), 0.0, theta.sin(), 0.0];
    let qz = [psi.cos(), 0.0, 0.0, psi.sin()];
    quaternion_product(quaternion_product(qx, qy), qz)
}

/// Initial position of vehicle `k` (from 0), m.
fn initial_m(k: usize) -> [f64; 3] {
    let k = k as f64;
    [-k, -k, 0.0]
}

/// Desired offset of vehicle `k` in the formation frame, m (the paper's Table 1 for 0..3).
fn offset_m(k: usize) -> [f64; 3] {
    match k {
        0 => [0.0, 0.0, 0.0],
        1 => [std::f64::consts::SQRT_2, -std::f64::consts::SQRT_2, 0.0],
        2 => [-2.0, 0.0, 0.0],
        _ => {
            let angle = k as f64;
            [2.5 * angle.cos(), 2.5 * angle.sin(), 0.0]
        }
    }
}

fn distance_m(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl SyntheticRun {
    /// Reference position of vehicle `k` at `t_s` (eq. 40 with the paper's t1 = 9, t2 = 3).
    fn reference_m(&self, k: usize, t_s: f64) -> [f64; 3] {
        let goal = [4.0, 6.0, 10.0];
        let start_f = initial_m(0);
        let start = initial_m(k);
        let offset = offset_m(k);
        let (s1, s2) = (s_curve(t_s, 9.0), s_curve(t_s, 3.0));
        std::array::from_fn(|a| {
            let z1 = goal[a] - start_f[a];
            let z2 = offset[a] - (start[a] - start_f[a]);
            start[a] + z1 * s1 + z2 * s2
        })
    }

    /// The trace text, header included.
    pub(crate) fn trace_csv(&self) -> String {
        let mut rng = Rng(self.seed | 1);
        // Its own sequence, so a run with a truth is the one without it but for the estimates.
        let mut estimate_rng = Rng((self.seed ^ 0x5eed) | 1);
        // t = 0, dt, ..., duration − dt: 12 s at 1 kHz is the paper's 12 000 steps.
        let steps = ((self.duration_s * self.rate_hz).round() as usize).max(1);
        let dt_s = 1.0 / self.rate_hz;
        let mut out = String::with_capacity(steps * usize::from(self.vehicles) * 300);
        out.push_str(
            "t_s,vehicle,x_m,y_m,z_m,vx_mps,vy_mps,vz_mps,qw,qx,qy,qz,wx_radps,wy_radps,wz_radps,\
             ref_x_m,ref_y_m,ref_z_m,ref_qw,ref_qx,ref_qy,ref_qz,cmd_x_m,cmd_y_m,cmd_z_m,\
             cmd_p1,cmd_p2,cmd_p3,force_x_n,force_y_n,force_z_n,torque_x_nm,torque_y_nm,\
             torque_z_nm,s1,s2,s3,s4,s5,s6",
        );
        out.push_str(if self.estimate_error_m.is_some() { ",true_x_m,true_y_m,true_z_m\n" } else { "\n" });
        let desired_rad = [20f64, 5.0, 10.0].map(f64::to_radians);
        for step in 0..steps {
            let t_s = step as f64 * dt_s;
            for k in 0..usize::from(self.vehicles) {
                let reference = self.reference_m(k, t_s);
                let next = self.reference_m(k, t_s + dt_s);
                let phase = k as f64;
                // Tracking error: millimetres, growing from 0 (Assumption 1).
                let error_m = 0.003 * self.error_scale * (1.0 - (-t_s).exp());
                let truth: [f64; 3] = std::array::from_fn(|a| {
                    reference[a]
                        + error_m * (std::f64::consts::TAU * 0.7 * t_s + phase + a as f64).sin()
                        + 1e-5 * (rng.unit() - 0.5)
                });
                let position: [f64; 3] = match self.estimate_error_m {
                    Some(estimate_m) => {
                        std::array::from_fn(|a| truth[a] + estimate_m * 2.0 * (estimate_rng.unit() - 0.5))
                    }
                    None => truth,
                };
                let velocity: [f64; 3] = std::array::from_fn(|a| (next[a] - reference[a]) / dt_s);
                let sigma = s_curve(t_s, 5.0);
                let ref_angles = desired_rad.map(|a| a * sigma);
                let wobble_rad = 0.3f64.to_radians() * self.error_scale * (1.0 - (-t_s).exp());
                let angles: [f64; 3] = std::array::from_fn(|a| {
                    ref_angles[a] + wobble_rad * (std::f64::consts::TAU * 3.0 * t_s + phase + a as f64).sin()
                });
                let q_ref = quaternion_euler123(ref_angles);
                let q = quaternion_euler123(angles);
                let _ = write!(out, "{t_s:.6},{}", k + 1);
                for value in position.iter().chain(&velocity) {
                    let _ = write!(out, ",{value:.6}");
                }
                for value in q.iter().chain(&[0.0, 0.0, 0.0]) {
                    let _ = write!(out, ",{value:.8}");
                }
                for value in reference.iter() {
                    let _ = write!(out, ",{value:.6}");
                }
                for value in q_ref.iter() {
                    let _ = write!(out, ",{value:.8}");
                }
                self.push_commands(&mut out, reference, &mut rng);
                if self.estimate_error_m.is_some() {
                    for value in truth {
                        let _ = write!(out, ",{value:.6}");
                    }
                }
                out.push('\n');
            }
        }
        out
    }

    /// A row's commands, wrench and sliding variable: the commands chatter about the
    /// reference at every step, the wrench about hover (empty cells without it).
    fn push_commands(&self, out: &mut String, reference: [f64; 3], rng: &mut Rng) {
        for value in reference.iter() {
            let _ = write!(out, ",{:.6}", value + 1.2 * rng.sign());
        }
        for _ in 0..3 {
            let _ = write!(out, ",{:.6}", 20.0 * rng.sign() + rng.unit());
        }
        if self.record_wrench {
            let gravity = [0.0, 0.0, 9.81];
            for g in gravity {
                let _ = write!(out, ",{:.6}", g + 1.3 * rng.sign());
            }
            for _ in 0..3 {
                let _ = write!(out, ",{:.6}", 0.26 * rng.sign());
            }
            for _ in 0..6 {
                let _ = write!(out, ",{:.6}", 1e-4 * (rng.unit() - 0.5));
            }
        } else {
            out.push_str(",,,,,,,,,,,,");
        }
    }

    /// The summary text, in the schema of [`crate::summary::Summary`].
    pub(crate) fn summary_json(&self) -> String {
        let n = usize::from(self.vehicles);
        let list = |f: &dyn Fn(usize) -> f64| (0..n).map(|k| format!("{}", f(k))).collect::<Vec<_>>().join(", ");
        let pairs = self.pairs_json(0.0);
        let finals = (0..n)
            .map(|k| {
                let p = self.reference_m(k, self.duration_s);
                format!("[{}, {}, {}]", p[0], p[1], p[2])
            })
            .collect::<Vec<_>>()
            .join(", ");
        let ids = (1..=n).map(|k| k.to_string()).collect::<Vec<_>>().join(", ");
        let saturation = if self.record_wrench { format!("[{}]", list(&|_| 0.0)) } else { "null".to_string() };
        let truth = match self.estimate_error_m {
            Some(_) => r#""true_shape_error_max_m": 0.0052, "true_shape_error_rms_m": 0.0018,"#,
            None => "",
        };
        format!(
            r#"{{
  "mission": "paper", "source": "synthetic",
  "settings": {{"guidance": "{guidance}", "actuators": "rotors", "switching": "sign",
               "duration_s": {duration}, "dt_s": {dt}, "integrator": "euler",
               "disturbance": "mission"}},
  "vehicle_ids": [{ids}],
  "t2_s": 3.0, "vehicle_radius_m": 0.5, "min_separation_limit_m": 0.8,
  "pairs": [{pairs}],
  "shape_error_max_m": 0.0061, "shape_error_rms_m": 0.0021, {truth}
  "position_error_rms_m": [{rms}], "position_error_max_m": [{max}],
  "attitude_error_rms_deg": [{att_rms}], "attitude_error_max_deg": [{att_max}],
  "final_position_m": [{finals}],
  "min_separation_m": {{"value": 1.16, "pair": [2, 3], "t_s": 1.2}},
  "command_total_variation_per_s": {{"position_m": [{tv_r}], "attitude_mrp": [{tv_p}]}},
  "rotor_saturation_fraction": {saturation},
  "extra_key_for_later": true
}}
"#,
            guidance = self.guidance,
            duration = self.duration_s,
            dt = 1.0 / self.rate_hz,
            pairs = pairs,
            rms = list(&|k| 0.002 + 0.0001 * k as f64),
            max = list(&|k| 0.003 + 0.0001 * k as f64),
            att_rms = list(&|k| 0.21 + 0.01 * k as f64),
            att_max = list(&|k| 0.3 + 0.01 * k as f64),
            tv_r = list(&|_| 2400.0),
            tv_p = list(&|_| 40000.0),
        )
    }

    /// The shape's pairs as `summary.json` lists them, each desired distance `added_m` longer
    /// than the vehicles fly it.
    fn pairs_json(&self, added_m: f64) -> String {
        let n = usize::from(self.vehicles);
        let mut pairs = Vec::new();
        for a in 0..n {
            for b in a + 1..n {
                if a == 0 || (a, b) == (1, 2) {
                    let d = distance_m(offset_m(a), offset_m(b)) + added_m;
                    pairs.push(format!(r#"{{"pair": [{}, {}], "desired_distance_m": {d}}}"#, a + 1, b + 1));
                }
            }
        }
        pairs.join(", ")
    }

    /// [`Self::summary_json`] of a mission of two legs: the first from 0 to `split_s` with the
    /// shape flown (shape from t2 = 3 s, shape error max 0.004 m, rms 0.002 m), the second from
    /// `split_s` to the end whose shape asks every pair `added_m` more than the vehicles fly
    /// (shape from `split_s` + 0.5 s, its shape error null: no samples).
    pub(crate) fn summary_json_two_legs(&self, split_s: f64, added_m: f64) -> String {
        let legs = format!(
            r#""legs": [
    {{"index": 0, "t_start_s": 0.0, "t_end_s": {split_s}, "shape_from_s": 3.0,
     "shape_error_max_m": 0.004, "shape_error_rms_m": 0.002, "pairs": [{first}]}},
    {{"index": 1, "t_start_s": {split_s}, "t_end_s": {end}, "shape_from_s": {from},
     "shape_error_max_m": null, "shape_error_rms_m": null, "pairs": [{second}]}}],
  "extra_key_for_later""#,
            end = self.duration_s,
            from = split_s + 0.5,
            first = self.pairs_json(0.0),
            second = self.pairs_json(added_m),
        );
        self.summary_json().replace(r#""extra_key_for_later""#, &legs)
    }

    /// Writes `trace.csv` and `summary.json` into `dir` (created if needed).
    pub(crate) fn write(&self, dir: &Path) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        std::fs::write(dir.join("trace.csv"), self.trace_csv())?;
        std::fs::write(dir.join("summary.json"), self.summary_json())
    }
}
