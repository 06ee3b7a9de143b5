//! Task names: the only user-chosen string that may become a file or directory name in the task
//! store, so it is restricted to a set that cannot name another directory.

/// A validated task name: 1 to 64 characters of ASCII letters, digits, `_` and `-`, starting with a
/// letter or digit. No `.`, `/`, `\`, spaces or control characters: it cannot escape a directory.
#[derive(Clone, Debug, PartialEq, Eq, Hash, serde::Serialize)]
pub struct TaskName(String);

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error(
    "task name {0:?} is invalid: use 1 to 64 letters, digits, '_' or '-', starting with a letter or digit"
)]
pub struct BadTaskName(pub String);

impl TaskName {
    pub fn parse(name: &str) -> Result<Self, BadTaskName> {
        let ok = !name.is_empty()
            && name.len() <= 64
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
            && name.as_bytes()[0].is_ascii_alphanumeric();
        if ok {
            Ok(Self(name.to_string()))
        } else {
            Err(BadTaskName(name.chars().take(80).collect()))
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for TaskName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_names_that_could_escape_the_store() {
        for bad in [
            "",
            "..",
            ".",
            "../x",
            "a/b",
            "a\\b",
            "-x",
            "_x",
            " a",
            "a b",
            "a\0b",
            "ü",
            &"x".repeat(65),
        ] {
            assert!(TaskName::parse(bad).is_err(), "{bad:?} accepted");
        }
        for good in ["cup_handle", "drill-grip", "A1", &"x".repeat(64)] {
            assert_eq!(TaskName::parse(good).unwrap().as_str(), good);
        }
    }
}
