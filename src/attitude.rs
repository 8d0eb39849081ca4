//! Attitude conventions (MATH.md section 1). The definitions live in the vehicle crate and
//! are re-exported here, so that both sides of the link use one rule for quaternions, MRP
//! branches and Euler angles ("use the same rule on both sides of the link").

pub use formation_sitl::attitude::*;
