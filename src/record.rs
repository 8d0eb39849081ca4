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
    line: Vec<u8>,
    floats: ryu::Buffer,
}

impl<W: Write> TraceWriter<W> {
    /// Writes the header.
    pub fn new(mut out: W) -> io::Result<Self> {
        writeln!(out, "{TRACE_HEADER}")?;
        Ok(Self { out, rows: 0, line: Vec::with_capacity(1024), floats: ryu::Buffer::new() })
    }

    /// Appends one row. Numbers are written in the shortest form that reads back to the
    /// same `f64` (ryu), so the trace holds exactly what was simulated; a non-finite value
    /// is written as `NaN` / `inf` / `-inf`.
    pub fn write(&mut self, row: &TraceRow<'_>) -> io::Result<()> {
        let s = row.state;
        let r = row.reference;
        let q = s.attitude.quaternion();
        let rq = r.attitude.quaternion();
        self.line.clear();
        push_float(&mut self.line, &mut self.floats, row.t_s);
        self.line.push(b',');
        // Writing into a Vec cannot fail; no per-row String.
        let _ = write!(self.line, "{}", row.vehicle);
        let columns = [
            s.position_m.x,
            s.position_m.y,
            s.position_m.z,
            s.velocity_mps.x,
            s.velocity_mps.y,
            s.velocity_mps.z,
            q.w,
            q.i,
            q.j,
            q.k,
            s.angular_velocity_radps.x,
            s.angular_velocity_radps.y,
            s.angular_velocity_radps.z,
            r.position_m.x,
            r.position_m.y,
            r.position_m.z,
            rq.w,
            rq.i,
            rq.j,
            rq.k,
            row.command.position_m.x,
            row.command.position_m.y,
            row.command.position_m.z,
            row.command.attitude_mrp.x,
            row.command.attitude_mrp.y,
            row.command.attitude_mrp.z,
        ];
        for x in columns {
            self.line.push(b',');
            push_float(&mut self.line, &mut self.floats, x);
        }
        match row.wrench {
            Some(w) => {
                for x in w.force_n.iter().chain(w.torque_nm.iter()) {
                    self.line.push(b',');
                    push_float(&mut self.line, &mut self.floats, *x);
                }
            }
            None => self.line.extend_from_slice(b",,,,,,"),
        }
        match row.sliding {
            Some(v) => {
                for x in v.iter() {
                    self.line.push(b',');
                    push_float(&mut self.line, &mut self.floats, *x);
                }
            }
            None => self.line.extend_from_slice(b",,,,,,"),
        }
        self.line.push(b'\n');
        self.out.write_all(&self.line)?;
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

/// Appends `x` in shortest round-trip form; ryu's output for non-finite values ("NaN",
/// "inf", "-inf") is what the report's reader and most CSV tools accept.
fn push_float(line: &mut Vec<u8>, buffer: &mut ryu::Buffer, x: f64) {
    line.extend_from_slice(buffer.format(x).as_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn row_has_forty_columns_and_round_trips_exactly() {
        let state = RigidBodyState::at_rest(Vector3::new(0.1, -2.0 / 3.0, 1e-300), UnitQuaternion::identity());
        let reference = Reference {
            position_m: Vector3::new(1.0, 2.0, 3.0),
            velocity_mps: Vector3::zeros(),
            acceleration_mps2: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            angular_velocity_radps: Vector3::zeros(),
            angular_acceleration_radps2: Vector3::zeros(),
        };
        let command = Command {
            position_m: Vector3::new(f64::NAN, 0.0, 0.0),
            attitude_mrp: Vector3::zeros(),
            sliding: Vector6::zeros(),
        };
        let mut writer = TraceWriter::new(Vec::new()).unwrap();
        writer
            .write(&TraceRow {
                t_s: 0.001,
                vehicle: 2,
                state: &state,
                reference: &reference,
                command: &command,
                wrench: None,
                sliding: None,
            })
            .unwrap();
        let text = String::from_utf8(writer.finish().unwrap()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0].split(',').count(), 40);
        let cells: Vec<&str> = lines[1].split(',').collect();
        assert_eq!(cells.len(), 40);
        assert_eq!(cells[0], "0.001");
        assert_eq!(cells[1], "2");
        assert_eq!(cells[3].parse::<f64>().unwrap(), -2.0 / 3.0);
        assert_eq!(cells[4].parse::<f64>().unwrap(), 1e-300);
        assert_eq!(cells[22], "NaN");
        assert!(cells[28..].iter().all(|c| c.is_empty()));
    }
}
