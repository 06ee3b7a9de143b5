//! The checks of a dataflow's deployment, made before anything starts: every machine's (and
//! the router's) Zenoh configuration file loads; the TLS files it names can be read and hold
//! PEM; the ones its endpoints need are named; and, when the dataflow names its router, the
//! router's access control lets each node do what its placement asks of it (publish its
//! outputs, subscribe to its inputs, declare its liveliness token, and what its operator's
//! protocol needs: endpoints, meta-training's queries, replies and tokens), judged for the
//! identity its machine presents: the common name of its client certificate.
//!
//! The access-control rules are read as Zenoh 1.x applies them at the router (ingress): an
//! explicit deny beats an explicit allow, which beats `default_permission`; a rule applies to a
//! key its key expression includes. Subjects are matched on `cert_common_names` only: a subject
//! that also names interfaces, usernames, link protocols or ids is taken to match (the check
//! cannot know which interface a machine will come in on).

use std::collections::BTreeMap;
use std::path::Path;

use gasflow_schemas::keys;
use serde::Deserialize;
use x509_parser::extensions::ParsedExtension;
use zenoh::key_expr::KeyExpr;

use super::model::{Dataflow, Diagnostic, Machine, ZenohSource};

/// The TLS settings that name files, under `transport/link/tls/`.
const TLS_FILES: [&str; 5] = [
    "root_ca_certificate",
    "listen_private_key",
    "listen_certificate",
    "connect_private_key",
    "connect_certificate",
];

/// Every problem of the deployment of `machine` (of every machine, and the router's own TLS
/// files, when `None`), at the `zenoh` setting of the machine (or of the router) it is about,
/// or at the placement of the node that would be denied. A machine's host holds only its own
/// key, so the check of one machine reads no other machine's files.
pub fn check(d: &Dataflow, machine: Option<&str>) -> Vec<Diagnostic> {
    let mut out = Vec::new();
    if let Some(name) = machine.filter(|m| !d.machines.contains_key(*m)) {
        let declared: Vec<&str> = d.machines.keys().map(String::as_str).collect();
        out.push(Diagnostic {
            pos: super::model::Pos { line: 1, column: 1 },
            message: format!(
                "the dataflow declares no machine `{name}` (machines: {})",
                if declared.is_empty() {
                    "none".into()
                } else {
                    declared.join(", ")
                }
            ),
        });
        return out;
    }
    let mut machines = BTreeMap::new();
    for m in d.machines.values() {
        if machine.is_some_and(|name| name != m.name) {
            continue;
        }
        if let Some(tls) = machine_tls(m, true, &mut out) {
            machines.insert(m.name.clone(), tls);
        }
    }
    let Some(router) = &d.router else {
        return out;
    };
    let Some(tls) = machine_tls(router, machine.is_none(), &mut out) else {
        return out;
    };
    for m in d.machines.values() {
        let Some(own) = machines.get(&m.name) else {
            continue;
        };
        let problems = [
            issuer_problem(
                (own, "connect_certificate"),
                &tls,
                "this machine's client certificate",
            ),
            issuer_problem(
                (&tls, "listen_certificate"),
                own,
                "the router's certificate",
            ),
        ];
        for problem in problems.into_iter().flatten() {
            out.push(Diagnostic {
                pos: m.pos,
                message: format!("machine `{}`: {problem}", m.name),
            });
        }
    }
    let Some(acl) = tls.acl else {
        return out;
    };
    let acl = match acl {
        Ok(acl) => acl,
        Err(e) => {
            out.push(Diagnostic {
                pos: router.pos,
                message: format!("the router's access_control cannot be read: {e}"),
            });
            return out;
        }
    };
    let file = router.zenoh.describe();
    for node in &d.nodes {
        let Some(machine) = node.machine.as_ref().filter(|m| machines.contains_key(*m)) else {
            continue;
        };
        let identity = machines[machine].identity();
        let who = match &identity {
            Some(cn) => format!("certificate common name `{cn}`"),
            None => "no client certificate".into(),
        };
        let mut asks = Vec::new();
        for (output, _) in &node.outputs {
            asks.push((
                Message::Put,
                keys::output(&d.name, &node.id, output),
                format!("publishing its output `{output}`"),
            ));
        }
        for input in &node.inputs {
            asks.push((
                Message::DeclareSubscriber,
                keys::output(&d.name, &input.upstream, &input.upstream_output),
                format!(
                    "subscribing to `{}/{}` (input `{}`)",
                    input.upstream, input.upstream_output, input.port
                ),
            ));
        }
        asks.push((
            Message::LivelinessToken,
            keys::liveliness(&d.name, &node.id),
            "declaring its liveliness token".into(),
        ));
        asks.push((
            Message::DeclareLivelinessSubscriber,
            keys::liveliness_all(&d.name),
            "watching the dataflow's liveliness".into(),
        ));
        asks.extend(protocol_asks(&d.name, node));
        for (message, key, what) in asks {
            if let Verdict::Deny(why) = acl.decide(message, identity.as_deref(), &key) {
                out.push(Diagnostic {
                    pos: node.pos,
                    message: format!(
                        "node `{}` on machine `{machine}` ({who}): the router's access control ({file}) denies {what}, key `{key}`: {why}",
                        node.id
                    ),
                });
            }
        }
    }
    out
}

