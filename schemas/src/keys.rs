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
        assert!(is_valid_name("scene_0000-a"));
        assert!(!is_valid_name("a/b") && !is_valid_name("*") && !is_valid_name(""));
    }
}
