//! Every operator gasflow knows, by the name a dataflow uses.

use gasflow_node::OperatorSpec;

pub const OPERATORS: &[&OperatorSpec] = &[
    &gasflow_camera::graspnet_operator::SPEC,
    &gasflow_camera::part_mask_operator::SPEC,
    &gasflow_execute::ros2_operator::SPEC,
    &gasflow_execute::sim_operator::SPEC,
    &gasflow_segment::segment_operator::SPEC,
    &gasflow_grasp::planner_operator::SPEC,
    &gasflow_metatrain::coordinator_operator::SPEC,
    &gasflow_metatrain::worker_operator::SPEC,
    &gasflow_record::files_operator::SPEC,
    &gasflow_teach::simulated_operator::SPEC,
    &gasflow_teach::web_operator::SPEC,
];

pub fn find(name: &str) -> Option<&'static OperatorSpec> {
    OPERATORS.iter().copied().find(|s| s.name == name)
}

pub fn names() -> String {
    OPERATORS
        .iter()
        .map(|s| s.name)
        .collect::<Vec<_>>()
        .join(", ")
}
