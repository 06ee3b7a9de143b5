//! `gasflow check`: one test per class of error, each asserting the exact
//! `FILE:LINE:COL: message` that a user sees.

mod common;

use std::path::Path;

use common::*;
use gasflow_node::{Operator, OperatorFuture, OperatorSpec, ParamsError, PortSpec, Ports};
use gasflow_schemas::MessageKind;

/// Runs `gasflow check` on `yaml`; returns (success, output with the temp path replaced by FILE).
fn check(yaml: &str) -> (bool, String) {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("df.yaml");
    std::fs::write(&file, yaml).unwrap();
    let out = gasflow().arg("check").arg(&file).output().unwrap();
    (
        out.status.success(),
        text(&out).replace(&file.display().to_string(), "FILE"),
    )
}

fn assert_error(yaml: &str, expected: &str) {
    let (ok, out) = check(yaml);
    assert!(!ok, "accepted:\n{yaml}");
    assert_line(&out, expected);
}

/// `out` holds the line `expected`.
fn assert_line(out: &str, expected: &str) {
    assert!(
        out.lines().any(|l| l == expected),
        "expected the line\n  {expected}\ngot\n{out}"
    );
}

const VALID: &str = "name: replay
nodes:
  - id: camera
    operator: camera/graspnet
    params: { scene: data/scenes/scene_0000, rate_hz: 2 }
  - id: record
    operator: record/files
    inputs: { frames: camera/frame }
    params: { dir: out/recorded }
";

#[test]
fn a_valid_dataflow_passes() {
    let (ok, out) = check(VALID);
    assert!(ok, "{out}");
    assert!(
        out.contains("FILE: ok (dataflow `replay`, 2 nodes)"),
        "{out}"
    );
}

/// A directory that looks like the repository to `gasflow check` (its folders linked), with
/// the deployment's test certificates in `secrets/pki` when `certificates`.
fn checkout(certificates: bool) -> tempfile::TempDir {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(root).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name();
        if name != "secrets" && name != "target" {
            std::os::unix::fs::symlink(entry.path(), dir.path().join(&name)).unwrap();
        }
    }
    if certificates {
        make_certs(&dir.path().join("secrets/pki"), &[]);
    }
    dir
}

/// `gasflow check` of files in a [`checkout`], relative to it.
fn check_in(dir: &Path, files: &[String]) -> (bool, String) {
    let out = gasflow()
        .current_dir(dir)
        .arg("check")
        .args(files)
        .output()
        .unwrap();
    (out.status.success(), text(&out))
}

#[test]
fn shipped_dataflows_pass() {
    let dir = checkout(true);
    let files: Vec<String> = std::fs::read_dir(dir.path().join("dataflows"))
        .unwrap()
        .map(|e| format!("dataflows/{}", e.unwrap().file_name().to_string_lossy()))
        .collect();
    assert!(!files.is_empty());
    let (ok, out) = check_in(dir.path(), &files);
    assert!(ok, "{out}");
}

#[test]
fn a_deployment_without_its_certificates_is_refused_with_what_to_do() {
    let dir = checkout(false);
    let (ok, out) = check_in(dir.path(), &["dataflows/teach-cloud-edge.yaml".into()]);
    assert!(!ok, "{out}");
    let expected = "dataflows/teach-cloud-edge.yaml:21:21: machine `compute`: transport.link.tls.root_ca_certificate in deploy/cloud-edge/compute.json5: cannot read secrets/pki/ca.pem: No such file or directory (os error 2) (make the test certificates with deploy/make-certs.sh)";
    assert_line(&out, &expected);
}

