//! The `scene:` param of the operators that read GraspNet-format scenes: one scene directory,
//! or a list of them (a camera replays them one after another; the operators downstream find
//! each frame's scene by the name its frame message carries, the directory's name).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// One scene directory or several, in replay order.
#[derive(Clone, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(untagged)]
pub enum SceneDirs {
    One(PathBuf),
    Many(Vec<PathBuf>),
}

impl SceneDirs {
    /// The directories in replay order.
    pub fn dirs(&self) -> &[PathBuf] {
        match self {
            SceneDirs::One(p) => std::slice::from_ref(p),
            SceneDirs::Many(list) => list,
        }
    }

    /// The directory of the scene named `name` (a frame message's `scene`): the one whose last
    /// component is `name`.
    pub fn find(&self, name: &str) -> Option<&Path> {
        self.dirs()
            .iter()
            .find(|d| scene_name(d) == name)
            .map(PathBuf::as_path)
    }

    /// Why the list cannot be used: empty, or two directories with the same name (their frames
    /// could not be told apart downstream).
    pub fn check(&self) -> Result<(), String> {
        let dirs = self.dirs();
        if dirs.is_empty() {
            return Err("scene: the list names no scene directory".into());
        }
        for (i, d) in dirs.iter().enumerate() {
            if dirs[..i].iter().any(|e| scene_name(e) == scene_name(d)) {
                return Err(format!(
                    "scene: two directories are named `{}`; frames name their scene by its directory's name, so each must differ",
                    scene_name(d)
                ));
            }
        }
        Ok(())
    }

    /// The directories, for messages.
    pub fn describe(&self) -> String {
        match self.dirs() {
            [one] => one.display().to_string(),
            many => format!("{} scenes ({} ...)", many.len(), many[0].display()),
        }
    }
}

/// The name frames carry for the scene in `dir`: its last path component.
pub fn scene_name(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_or_many_and_lookup_by_name() {
        let one: SceneDirs = serde_json::from_str(r#""a/scenes/scene_0001""#).unwrap();
        assert_eq!(one.dirs().len(), 1);
        assert_eq!(
            one.find("scene_0001"),
            Some(Path::new("a/scenes/scene_0001"))
        );
        let many: SceneDirs = serde_json::from_str(r#"["x/scene_0002", "x/scene_0007"]"#).unwrap();
        assert_eq!(many.find("scene_0007"), Some(Path::new("x/scene_0007")));
        assert_eq!(many.find("scene_0003"), None);
        assert!(many.check().is_ok());
    }

    #[test]
    fn empty_and_ambiguous_lists_are_refused() {
        assert!(
            SceneDirs::Many(vec![])
                .check()
                .unwrap_err()
                .contains("no scene")
        );
        let twice = SceneDirs::Many(vec!["a/scene_0001".into(), "b/scene_0001".into()]);
        assert!(twice.check().unwrap_err().contains("`scene_0001`"));
    }
}
