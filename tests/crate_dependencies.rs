//! The allowed dependencies between the workspace's crates (docs/architecture.md), read from
//! `cargo metadata`: an operator crate never depends on another operator crate (operators meet
//! only through Zenoh), the shared libraries depend on no operator crate, and only the
//! `gasflow` binary carries command-line code (clap, indicatif).

use std::collections::BTreeMap;
use std::path::Path;

/// The crates under `operators/` that are shared libraries, not operators. Every other crate
/// under `operators/` is an operator crate.
const SHARED_UNDER_OPERATORS: [&str; 4] = [
    "gasflow-node",
    "gasflow-hand",
    "gasflow-sim",
    "gasflow-fewshot",
];

/// Command-line crates that only the binary may use.
const CLI_CRATES: [&str; 2] = ["clap", "indicatif"];

struct Crate {
    under_operators: bool,
    /// Normal (not dev, not build) dependencies, by crate name.
    deps: Vec<String>,
}

fn workspace() -> BTreeMap<String, Crate> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::process::Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(root)
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("metadata is JSON");
    let operators = root.join("operators");
    meta["packages"]
        .as_array()
        .expect("packages")
        .iter()
        .map(|p| {
            let manifest = Path::new(p["manifest_path"].as_str().expect("manifest_path"));
            let deps = p["dependencies"]
                .as_array()
                .expect("dependencies")
                .iter()
                .filter(|d| d["kind"].is_null())
                .map(|d| d["name"].as_str().expect("name").to_string())
                .collect();
            let name = p["name"].as_str().expect("name").to_string();
            let krate = Crate {
                under_operators: manifest.starts_with(&operators),
                deps,
            };
            (name, krate)
        })
        .collect()
}

#[test]
fn operator_crates_meet_only_through_zenoh() {
    let crates = workspace();
    let is_operator =
        |name: &str| crates[name].under_operators && !SHARED_UNDER_OPERATORS.contains(&name);
    assert!(is_operator("gasflow-grasp") && is_operator("gasflow-execute"));
    let mut wrong = Vec::new();
    for (name, krate) in &crates {
        if name == "gasflow" {
            continue; // the binary wires every operator into its registry
        }
        for dep in krate
            .deps
            .iter()
            .filter(|d| crates.contains_key(d.as_str()))
        {
            if is_operator(dep) {
                wrong.push(format!("{name} depends on the operator crate {dep}"));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "operators meet only through Zenoh (docs/architecture.md):\n{}",
        wrong.join("\n")
    );
}

#[test]
fn only_the_binary_carries_command_line_code() {
    let crates = workspace();
    let wrong: Vec<String> = crates
        .iter()
        .filter(|(name, _)| *name != "gasflow")
        .flat_map(|(name, krate)| {
            krate
                .deps
                .iter()
                .filter(|d| CLI_CRATES.contains(&d.as_str()))
                .map(move |d| format!("{name} depends on {d}"))
        })
        .collect();
    assert!(
        wrong.is_empty(),
        "CLI verbs, their arguments and progress bars live in the gasflow binary (src/cli, src/bench):\n{}",
        wrong.join("\n")
    );
}
