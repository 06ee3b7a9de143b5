//! Every registered operator documents exactly the params its params struct has, and
//! `gasflow operators` shows the defaults that struct fills in: the docs carry no default
//! values, so the two cannot drift.

use std::process::Command;

#[test]
fn every_operator_documents_exactly_its_params() {
    let wrong: Vec<_> = gasflow::registry::OPERATORS
        .iter()
        .filter_map(|s| s.defaults().err().map(|e| format!("{}: {e}", s.name)))
        .collect();
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn operators_shows_the_structs_defaults() {
    let out = Command::new(env!("CARGO_BIN_EXE_gasflow"))
        .args(["operators", "execute/sim"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8(out.stdout).unwrap();
    for line in [
        "    scene (path or list of paths, required, e.g. out/demo/graspnet/scenes/scene_0000): ",
        "    camera (kinect | realsense, default kinect): ",
        "    part (name, optional): ",
        "    friction (number, default 0.6): ",
        "    attempts (integer, default 1): ",
        "    safety (mapping (s, m), default below): ",
        "      workspace_min: [0.2, -0.4, 0.0]",
    ] {
        assert!(text.contains(line), "no `{line}` in\n{text}");
    }
}
