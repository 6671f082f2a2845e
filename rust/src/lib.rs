//! bearingrs: bearing rigidity, bearing persistence and bearing-based formation control, after
//! Zhao & Zelazo, "Bearing-Based Formation Stabilization with Directed Interaction Topologies"
//! (IEEE CDC 2015). The modules hold the mathematics; `python` (feature "python") only converts
//! and validates at the Python boundary.

pub mod analysis;
pub mod assembly;
pub mod digraph_enum;
pub mod dynamics;
pub mod error;
pub mod exact;
pub mod exact_modular;
pub mod explore;
pub mod final_value;
pub mod formation;
pub mod generic;
pub mod generic_persistence;
pub mod inertia;
pub mod interrupt;
pub mod kernels;
pub mod leader_follower;
pub(crate) mod modular;
pub mod offload;
pub mod once;
pub mod ordering;
pub mod persistence_test;
pub mod rank;
pub mod reductions;
pub mod rng;
pub mod small_singular;
pub mod sparse_analysis;
pub mod sparse_llt;
pub mod sparse_persistence;
pub mod stability;
#[cfg(test)]
mod test_graphs;

#[cfg(feature = "python")]
mod python;

pub use error::{BearingError, Result};
pub use formation::Formation;
