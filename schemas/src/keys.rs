//! Zenoh key-expression layout. Dataflow names, node ids and port names are restricted to
//! `[A-Za-z0-9_-]` so that they are always a single, literal key chunk.

/// Data published by `node` on `output`: `gasflow/<dataflow>/<node>/<output>`.
pub fn output(dataflow: &str, node: &str, output: &str) -> String {
    format!("gasflow/{dataflow}/{node}/{output}")
}

/// A request/response endpoint of `node`: `gasflow/<dataflow>/<node>/rpc/<name>`.
pub fn rpc(dataflow: &str, node: &str, name: &str) -> String {
    format!("gasflow/{dataflow}/{node}/rpc/{name}")
}

/// The liveliness token a running node declares: `gasflow/<dataflow>/<node>`.
pub fn liveliness(dataflow: &str, node: &str) -> String {
    format!("gasflow/{dataflow}/{node}")
}

/// All liveliness tokens of a dataflow.
pub fn liveliness_all(dataflow: &str) -> String {
    format!("gasflow/{dataflow}/*")
}

/// The node id in a liveliness key of `dataflow`, if it is one.
pub fn node_of_liveliness<'a>(dataflow: &str, key: &'a str) -> Option<&'a str> {
    key.strip_prefix("gasflow/")?
        .strip_prefix(dataflow)?
        .strip_prefix('/')
        .filter(|n| !n.contains('/'))
}

/// The liveliness token of one worker instance of distributed meta-training, under its
/// coordinator: `gasflow/<dataflow>/<coordinator>/workers/<instance>` (two chunks below the
/// node, so node liveliness watches never see it).
pub fn worker(dataflow: &str, coordinator: &str, instance: &str) -> String {
    format!("gasflow/{dataflow}/{coordinator}/workers/{instance}")
}

/// All worker tokens of a coordinator.
pub fn workers_all(dataflow: &str, coordinator: &str) -> String {
    worker(dataflow, coordinator, "*")
}

/// The task endpoint of one worker instance: its token's key + `/rpc/task`.
pub fn worker_task(dataflow: &str, coordinator: &str, instance: &str) -> String {
    format!("{}/rpc/task", worker(dataflow, coordinator, instance))
}

/// The worker instance in a worker token's key, if it is one.
pub fn instance_of_worker<'a>(dataflow: &str, coordinator: &str, key: &'a str) -> Option<&'a str> {
    key.strip_prefix(&worker(dataflow, coordinator, ""))
        .filter(|n| !n.is_empty() && !n.contains('/'))
}

/// Whether `name` may be used as a dataflow name, node id or port name.
pub fn is_valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout() {
        assert_eq!(
            output("teach", "camera", "frame"),
            "gasflow/teach/camera/frame"
        );
        assert_eq!(
            rpc("teach", "segment", "predict"),
            "gasflow/teach/segment/rpc/predict"
        );
        assert_eq!(
            node_of_liveliness("teach", &liveliness("teach", "camera")),
            Some("camera")
        );
        assert_eq!(node_of_liveliness("teach", "gasflow/other/camera"), None);
        let w = worker("metatrain", "coordinator", "w-1");
        assert_eq!(w, "gasflow/metatrain/coordinator/workers/w-1");
        assert_eq!(node_of_liveliness("metatrain", &w), None);
        assert_eq!(
            instance_of_worker("metatrain", "coordinator", &w),
            Some("w-1")
        );
        assert_eq!(
            worker_task("metatrain", "coordinator", "w-1"),
            "gasflow/metatrain/coordinator/workers/w-1/rpc/task"
        );
        assert!(is_valid_name("scene_0000-a"));
        assert!(!is_valid_name("a/b") && !is_valid_name("*") && !is_valid_name(""));
    }
}
