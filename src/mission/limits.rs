//! `[limits]`: the envelope a mission's reference must stay in, as show and autopilot
//! software certify it before flight (Skybrush's show validation; PX4's and QGroundControl's
//! geofences): altitude, speed, acceleration, angular rate, and a geofence, either an
//! axis-aligned box or a vertical prism over a polygon, in the mission frame (ENU).

use nalgebra::{Vector2, Vector3};

/// The limits of a mission's reference; `None`: no limit.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Limits {
    /// Highest reference altitude (`z`, mission frame), m.
    pub max_altitude_m: Option<f64>,
    /// Largest reference speed `|ṙ|`, m/s.
    pub max_speed_mps: Option<f64>,
    /// Largest reference acceleration `|r̈|`, m/s².
    pub max_acceleration_mps2: Option<f64>,
    /// Largest reference body rate `|ω|`, deg/s.
    pub max_angular_rate_degps: Option<f64>,
    /// Where every vehicle's reference position must stay.
    pub geofence: Option<Geofence>,
}

impl Limits {
    /// True when no limit is set.
    pub fn is_none(&self) -> bool {
        *self == Limits::default()
    }
}

/// A region of the mission frame the references must stay inside.
#[derive(Debug, Clone, PartialEq)]
pub enum Geofence {
    /// `min_m ≤ r ≤ max_m` componentwise.
    Box {
        /// The box's lowest corner, m.
        min_m: Vector3<f64>,
        /// The box's highest corner, m.
        max_m: Vector3<f64>,
    },
    /// Inside the polygon (east, north), and `floor_m ≤ z ≤ ceiling_m`.
    Polygon {
        /// The vertices in order (either sense), m; at least three, a simple polygon.
        vertices_m: Vec<Vector2<f64>>,
        /// Lowest altitude, m.
        floor_m: f64,
        /// Highest altitude, m.
        ceiling_m: f64,
    },
}

impl Geofence {
    /// How far `p` is outside the fence, m: 0 inside or on it, else the distance to the
    /// nearest point of it (for a box the Euclidean distance; for a prism the larger of the
    /// horizontal distance to the polygon and the vertical distance to the slab).
    pub fn outside_by_m(&self, p: &Vector3<f64>) -> f64 {
        match self {
            Geofence::Box { min_m, max_m } => {
                let below = (min_m - p).sup(&Vector3::zeros());
                let above = (p - max_m).sup(&Vector3::zeros());
                (below + above).norm()
            }
            Geofence::Polygon { vertices_m, floor_m, ceiling_m } => {
                let horizontal = Vector2::new(p.x, p.y);
                let out_h =
                    if contains(vertices_m, &horizontal) { 0.0 } else { distance_to_edges(vertices_m, &horizontal) };
                let out_v = (floor_m - p.z).max(p.z - ceiling_m).max(0.0);
                out_h.max(out_v)
            }
        }
    }
}

/// Even-odd rule (a point on an edge counts as inside, within rounding).
fn contains(vertices: &[Vector2<f64>], p: &Vector2<f64>) -> bool {
    let mut inside = false;
    for (a, b) in edges(vertices) {
        if (a.y > p.y) != (b.y > p.y) {
            let x_cross = a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x);
            if p.x < x_cross {
                inside = !inside;
            }
        }
    }
    inside || distance_to_edges(vertices, p) < 1e-12
}

