//! gasflow's grasp simulator, the judge of the planner's grasps on ground truth:
//!
//! - [`mesh`]: part-labelled triangle meshes and the shapes of the synthetic scenes;
//! - [`synthetic_scene`]: small generated test scenes (table, part-labelled objects, a camera,
//!   ray-cast depth and labels) for the planner's tests and `gasflow bench grasp`;
//! - [`trial`]: a grasp's trial against the true meshes: the Panda hand collision-free, the
//!   pads closing on the target part, the contacts in force closure.
//!
//! - [`graspnet_rules`]: a second, independent judge after GraspNet-1Billion's evaluation
//!   rules (box fingers against the sampled scene, empty grasps, contacts on the target object,
//!   force closure over the friction ladder).
//!
//! Used by `execute/sim` and the grasp benchmark; it knows nothing of the planner.

pub mod graspnet_rules;
pub mod mesh;
pub mod synthetic_scene;
pub mod trial;

pub use graspnet_rules::{GraspNetRules, RulesFailure, RulesOutcome};
pub use mesh::MeshObject;
pub use trial::{SimError, SimOutcome, SimScene, TargetPart};
