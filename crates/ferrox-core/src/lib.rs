//! Shared core of ferrox: small fixed-size vector algebra, typed errors and Krylov solvers.
//!
//! Nothing in here knows about physics; the physics crates build on it.

pub mod amg;
pub mod cells;
pub mod error;
pub mod krylov;
pub mod lsq;
pub mod quat;
pub mod sparse;
pub mod vec3;

pub use error::{FerroxError, Result};
pub use vec3::{Mat3, Vec3};