/// What an operator asks of the router beyond its ports and its node token: its endpoints,
/// and meta-training's own protocol (the coordinator's lock, weights and task queries; a
/// worker's token, task endpoint and weight queries; operators/metatrain/README.md). A worker
/// instance's name is made at start (`<node>-<pid>-<random>`): one of that form is asked.
fn protocol_asks(dataflow: &str, node: &super::model::NodeDecl) -> Vec<(Message, String, String)> {
    let ask = |m: Message, key: String, what: &str| (m, key, what.to_string());
    let me = node.id.as_str();
    match node.operator.name {
        "fewshot/segment" => vec![ask(
            Message::DeclareQueryable,
            keys::rpc(dataflow, me, "predict"),
            "declaring its endpoint `rpc/predict`",
        )],
        "metatrain/coordinator" => {
            let lock = format!("{}/lock", keys::liveliness(dataflow, me));
            let weights = keys::rpc(dataflow, me, "weights");
            vec![
                ask(
                    Message::LivelinessQuery,
                    lock.clone(),
                    "looking for another coordinator",
                ),
                ask(Message::LivelinessToken, lock, "declaring its lock"),
                ask(
                    Message::DeclareQueryable,
                    weights.clone(),
                    "serving the weights",
                ),
                ask(
                    Message::Reply,
                    weights,
                    "answering the workers' weight requests",
                ),
                ask(
                    Message::DeclareLivelinessSubscriber,
                    keys::workers_all(dataflow, me),
                    "watching its workers",
                ),
                ask(
                    Message::Query,
                    keys::worker_task(dataflow, me, "worker-1-0000"),
                    "handing a task to a worker",
                ),
            ]
        }
        "metatrain/worker" => {
            let Some(coordinator) = node
                .inputs
                .iter()
                .find(|i| i.port == "progress")
                .map(|i| i.upstream.as_str())
            else {
                return Vec::new();
            };
            let instance = format!("{me}-1-0000");
            let task = keys::worker_task(dataflow, coordinator, &instance);
            vec![
                ask(
                    Message::LivelinessToken,
                    keys::worker(dataflow, coordinator, &instance),
                    "announcing itself to its coordinator",
                ),
                ask(
                    Message::DeclareQueryable,
                    task.clone(),
                    "declaring its task endpoint",
                ),
                ask(Message::Reply, task, "answering tasks"),
                ask(
                    Message::Query,
                    keys::rpc(dataflow, coordinator, "weights"),
                    "fetching the weights",
                ),
                ask(
                    Message::LivelinessQuery,
                    keys::liveliness(dataflow, coordinator),
                    "checking that its coordinator is alive",
                ),
            ]
        }
        _ => Vec::new(),
    }
}

/// The problems of one Zenoh configuration file (`gasflow router` checks its own with it).
pub fn config_problems(name: &str, path: &Path) -> Vec<String> {
    let machine = Machine {
        name: name.to_string(),
        zenoh: ZenohSource::File(path.to_path_buf()),
        pos: Default::default(),
    };
    let mut out = Vec::new();
    if let Some(MachineTls {
        acl: Some(Err(e)), ..
    }) = machine_tls(&machine, true, &mut out)
    {
        out.push(Diagnostic {
            pos: machine.pos,
            message: format!("its access_control cannot be read: {e}"),
        });
    }
    out.into_iter().map(|d| d.message).collect()
}

/// What a machine's configuration file says about TLS and access control.
struct MachineTls {
    /// Its certificates that could be read, by setting name, with their file.
    certs: BTreeMap<&'static str, (String, Cert)>,
    /// Its `access_control`, when enabled.
    acl: Option<Result<Acl, String>>,
}