#[test]
fn a_certificate_of_another_ca_is_refused_before_the_handshake_would_fail() {
    let dir = checkout(true);
    let rogue = dir.path().join("rogue");
    make_certs(&rogue, &[]);
    for file in ["edge.pem", "edge.key"] {
        std::fs::copy(rogue.join(file), dir.path().join("secrets/pki").join(file)).unwrap();
    }
    let (ok, out) = check_in(dir.path(), &["dataflows/teach-cloud-edge.yaml".into()]);
    assert!(!ok, "{out}");
    let ca = |dir: &Path| {
        let pem = std::fs::read_to_string(dir.join("ca.pem")).unwrap();
        let out = std::process::Command::new("openssl")
            .args(["x509", "-noout", "-subject", "-nameopt", "RFC2253"])
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .and_then(|mut c| {
                use std::io::Write as _;
                c.stdin.take().unwrap().write_all(pem.as_bytes())?;
                c.wait_with_output()
            })
            .unwrap();
        String::from_utf8(out.stdout)
            .unwrap()
            .trim()
            .trim_start_matches("subject=")
            .to_string()
    };
    let (theirs, ours) = (ca(&rogue), ca(&dir.path().join("secrets/pki")));
    let expected = format!(
        "dataflows/teach-cloud-edge.yaml:20:18: machine `edge`: secrets/pki/edge.pem (this machine's client certificate) was issued by `{theirs}`, but the other side trusts only `{ours}` (secrets/pki/ca.pem): the TLS handshake will fail; use certificates of one CA"
    );
    assert_line(&out, &expected);
}

#[test]
fn an_expired_certificate_is_refused_with_its_date() {
    let dir = checkout(true);
    let mut params = rcgen::CertificateParams::new(vec!["edge".to_string()]).unwrap();
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "edge");
    params.not_before = rcgen::date_time_ymd(2020, 1, 1);
    params.not_after = rcgen::date_time_ymd(2021, 1, 1);
    let key = rcgen::KeyPair::generate().unwrap();
    let cert = params.self_signed(&key).unwrap();
    let pki = dir.path().join("secrets/pki");
    std::fs::write(pki.join("edge.pem"), cert.pem()).unwrap();
    std::fs::write(pki.join("edge.key"), key.serialize_pem()).unwrap();
    let (ok, out) = check_in(dir.path(), &["dataflows/teach-cloud-edge.yaml".into()]);
    assert!(!ok, "{out}");
    let prefix = "dataflows/teach-cloud-edge.yaml:20:18: machine `edge`: transport.link.tls.connect_certificate in deploy/cloud-edge/edge.json5: secrets/pki/edge.pem expired on ";
    assert!(
        out.lines().any(|l| l.starts_with(prefix)
            && l.contains("2021")
            && l.ends_with("the other side refuses it; make a new one (deploy/make-certs.sh)")),
        "expected a line starting\n  {prefix}\ngot\n{out}"
    );
}

#[test]
fn a_node_the_router_would_deny_is_refused_at_its_placement() {
    let dir = checkout(true);
    let shipped =
        std::fs::read_to_string(dir.path().join("dataflows/teach-cloud-edge.yaml")).unwrap();
    // segment moved to the robot's machine: the router lets `edge` publish no masks.
    let moved = shipped.replacen(
        "operator: fewshot/segment\n    machine: compute",
        "operator: fewshot/segment\n    machine: edge",
        1,
    );
    assert_ne!(moved, shipped);
    std::fs::write(dir.path().join("moved.yaml"), moved).unwrap();
    let (ok, out) = check_in(dir.path(), &["moved.yaml".into()]);
    assert!(!ok, "{out}");
    let expected = "moved.yaml:36:14: node `segment` on machine `edge` (certificate common name `edge`): the router's access control (deploy/cloud-edge/router.json5) denies publishing its output `mask`, key `gasflow/teach-ce/segment/mask`: no rule allows put there (default_permission: deny)";
    assert_line(&out, &expected);
}

#[test]
fn a_meta_training_protocol_key_the_router_would_deny_is_refused() {
    let dir = checkout(true);
    let router =
        std::fs::read_to_string(dir.path().join("deploy/cloud-edge/router.json5")).unwrap();
    // The rule that lets workers declare their task endpoints and answer on them, removed.
    let rule = "      { id: \"worker-tasks\", permission: \"allow\", flows: [\"ingress\"], messages: [\"declare_queryable\", \"reply\"],\n        key_exprs: [\"gasflow/metatrain/coordinator/workers/*/rpc/task\"] },\n";
    assert!(router.contains(rule));
    std::fs::write(dir.path().join("router.json5"), router.replace(rule, "")).unwrap();
    let shipped =
        std::fs::read_to_string(dir.path().join("dataflows/metatrain-cloud.yaml")).unwrap();
    let flow = shipped.replace("deploy/cloud-edge/router.json5", "router.json5");
    std::fs::write(dir.path().join("flow.yaml"), flow).unwrap();
    let (ok, out) = check_in(dir.path(), &["flow.yaml".into()]);
    assert!(!ok, "{out}");
    let denies = |what: &str| {
        format!(
            "node `worker` on machine `worker` (certificate common name `worker`): the router's access control (router.json5) denies {what}, key `gasflow/metatrain/coordinator/workers/worker-1-0000/rpc/task`: no rule allows"
        )
    };
    for what in ["declaring its task endpoint", "answering tasks"] {
        assert!(
            out.lines().any(|l| l.contains(&denies(what))),
            "expected a line with\n  {}\ngot\n{out}",
            denies(what)
        );
    }
    // The coordinator's side of the protocol is still allowed.
    assert!(!out.contains("node `coordinator`"), "{out}");
}

