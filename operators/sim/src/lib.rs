//! gasflow's grasp simulator, the judge of the planner's grasps on ground truth:
//!
//! - [`mesh`]: part-labelled triangle meshes and the shapes of the synthetic scenes;
//! - [`synthetic_scene`]: small generated test scenes (table, part-labelled objects, a camera,
//!   ray-cast depth and labels) for the planner's tests and `gasflow bench grasp`;
//! - [`trial`]: a grasp's trial against the true meshes: the Panda hand collision-free, the
//!   pads closing on the target part, the contacts in force closure.
//!
//! Used by `execute/sim` and the grasp benchmark; it knows nothing of the planner.

pub mod mesh;
pub mod synthetic_scene;
pub mod trial;

pub use mesh::MeshObject;
pub use trial::{SimError, SimOutcome, SimScene, TargetPart};