/// Loads a machine's configuration and, with `files`, checks its TLS files; `None` (with the
/// problems in `out`) when it cannot be loaded.
fn machine_tls(m: &Machine, files: bool, out: &mut Vec<Diagnostic>) -> Option<MachineTls> {
    let ZenohSource::File(path) = &m.zenoh else {
        return Some(MachineTls {
            certs: BTreeMap::new(),
            acl: None,
        });
    };
    let mut error = |message: String| {
        out.push(Diagnostic {
            pos: m.pos,
            message: format!("machine `{}`: {message}", m.name),
        })
    };
    let config = match zenoh::Config::from_file(path) {
        Ok(c) => c,
        Err(e) => {
            error(format!(
                "cannot load the Zenoh configuration {}: {e}",
                path.display()
            ));
            return None;
        }
    };
    let get = |key: &str| -> Option<serde_json::Value> {
        config
            .get_json(key)
            .ok()
            .and_then(|j| serde_json::from_str(&j).ok())
            .filter(|v: &serde_json::Value| !v.is_null())
    };
    let endpoints = |key: &str| -> Vec<String> {
        get(key)
            .and_then(|v| serde_json::from_value::<EndpointList>(v).ok())
            .map(EndpointList::into_vec)
            .unwrap_or_default()
    };
    let listen_tls = endpoints("listen/endpoints")
        .iter()
        .any(|e| e.starts_with("tls/"));
    let connect_tls = endpoints("connect/endpoints")
        .iter()
        .any(|e| e.starts_with("tls/"));
    let mtls = get("transport/link/tls/enable_mtls").and_then(|v| v.as_bool()) == Some(true);
    let file_of = |name: &str| {
        get(&format!("transport/link/tls/{name}")).and_then(|v| v.as_str().map(str::to_string))
    };
    let mut needed: Vec<(&str, &str)> = Vec::new();
    if files && listen_tls {
        needed.push(("listen_certificate", "it listens on a tls/ endpoint"));
        needed.push(("listen_private_key", "it listens on a tls/ endpoint"));
        if mtls {
            needed.push((
                "root_ca_certificate",
                "enable_mtls: it checks its clients' certificates against it",
            ));
        }
    }
    if files && connect_tls && mtls {
        needed.push((
            "connect_certificate",
            "enable_mtls: it shows the router a certificate",
        ));
        needed.push((
            "connect_private_key",
            "enable_mtls: it shows the router a certificate",
        ));
    }
    for (name, why) in needed {
        if file_of(name).is_none() && get(&format!("transport/link/tls/{name}_base64")).is_none() {
            error(format!(
                "{} sets no transport.link.tls.{name} ({why})",
                path.display()
            ));
        }
    }
    let mut certs = BTreeMap::new();
    for name in TLS_FILES {
        let Some(file) = file_of(name) else { continue };
        let pem = match read_pem(Path::new(&file)) {
            Ok(pem) => pem,
            Err(e) => {
                if files {
                    error(format!(
                        "transport.link.tls.{name} in {}: {e} (make the test certificates with deploy/make-certs.sh)",
                        path.display()
                    ));
                }
                continue;
            }
        };
        if name.ends_with("private_key") {
            continue;
        }
        match Cert::parse(&pem) {
            Ok(cert) => {
                if let Some(problem) = cert.validity_problem() {
                    error(format!(
                        "transport.link.tls.{name} in {}: {file} {problem}: the other side refuses it; make a new one (deploy/make-certs.sh)",
                        path.display()
                    ));
                }
                certs.insert(name, (file, cert));
            }
            Err(e) => error(format!(
                "transport.link.tls.{name} in {}: {file}: {e}",
                path.display()
            )),
        }
    }
    let acl = match get("access_control") {
        Some(v) if v.get("enabled").and_then(|e| e.as_bool()) == Some(true) => {
            Some(serde_json::from_value::<Acl>(v).map_err(|e| e.to_string()))
        }
        _ => None,
    };
    Some(MachineTls { certs, acl })
}

impl MachineTls {
    /// The identity the machine shows the router: its client certificate's common name.
    fn identity(&self) -> Option<String> {
        self.certs
            .get("connect_certificate")
            .and_then(|(_, c)| c.common_name.clone())
    }
}

#[derive(Deserialize)]
#[serde(untagged)]
enum EndpointList {
    List(Vec<String>),
    PerMode(BTreeMap<String, Vec<String>>),
}

impl EndpointList {
    fn into_vec(self) -> Vec<String> {
        match self {
            EndpointList::List(l) => l,
            EndpointList::PerMode(m) => m.into_values().flatten().collect(),
        }
    }
}