#[test]
fn compression_of_an_unknown_output_or_with_an_unknown_codec() {
    let with = |c: &str| {
        VALID.replace(
            "    operator: camera/graspnet\n",
            &format!("    operator: camera/graspnet\n    compression: {c}\n"),
        )
    };
    assert!(check(&with("{ frame: lz4 }")).0);
    assert_error(
        &with("{ frame: jpeg }"),
        "FILE:5:27: compression `jpeg` of output `frame`: expected one of none, lz4, zstd",
    );
    assert_error(
        &with("{ depth: zstd }"),
        "FILE:5:20: compression: node `camera` has no output `depth` (outputs: frame)",
    );
}

#[test]
fn yaml_syntax_error() {
    assert_error(
        "name: replay\nnodes:\n  - id: [camera\n",
        "FILE:4:1: YAML syntax error: while parsing a flow sequence, expected ',' or ']'",
    );
}

#[test]
fn unknown_operator() {
    assert_error(
        &VALID.replace("camera/graspnet", "camera/webcam"),
        "FILE:4:15: unknown operator `camera/webcam` (known operators: camera/graspnet, camera/part-mask, execute/ros2, execute/sim, fewshot/segment, grasp/planner, metatrain/coordinator, metatrain/worker, record/files, teach/simulated, teach/web; see `gasflow operators`)",
    );
}

#[test]
fn unknown_param() {
    assert_error(
        &VALID.replace("rate_hz: 2", "rate: 2"),
        "FILE:5:46: node `camera` (camera/graspnet): params: Unknown field `rate`, expected one of `scene`, `camera`, `rate_hz`, `loop`, or `frames`",
    );
}

#[test]
fn missing_param() {
    assert_error(
        &VALID.replace("{ dir: out/recorded }", "{ images: false }"),
        "FILE:9:13: node `record` (record/files): params: missing field `dir`",
    );
}

#[test]
fn mistyped_param() {
    assert_error(
        &VALID.replace("rate_hz: 2", "rate_hz: fast"),
        "FILE:5:55: node `camera` (camera/graspnet): params.rate_hz: invalid float literal",
    );
}

#[test]
fn input_wired_to_a_missing_node() {
    assert_error(
        &VALID.replace("camera/frame", "kamera/frame"),
        "FILE:8:23: input `frames` is wired to `kamera/frame`, but there is no node `kamera` (nodes: camera, record)",
    );
}

#[test]
fn input_wired_to_a_missing_output() {
    assert_error(
        &VALID.replace("camera/frame", "camera/depth"),
        "FILE:8:23: input `frames` is wired to `camera/depth`, but node `camera` has no output `depth` (outputs: frame)",
    );
}

#[test]
fn duplicate_node_id() {
    assert_error(
        &VALID.replace("id: record", "id: camera"),
        "FILE:6:9: duplicate node id `camera` (first defined at line 3)",
    );
}

#[test]
fn node_on_an_undeclared_machine() {
    let yaml = VALID
        .replace(
            "nodes:\n",
            "machines:\n  edge: { zenoh: { mode: peer } }\nnodes:\n",
        )
        .replace(
            "    operator: camera/graspnet\n",
            "    operator: camera/graspnet\n    machine: edge\n",
        )
        .replace(
            "    operator: record/files\n",
            "    operator: record/files\n    machine: cloud\n",
        );
    assert_error(
        &yaml,
        "FILE:11:14: node `record` is placed on undeclared machine `cloud` (declared machines: edge)",
    );
}

