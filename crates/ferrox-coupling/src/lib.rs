//! ferrox-coupling: schemes that own a particle state's magnetic side and say, per step, what
//! is solved. `powder`: DEM spheres that are method-of-moments elements (thesis Ch. 4);
//! `ferrofluid`: WLSM fluid particles that are cube elements (thesis Ch. 3).

pub mod ferrofluid;
pub mod powder;

pub use ferrofluid::{force_check, force_on_magnets, FerrofluidMagnetics, FerrofluidMagneticsState, FluidMagneticSolve, ForceCheck, ForceModel, Formulation};
pub use powder::{GradientMethod, ParticleMagnet, PowderMagnetics, PowderState};
