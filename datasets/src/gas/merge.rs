//! Joining the parts of a job array (`gasflow dataset gas --part I/N`) into one shard
//! directory: every part is checked against the others (same settings, same plan, each part
//! once), every planned shard against its part's record (present once, the recorded SHA-256),
//! before `manifest.json` is written.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::Part;
use super::shards::{
    MANIFEST_FORMAT, MANIFEST_NAME, Manifest, ShardEntry, read_manifest, sha256_file,
    write_manifest,
};
use crate::DatasetError;

pub const PART_FORMAT: &str = "gasflow-gas-part/1";

/// `manifest.part-I-of-N.json`: what one part of a job array built.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PartManifest {
    /// `gasflow-gas-part/1`.
    pub format: String,
    /// This part's index (from 0) and the number of parts.
    pub part: usize,
    pub parts: usize,
    /// The builder's settings, as in `manifest.json`.
    pub source: serde_json::Value,
    /// The names of every shard of the whole job, in order.
    pub plan: Vec<String>,
    /// The shards this part built.
    pub shards: Vec<ShardEntry>,
}

pub fn part_manifest_name(part: Part) -> String {
    format!("manifest.part-{}-of-{}.json", part.index, part.count)
}

/// The part manifests in `dir`.
fn read_parts(dir: &Path) -> Result<Vec<(PathBuf, PartManifest)>, DatasetError> {
    let mut out = Vec::new();
    let entries = std::fs::read_dir(dir).map_err(|e| DatasetError::io(dir, e))?;
    for entry in entries {
        let path = entry.map_err(|e| DatasetError::io(dir, e))?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
        let Some(name) = name else { continue };
        if !(name.starts_with("manifest.part-") && name.ends_with(".json")) {
            continue;
        }
        let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::io(&path, e))?;
        let m: PartManifest = serde_json::from_str(&text)
            .map_err(|e| DatasetError::invalid(&path, format!("not a part manifest: {e}")))?;
        if m.format != PART_FORMAT {
            return Err(DatasetError::invalid(
                &path,
                format!("format `{}`, expected `{PART_FORMAT}`", m.format),
            ));
        }
        out.push((path, m));
    }
    out.sort_by_key(|(_, m)| m.part);
    Ok(out)
}

/// Checks the parts found in `dirs` and writes their union as `out/manifest.json`, copying
/// into `out` the shards that lie elsewhere. Refuses, naming the file and what to do, when a
/// part is missing or twice, the parts disagree on settings or plan, a planned shard is
/// missing, twice, or its bytes differ from its part's record, or `out` already holds a
/// manifest of other shards.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<Manifest, DatasetError> {
    let mut parts = Vec::new();
    for dir in dirs {
        for (path, m) in read_parts(dir)? {
            parts.push((dir.clone(), path, m));
        }
    }
    let Some((_, first_path, first)) = parts.first() else {
        let where_ = dirs.first().map_or(out, |d| d.as_path());
        return Err(DatasetError::invalid(
            where_,
            "no part manifests (manifest.part-I-of-N.json): build the parts with `gasflow dataset gas ... --part I/N`",
        ));
    };
    let (count, source, plan) = (first.parts, first.source.clone(), first.plan.clone());
    let mut seen: BTreeMap<usize, &Path> = BTreeMap::new();
    for (_, path, m) in &parts {
        if m.parts != count {
            return Err(DatasetError::invalid(
                path,
                format!(
                    "part of {} parts, but {} is part of {count}",
                    m.parts,
                    first_path.display()
                ),
            ));
        }
        if m.source != source || m.plan != plan {
            return Err(DatasetError::invalid(
                path,
                format!(
                    "built with other settings or from other scenes than {}; rebuild it with the same --graspnet and options",
                    first_path.display()
                ),
            ));
        }
        if let Some(other) = seen.insert(m.part, path) {
            return Err(DatasetError::invalid(
                path,
                format!("part {} is also in {}: keep one", m.part, other.display()),
            ));
        }
    }
    if let Some(missing) = (0..count).find(|i| !seen.contains_key(i)) {
        return Err(DatasetError::invalid(
            out,
            format!(
                "part {missing} of {count} is missing: run `gasflow dataset gas ... --part {missing}/{count}`"
            ),
        ));
    }
    // Each planned shard exactly once, its bytes as recorded.
    let mut found: BTreeMap<&str, (&Path, &ShardEntry)> = BTreeMap::new();
    for (dir, path, m) in &parts {
        for e in &m.shards {
            if !plan.contains(&e.name) {
                return Err(DatasetError::invalid(
                    path,
                    format!("lists {} which is not in the plan", e.name),
                ));
            }
            if found.insert(&e.name, (dir, e)).is_some() {
                return Err(DatasetError::invalid(
                    path,
                    format!("{} is built by two parts", e.name),
                ));
            }
        }
    }
    std::fs::create_dir_all(out).map_err(|e| DatasetError::io(out, e))?;
    if out.join(MANIFEST_NAME).is_file() && read_manifest(out)?.source != source {
        return Err(DatasetError::invalid(
            out.join(MANIFEST_NAME),
            "holds shards of other settings; merge into another --out",
        ));
    }
    let mut shards = Vec::new();
    for name in &plan {
        let Some((dir, e)) = found.get(name.as_str()) else {
            return Err(DatasetError::invalid(
                out,
                format!(
                    "{name} is planned but no part built it: re-run part {} of {count}",
                    plan.iter().position(|n| n == name).unwrap_or(0) % count
                ),
            ));
        };
        let src = dir.join(name);
        if sha256_file(&src)? != e.sha256 {
            return Err(DatasetError::invalid(
                &src,
                "its bytes differ from what its part recorded (changed or truncated since): rebuild that part",
            ));
        }
        let dest = out.join(name);
        if !same_file(&src, &dest) {
            crate::synth::copy_atomic(&src, &dest)?;
        }
        shards.push((*e).clone());
    }
    let manifest = Manifest {
        format: MANIFEST_FORMAT.into(),
        source,
        shards,
    };
    write_manifest(out, &manifest)?;
    Ok(manifest)
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}
