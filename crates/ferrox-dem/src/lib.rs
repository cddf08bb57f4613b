//! ferrox-dem: the discrete element method for spheres (thesis Sec. 2.3).
//!
//! Linear spring-dashpot contacts with tangential history and a Coulomb limit, rotation and
//! orientation quaternions, walls, a Verlet neighbour list over a cell list, velocity-Verlet
//! time stepping, bed preparation (random insertion, settling, compression).

pub mod contact;
pub mod particles;
pub mod prep;
pub mod sim;
pub mod walls;

pub use contact::ContactModel;
pub use particles::Particles;
pub use sim::{DemState, ExternalLoads, Simulation};
pub use walls::{Wall, WallShape};