fn distance_to_edges(vertices: &[Vector2<f64>], p: &Vector2<f64>) -> f64 {
    edges(vertices)
        .map(|(a, b)| {
            let ab = b - a;
            let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
            (p - (a + ab * t)).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

fn edges(vertices: &[Vector2<f64>]) -> impl Iterator<Item = (Vector2<f64>, Vector2<f64>)> + '_ {
    (0..vertices.len()).map(move |k| (vertices[k], vertices[(k + 1) % vertices.len()]))
}

/// True when two edges of the polygon that are not neighbours cross or touch (the polygon is
/// not simple), or two neighbours fold back onto each other.
pub(super) fn self_intersects(vertices: &[Vector2<f64>]) -> bool {
    let n = vertices.len();
    let cross = |o: Vector2<f64>, a: Vector2<f64>, b: Vector2<f64>| (a - o).perp(&(b - o));
    let segments_meet = |(p1, p2): (Vector2<f64>, Vector2<f64>), (q1, q2): (Vector2<f64>, Vector2<f64>)| {
        let d1 = cross(q1, q2, p1);
        let d2 = cross(q1, q2, p2);
        let d3 = cross(p1, p2, q1);
        let d4 = cross(p1, p2, q2);
        d1 * d2 <= 0.0 && d3 * d4 <= 0.0
    };
    let edge = |k: usize| (vertices[k], vertices[(k + 1) % n]);
    (0..n).any(|i| (i + 2..n).filter(|&j| !(i == 0 && j == n - 1)).any(|j| segments_meet(edge(i), edge(j))))
}

/// Twice the polygon's signed area (shoelace), m².
pub(super) fn doubled_area(vertices: &[Vector2<f64>]) -> f64 {
    edges(vertices).map(|(a, b)| a.perp(&b)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Vec<Vector2<f64>> {
        vec![Vector2::new(0.0, 0.0), Vector2::new(10.0, 0.0), Vector2::new(10.0, 10.0), Vector2::new(0.0, 10.0)]
    }

    #[test]
    fn a_box_measures_the_distance_outside_it() {
        let fence = Geofence::Box { min_m: Vector3::new(-1.0, -1.0, 0.0), max_m: Vector3::new(1.0, 1.0, 5.0) };
        assert_eq!(fence.outside_by_m(&Vector3::new(0.5, 0.0, 2.0)), 0.0);
        assert!((fence.outside_by_m(&Vector3::new(1.5, 0.0, 2.0)) - 0.5).abs() < 1e-15);
        assert!((fence.outside_by_m(&Vector3::new(4.0, 5.0, 2.0)) - 5.0).abs() < 1e-12);
        assert!((fence.outside_by_m(&Vector3::new(0.0, 0.0, -0.25)) - 0.25).abs() < 1e-15);
    }

    #[test]
    fn a_prism_measures_horizontal_and_vertical_excursions() {
        let fence = Geofence::Polygon { vertices_m: square(), floor_m: 0.0, ceiling_m: 20.0 };
        assert_eq!(fence.outside_by_m(&Vector3::new(5.0, 5.0, 10.0)), 0.0);
        assert_eq!(fence.outside_by_m(&Vector3::new(10.0, 5.0, 10.0)), 0.0, "on an edge is inside");
        assert!((fence.outside_by_m(&Vector3::new(10.5, 5.0, 10.0)) - 0.5).abs() < 1e-12);
        assert!((fence.outside_by_m(&Vector3::new(5.0, 5.0, 21.0)) - 1.0).abs() < 1e-12);
        // An L-shaped fence: the notch is outside.
        let l = vec![
            Vector2::new(0.0, 0.0),
            Vector2::new(10.0, 0.0),
            Vector2::new(10.0, 4.0),
            Vector2::new(4.0, 4.0),
            Vector2::new(4.0, 10.0),
            Vector2::new(0.0, 10.0),
        ];
        let fence = Geofence::Polygon { vertices_m: l, floor_m: 0.0, ceiling_m: 20.0 };
        assert!((fence.outside_by_m(&Vector3::new(6.0, 6.0, 1.0)) - 2.0).abs() < 1e-12);
        assert_eq!(fence.outside_by_m(&Vector3::new(2.0, 8.0, 1.0)), 0.0);
    }

    #[test]
    fn simple_and_crossed_polygons_are_told_apart() {
        assert!(!self_intersects(&square()));
        assert!((doubled_area(&square()) - 200.0).abs() < 1e-12);
        let bow_tie =
            vec![Vector2::new(0.0, 0.0), Vector2::new(10.0, 10.0), Vector2::new(10.0, 0.0), Vector2::new(0.0, 10.0)];
        assert!(self_intersects(&bow_tie));
    }
}
