//! The vehicle: the simulated plant, the controllers' model, disturbances and
//! discretization.

pub mod control_model;
pub mod discretize;
pub mod disturbance;
pub mod plant;
pub mod process;
pub mod rk4;
pub mod state;

pub use control_model::{ControlModel, ControlModelParameters, CoupledParameters, ModelStructure};
pub use discretize::{DiscreteModel, Discretization, LinearModel, discretize};
pub use disturbance::{Disturbance, DisturbanceParameters, DisturbanceSample};
pub use plant::{InputLimits, Plant, PlantForces, PlantParameters};
pub use process::ProcessModel;
pub use state::{Diverged, InputVector, StateMatrix, StateVector, state_difference, wrap_angle};
