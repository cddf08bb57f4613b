//! ferrox-coupling: schemes that own a particle state's magnetic side and say, per step, what
//! is solved. `powder`: DEM spheres that are method-of-moments elements (thesis Ch. 4).

pub mod powder;

pub use powder::{GradientMethod, ParticleMagnet, PowderMagnetics, PowderState};
