//! The weighted-least-squares meshfree (WLSM) incompressible free-surface fluid of ferrox
//! (thesis Sec. 2.1): particles carry velocity and pressure, derivatives come from local
//! weighted quadratic fits, pressure from a semi-implicit projection with surface tension on
//! the free surface.

pub mod sim;
pub mod stencil;
pub mod surface;

pub use sim::{BodyForce, ForceContext, FluidParams, FluidSim, FluidState, PressurePreconditioner, StepReport, TimeStep, COLLISION_DISTANCE, COLLISION_RESTITUTION, FLUID, SSOR_DEFAULT_BLOCKS, SSOR_OMEGA, WALL};
pub use stencil::{lattice_number_density, weight, Consistency, NeighbourCache, StencilStats, Stencils, NEIGHBOUR_SKIN};