fn read_pem(path: &Path) -> Result<Vec<u8>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    if !bytes.windows(11).any(|w| w == b"-----BEGIN ") {
        return Err(format!("{} holds no PEM block", path.display()));
    }
    Ok(bytes)
}

/// What the check reads of a certificate.
struct Cert {
    subject: String,
    issuer: String,
    /// Its subject key identifier, and the one of the key that signed it, when given.
    key_id: Option<Vec<u8>>,
    signer_key_id: Option<Vec<u8>>,
    common_name: Option<String>,
    not_before: x509_parser::time::ASN1Time,
    not_after: x509_parser::time::ASN1Time,
}

impl Cert {
    /// The first certificate of a PEM file.
    fn parse(pem: &[u8]) -> Result<Cert, String> {
        let (_, pem) = x509_parser::pem::parse_x509_pem(pem)
            .map_err(|e| format!("not a PEM certificate: {e}"))?;
        let cert = pem
            .parse_x509()
            .map_err(|e| format!("not an X.509 certificate: {e}"))?;
        let common_name = cert
            .subject()
            .iter_common_name()
            .next()
            .and_then(|cn| cn.as_str().ok())
            .map(str::to_string);
        let validity = cert.validity();
        let (mut key_id, mut signer_key_id) = (None, None);
        for ext in cert.extensions() {
            match ext.parsed_extension() {
                ParsedExtension::SubjectKeyIdentifier(k) => key_id = Some(k.0.to_vec()),
                ParsedExtension::AuthorityKeyIdentifier(a) => {
                    signer_key_id = a.key_identifier.as_ref().map(|k| k.0.to_vec())
                }
                _ => {}
            }
        }
        Ok(Cert {
            subject: cert.subject().to_string(),
            issuer: cert.issuer().to_string(),
            key_id,
            signer_key_id,
            common_name,
            not_before: validity.not_before,
            not_after: validity.not_after,
        })
    }

    /// "expired on ..." or "is not valid before ...", when it is not valid now.
    fn validity_problem(&self) -> Option<String> {
        let now = x509_parser::time::ASN1Time::now();
        if now > self.not_after {
            Some(format!("expired on {}", self.not_after))
        } else if now < self.not_before {
            Some(format!("is not valid before {}", self.not_before))
        } else {
            None
        }
    }
}

/// The certificate of `who`, made for `what`, against the CA `trusting` trusts: a line saying
/// why the TLS handshake will fail, when the issuer is not that CA.
fn issuer_problem(who: (&MachineTls, &str), trusting: &MachineTls, what: &str) -> Option<String> {
    let (file, cert) = who.0.certs.get(who.1)?;
    let (ca_file, ca) = trusting.certs.get("root_ca_certificate")?;
    let other_key = matches!((&cert.signer_key_id, &ca.key_id), (Some(a), Some(b)) if a != b);
    (cert.issuer != ca.subject || other_key).then(|| {
        let by = if cert.issuer == ca.subject { " (with another key)" } else { "" };
        format!(
            "{file} ({what}) was issued by `{}`{by}, but the other side trusts only `{}` ({ca_file}): the TLS handshake will fail; use certificates of one CA",
            cert.issuer, ca.subject
        )
    })
}

/// The message kinds whose permission the check asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Message {
    Put,
    DeclareSubscriber,
    Query,
    Reply,
    DeclareQueryable,
    LivelinessToken,
    LivelinessQuery,
    DeclareLivelinessSubscriber,
}

impl Message {
    fn name(self) -> &'static str {
        match self {
            Message::Put => "put",
            Message::DeclareSubscriber => "declare_subscriber",
            Message::Query => "query",
            Message::Reply => "reply",
            Message::DeclareQueryable => "declare_queryable",
            Message::LivelinessToken => "liveliness_token",
            Message::LivelinessQuery => "liveliness_query",
            Message::DeclareLivelinessSubscriber => "declare_liveliness_subscriber",
        }
    }
}

/// Zenoh's `access_control` section, as far as the check reads it.
#[derive(Debug, Deserialize)]
pub struct Acl {
    #[serde(default = "deny")]
    default_permission: String,
    #[serde(default)]
    rules: Vec<Rule>,
    #[serde(default)]
    subjects: Vec<Subject>,
    #[serde(default)]
    policies: Vec<Policy>,
}

fn deny() -> String {
    "deny".into()
}

