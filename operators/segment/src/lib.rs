//! The `fewshot/segment` operator: the few-shot learning library (`gasflow-fewshot`) in a
//! dataflow. It adapts a meta-checkpoint to each task's demonstrations as they arrive and
//! predicts the grasp area on every frame.

pub mod segment_operator;
