//! The trace CSV shared by `simulate` and `fly` (one row per vehicle per step, the column
//! order of issue 2), written through a buffered writer so a 36 000-row run costs
//! milliseconds. Force, torque and `s` cells are left empty where the writer does not know
//! them (a companion in flight cannot measure the wrench).

use std::io::{self, Write};

use formation_sitl::plant::{RigidBodyState, Wrench};
use nalgebra::Vector6;

use crate::guidance::Command;
use crate::shaper::Reference;

/// Header of `trace.csv`.
pub const TRACE_HEADER: &str = "t_s,vehicle,x_m,y_m,z_m,vx_mps,vy_mps,vz_mps,qw,qx,qy,qz,wx_radps,wy_radps,wz_radps,ref_x_m,ref_y_m,ref_z_m,ref_qw,ref_qx,ref_qy,ref_qz,cmd_x_m,cmd_y_m,cmd_z_m,cmd_p1,cmd_p2,cmd_p3,force_x_n,force_y_n,force_z_n,torque_x_nm,torque_y_nm,torque_z_nm,s1,s2,s3,s4,s5,s6";

/// One row of the trace.
#[derive(Debug, Clone, Copy)]
pub struct TraceRow<'a> {
    /// Mission time.
    pub t_s: f64,
    /// Vehicle id (from 1).
    pub vehicle: u8,
    /// Measured state.
    pub state: &'a RigidBodyState,
    /// Reference at `t_s`.
    pub reference: &'a Reference,
    /// Command sent at `t_s`.
    pub command: &'a Command,
    /// Control wrench applied (ground force, body torque), when known.
    pub wrench: Option<&'a Wrench>,
    /// Sliding variable, when known.
    pub sliding: Option<&'a Vector6<f64>>,
}

/// Writes trace rows to any writer (a `BufWriter<File>` in practice).
pub struct TraceWriter<W: Write> {
    out: W,
    rows: u64,
}

impl<W: Write> TraceWriter<W> {
    /// Writes the header.
    pub fn new(mut out: W) -> io::Result<Self> {
        writeln!(out, "{TRACE_HEADER}")?;
        Ok(Self { out, rows: 0 })
    }

    /// Appends one row. Numbers are written in Rust's shortest round-trip form, so the trace
    /// reads back to the exact `f64` that was simulated.
    pub fn write(&mut self, row: &TraceRow<'_>) -> io::Result<()> {
        let s = row.state;
        let r = row.reference;
        let q = s.attitude.quaternion();
        let rq = r.attitude.quaternion();
        let o = &mut self.out;
        write!(o, "{},{}", row.t_s, row.vehicle)?;
        for x in [s.position_m.x, s.position_m.y, s.position_m.z, s.velocity_mps.x, s.velocity_mps.y, s.velocity_mps.z] {
            write!(o, ",{x}")?;
        }
        for x in [q.w, q.i, q.j, q.k] {
            write!(o, ",{x}")?;
        }
        for x in s.angular_velocity_radps.iter() {
            write!(o, ",{x}")?;
        }
        for x in r.position_m.iter() {
            write!(o, ",{x}")?;
        }
        for x in [rq.w, rq.i, rq.j, rq.k] {
            write!(o, ",{x}")?;
        }
        for x in row.command.position_m.iter().chain(row.command.attitude_mrp.iter()) {
            write!(o, ",{x}")?;
        }
        match row.wrench {
            Some(w) => {
                for x in w.force_n.iter().chain(w.torque_nm.iter()) {
                    write!(o, ",{x}")?;
                }
            }
            None => o.write_all(b",,,,,,")?,
        }
        match row.sliding {
            Some(v) => {
                for x in v.iter() {
                    write!(o, ",{x}")?;
                }
            }
            None => o.write_all(b",,,,,,")?,
        }
        o.write_all(b"\n")?;
        self.rows += 1;
        Ok(())
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Flushes buffered rows to the underlying writer (so what was recorded is on disk).
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}