#[derive(Debug, Deserialize)]
struct Rule {
    id: String,
    messages: Vec<String>,
    flows: Option<Vec<String>>,
    permission: String,
    key_exprs: Vec<String>,
}

#[derive(Debug, Deserialize)]
struct Subject {
    id: String,
    cert_common_names: Option<Vec<String>>,
}

#[derive(Debug, Deserialize)]
struct Policy {
    rules: Vec<String>,
    subjects: Vec<String>,
}

#[derive(Debug, PartialEq, Eq)]
pub enum Verdict {
    Allow,
    Deny(String),
}

impl Acl {
    /// What the router does with `message` on `key` coming in from a session whose client
    /// certificate has common name `identity`.
    pub fn decide(&self, message: Message, identity: Option<&str>, key: &str) -> Verdict {
        let Ok(key) = KeyExpr::new(key) else {
            return Verdict::Deny(format!("`{key}` is not a key expression"));
        };
        let subject_matches = |id: &str| {
            self.subjects.iter().any(|s| {
                s.id == id
                    && s.cert_common_names.as_ref().is_none_or(|names| {
                        identity.is_some_and(|cn| names.iter().any(|n| n == cn))
                    })
            })
        };
        let (mut allowed, mut denied) = (false, None);
        for policy in self
            .policies
            .iter()
            .filter(|p| p.subjects.iter().any(|s| subject_matches(s)))
        {
            for rule in self
                .rules
                .iter()
                .filter(|r| policy.rules.contains(&r.id))
                .filter(|r| r.messages.iter().any(|m| m == message.name()))
                .filter(|r| {
                    r.flows
                        .as_ref()
                        .is_none_or(|f| f.iter().any(|f| f == "ingress"))
                })
                .filter(|r| {
                    r.key_exprs
                        .iter()
                        .any(|k| KeyExpr::new(k.as_str()).is_ok_and(|k| k.includes(&key)))
                })
            {
                match rule.permission.as_str() {
                    "deny" => denied = Some(rule.id.clone()),
                    _ => allowed = true,
                }
            }
        }
        match (denied, allowed) {
            (Some(rule), _) => Verdict::Deny(format!("rule `{rule}`")),
            (None, true) => Verdict::Allow,
            (None, false) if self.default_permission == "allow" => Verdict::Allow,
            (None, false) => Verdict::Deny(format!(
                "no rule allows {} there (default_permission: deny)",
                message.name()
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn acl() -> Acl {
        serde_json::from_str(
            r#"{
              "enabled": true, "default_permission": "deny",
              "rules": [
                {"id": "frames", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
                 "key_exprs": ["gasflow/teach/camera/*"]},
                {"id": "no-forks", "messages": ["put"], "permission": "deny",
                 "key_exprs": ["gasflow/teach/camera/fork"]},
                {"id": "egress-only", "messages": ["put"], "flows": ["egress"], "permission": "allow",
                 "key_exprs": ["**"]}
              ],
              "subjects": [{"id": "edge", "cert_common_names": ["edge"]}, {"id": "anyone"}],
              "policies": [{"rules": ["frames", "no-forks"], "subjects": ["edge"]},
                           {"rules": ["egress-only"], "subjects": ["anyone"]}]
            }"#,
        )
        .unwrap()
    }

    #[test]
    fn an_allow_rule_lets_its_subject_publish_under_its_key_expression() {
        let acl = acl();
        assert_eq!(
            acl.decide(Message::Put, Some("edge"), "gasflow/teach/camera/frame"),
            Verdict::Allow
        );
    }

    #[test]
    fn other_identities_other_keys_and_egress_rules_fall_to_the_default() {
        let acl = acl();
        for (who, key) in [
            (Some("compute"), "gasflow/teach/camera/frame"),
            (None, "gasflow/teach/camera/frame"),
            (Some("edge"), "gasflow/teach/segment/mask"),
        ] {
            let v = acl.decide(Message::Put, who, key);
            assert!(
                matches!(&v, Verdict::Deny(w) if w.contains("default_permission")),
                "{who:?} {key}: {v:?}"
            );
        }
        // a rule for puts says nothing of subscriptions
        assert!(matches!(
            acl.decide(
                Message::DeclareSubscriber,
                Some("edge"),
                "gasflow/teach/camera/frame"
            ),
            Verdict::Deny(_)
        ));
    }

    #[test]
    fn an_explicit_deny_beats_an_allow() {
        let v = acl().decide(Message::Put, Some("edge"), "gasflow/teach/camera/fork");
        assert_eq!(v, Verdict::Deny("rule `no-forks`".into()));
    }
}