#[test]
fn unknown_field() {
    assert_error(
        &VALID.replace("    inputs:", "    input:"),
        "FILE:8:5: unknown field `input` in a node (expected one of: id, operator, machine, inputs, outputs, compression, params, description)",
    );
}

// Connected ports whose message kinds differ: the shipped operators cannot yet be wired that
// way (the only typed outputs are frames, and the only consumer takes anything), so this
// check is exercised with an operator registered for the test.
struct NeverRun;

impl Operator for NeverRun {
    fn run(self: Box<Self>, _node: gasflow_node::Node) -> OperatorFuture {
        Box::pin(async { Ok(()) })
    }
}

fn build_never_run(_: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    Ok(Box::new(NeverRun))
}

/// No params: an empty mapping.
#[derive(serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
struct NoParams {}

const MASK_CONSUMER: OperatorSpec = OperatorSpec {
    name: "test/mask-consumer",
    summary: "takes masks",
    inputs: Ports::Fixed {
        ports: &[PortSpec {
            name: "mask",
            kind: MessageKind::Mask,
            doc: "",
        }],
        required: &["mask"],
    },
    outputs: &[],
    params: &[],
    param_defaults: gasflow_node::param_defaults::<NoParams>,
    source: false,
    build: build_never_run,
};

#[test]
fn connected_ports_with_different_schemas() {
    let registry: &[&'static OperatorSpec] =
        &[&gasflow_camera::graspnet_operator::SPEC, &MASK_CONSUMER];
    let yaml = "name: x\nnodes:\n  - id: camera\n    operator: camera/graspnet\n    params: { scene: s }\n  - id: sink\n    operator: test/mask-consumer\n    inputs: { mask: camera/frame }\n";
    let err = gasflow::dataflow::parse(Path::new("FILE"), yaml, registry).unwrap_err();
    assert_eq!(
        err.to_string(),
        "FILE:8:21: input `mask` of node `sink` takes mask messages, but `camera/frame` carries frame messages"
    );
    let unwired = yaml.replace("    inputs: { mask: camera/frame }\n", "");
    let err = gasflow::dataflow::parse(Path::new("FILE"), &unwired, registry).unwrap_err();
    assert_eq!(
        err.to_string(),
        "FILE:6:7: node `sink` (test/mask-consumer) needs its input `mask` wired"
    );
}

#[test]
fn all_errors_are_reported_at_once() {
    let yaml = VALID
        .replace("camera/graspnet", "camera/webcam")
        .replace("id: record", "id: camera");
    let (ok, out) = check(&yaml);
    assert!(!ok);
    assert_eq!(
        out.lines().filter(|l| l.starts_with("FILE:")).count(),
        2,
        "{out}"
    );
}

/// Values that once panicked or hung at run time are `FILE:LINE:COL` errors from `check`.
#[test]
fn out_of_range_numbers_are_refused_before_anything_runs() {
    let (ok, out) =
        check(&VALID.replace("name: replay\n", "name: replay\nstartup_timeout_s: 1e30\n"));
    assert!(
        !ok && out.contains("FILE:2:20: startup_timeout_s: 1e30 is not a duration"),
        "{out}"
    );
    for rate in ["1e-30", "1e12", "-1"] {
        let (ok, out) = check(&VALID.replace("rate_hz: 2", &format!("rate_hz: {rate}")));
        assert!(
            !ok && out.contains("params.rate_hz must be 0 (as fast as possible) or between"),
            "{rate}: {out}"
        );
    }
    let planner = "name: plan
nodes:
  - id: camera
    operator: camera/graspnet
    params: { scene: data/scenes/scene_0000 }
  - id: truth
    operator: camera/part-mask
    inputs: { frame: camera/frame }
    params: { scene: data/scenes/scene_0000, kind: drill, part: grip }
  - id: planner
    operator: grasp/planner
    inputs: { frame: camera/frame, mask: truth/mask }
    params: { planner: { voxel_size: -1 } }
";
    assert_error(
        planner,
        "FILE:13:13: node `planner` (grasp/planner): params.planner: invalid configuration: voxel_size and coarse_voxel_size must be positive",
    );
}
