//! The durable task store: one directory per task, one Parquet file per demonstration.
//!
//! ```text
//! STORE/
//!   cup_handle/
//!     1765532229123456789-3.parquet   one row: the `demonstration` message's Arrow schema
//!     ...
//!   drill_grip/
//! ```
//!
//! A demonstration is written to a temporary name (`.tmp-ID.parquet`), fsynced, then linked to
//! its final name (which fails instead of overwriting) and the directory is fsynced: once
//! [`TaskStore::write`] returns, the file survives a crash or a power cut, and a half-written
//! file never carries a final name. Leftover temporary files (a crash mid-write, never
//! acknowledged) are removed when the store is opened.
//!
//! Task names and demonstration ids are [`TaskName`]s (letters, digits, `_`, `-`), so no
//! path built here leaves the store directory. Each file is independent: a corrupt one is an
//! error naming it, and every other demonstration stays readable.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use gasflow_schemas::{Demonstration, Message};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;

use super::task_name::{BadTaskName, TaskName};

const EXTENSION: &str = "parquet";
const TEMP_PREFIX: &str = ".tmp-";

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error(transparent)]
    BadName(#[from] BadTaskName),
    #[error("there is no task `{0}`")]
    NoSuchTask(String),
    #[error("a task `{0}` already exists")]
    TaskExists(String),
    #[error("task `{task}` has no demonstration `{id}`")]
    NoSuchDemonstration { task: String, id: String },
    #[error("{}: a demonstration with this id already exists", path.display())]
    DemonstrationExists { path: PathBuf },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: not a readable demonstration: {reason}", path.display())]
    Corrupt { path: PathBuf, reason: String },
    #[error("this demonstration sink keeps no task list")]
    Unsupported,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// A task and how many demonstrations it holds.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TaskInfo {
    pub name: String,
    pub demonstrations: usize,
}

/// Every readable demonstration of a task, and an error for each file that is not.
#[derive(Debug, Default)]
pub struct TaskDemonstrations {
    /// Oldest first (ids start with the acceptance time).
    pub demonstrations: Vec<Demonstration>,
    pub errors: Vec<StoreError>,
}

/// The task store in one directory. Operations are serialised by a lock, so one store per
/// directory (per process) is safe to share between threads.
#[derive(Debug)]
pub struct TaskStore {
    root: PathBuf,
    lock: Mutex<()>,
}

impl TaskStore {
    /// Opens (creating it if missing) the store in `root` and removes temporary files that a
    /// crash left behind.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self, StoreError> {
        let root = root.into();
        std::fs::create_dir_all(&root).map_err(io(&root))?;
        let store = Self {
            root,
            lock: Mutex::new(()),
        };
        for task in store.task_dirs()? {
            let dir = store.root.join(task.as_str());
            for entry in std::fs::read_dir(&dir).map_err(io(&dir))? {
                let entry = entry.map_err(io(&dir))?;
                if entry.file_name().to_string_lossy().starts_with(TEMP_PREFIX) {
                    let path = entry.path();
                    std::fs::remove_file(&path).map_err(io(&path))?;
                }
            }
        }
        Ok(store)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    fn guard(&self) -> MutexGuard<'_, ()> {
        self.lock.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn task_dir(&self, task: &TaskName) -> PathBuf {
        self.root.join(task.as_str())
    }

    /// The task directories, sorted; entries that are not valid task names are ignored.
    fn task_dirs(&self) -> Result<Vec<TaskName>, StoreError> {
        let mut tasks = Vec::new();
        for entry in std::fs::read_dir(&self.root).map_err(io(&self.root))? {
            let entry = entry.map_err(io(&self.root))?;
            let is_dir = entry.file_type().map_err(io(&entry.path()))?.is_dir();
            if let (true, Some(name)) = (is_dir, entry.file_name().to_str()) {
                if let Ok(task) = TaskName::parse(name) {
                    tasks.push(task);
                }
            }
        }
        tasks.sort_by(|a, b| a.as_str().cmp(b.as_str()));
        Ok(tasks)
    }

    /// Every task with its number of demonstrations, sorted by name.
    pub fn tasks(&self) -> Result<Vec<TaskInfo>, StoreError> {
        let _g = self.guard();
        self.task_dirs()?
            .into_iter()
            .map(|t| -> Result<TaskInfo, StoreError> {
                Ok(TaskInfo {
                    demonstrations: self.ids_in(&t)?.len(),
                    name: t.to_string(),
                })
            })
            .collect()
    }

    /// Creates an empty task; an error if it exists.
    pub fn create_task(&self, task: &TaskName) -> Result<(), StoreError> {
        let _g = self.guard();
        let dir = self.task_dir(task);
        match std::fs::create_dir(&dir) {
            Ok(()) => sync_dir(&self.root),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                Err(StoreError::TaskExists(task.to_string()))
            }
            Err(e) => Err(io(&dir)(e)),
        }
    }

    /// Renames a task with all its demonstrations. The stored rows keep the name they were
    /// accepted under in their `task` column; [`TaskStore::read`] reports the current name.
    pub fn rename_task(&self, from: &TaskName, to: &TaskName) -> Result<(), StoreError> {
        let _g = self.guard();
        let (src, dst) = (self.task_dir(from), self.task_dir(to));
        if !src.is_dir() {
            return Err(StoreError::NoSuchTask(from.to_string()));
        }
        if from == to {
            return Ok(());
        }
        // `rename` would replace an empty directory: refuse any existing target.
        if std::fs::symlink_metadata(&dst).is_ok() {
            return Err(StoreError::TaskExists(to.to_string()));
        }
        std::fs::rename(&src, &dst).map_err(io(&src))?;
        sync_dir(&self.root)
    }

    fn ids_in(&self, task: &TaskName) -> Result<Vec<String>, StoreError> {
        let dir = self.task_dir(task);
        let entries = match std::fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(StoreError::NoSuchTask(task.to_string()));
            }
            Err(e) => return Err(io(&dir)(e)),
        };
        let mut ids = Vec::new();
        for entry in entries {
            let entry = entry.map_err(io(&dir))?;
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            if let Some(id) = name.strip_suffix(".parquet") {
                if TaskName::parse(id).is_ok() {
                    ids.push(id.to_string());
                }
            }
        }
        ids.sort();
        Ok(ids)
    }

    /// The ids of a task's demonstrations, oldest first.
    pub fn demonstration_ids(&self, task: &TaskName) -> Result<Vec<String>, StoreError> {
        let _g = self.guard();
        self.ids_in(task)
    }

    /// The file that holds (or would hold) a demonstration.
    pub fn path_of(&self, task: &TaskName, id: &str) -> Result<PathBuf, StoreError> {
        let id = TaskName::parse(id)?;
        Ok(self.task_dir(task).join(format!("{id}.{EXTENSION}")))
    }

    /// Writes a demonstration durably (see the module docs) into its task, creating the task if
    /// needed; refuses to replace an existing id. Returns the file's path.
    pub fn write(&self, demonstration: &Demonstration) -> Result<PathBuf, StoreError> {
        let task = TaskName::parse(&demonstration.task)?;
        let id = TaskName::parse(&demonstration.id)?;
        let _g = self.guard();
        let dir = self.task_dir(&task);
        if !dir.is_dir() {
            std::fs::create_dir_all(&dir).map_err(io(&dir))?;
            sync_dir(&self.root)?;
        }
        let path = dir.join(format!("{id}.{EXTENSION}"));
        if path.exists() {
            return Err(StoreError::DemonstrationExists { path });
        }
        let temp = dir.join(format!("{TEMP_PREFIX}{id}.{EXTENSION}"));
        let written = write_parquet(&temp, demonstration).and_then(|()| {
            match std::fs::hard_link(&temp, &path) {
                Ok(()) => Ok(()),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    Err(StoreError::DemonstrationExists { path: path.clone() })
                }
                Err(e) => Err(io(&path)(e)),
            }
        });
        let removed = std::fs::remove_file(&temp);
        written?;
        removed.map_err(io(&temp))?;
        sync_dir(&dir)?;
        Ok(path)
    }

    /// Reads one demonstration back; its `task` is the task's current name.
    pub fn read(&self, task: &TaskName, id: &str) -> Result<Demonstration, StoreError> {
        let path = self.path_of(task, id)?;
        let _g = self.guard();
        if !self.task_dir(task).is_dir() {
            return Err(StoreError::NoSuchTask(task.to_string()));
        }
        if !path.exists() {
            return Err(StoreError::NoSuchDemonstration {
                task: task.to_string(),
                id: id.to_string(),
            });
        }
        let mut d = read_parquet(&path)?;
        d.task = task.to_string();
        Ok(d)
    }

    /// Every demonstration of a task, oldest first; unreadable files are reported, not fatal.
    pub fn read_task(&self, task: &TaskName) -> Result<TaskDemonstrations, StoreError> {
        let ids = self.demonstration_ids(task)?;
        let mut out = TaskDemonstrations::default();
        for id in ids {
            match self.read(task, &id) {
                Ok(d) => out.demonstrations.push(d),
                Err(e) => out.errors.push(e),
            }
        }
        Ok(out)
    }
}

fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir).and_then(|f| f.sync_all()).map_err(io(dir))
}

fn write_parquet(path: &Path, demonstration: &Demonstration) -> Result<(), StoreError> {
    let file = File::create(path).map_err(io(path))?;
    let batch = demonstration.to_batch();
    // The images dominate; zstd's default level keeps writes in the milliseconds.
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .build();
    let parquet = |e: parquet::errors::ParquetError| StoreError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e),
    };
    let mut writer = ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(parquet)?;
    writer.write(&batch).map_err(parquet)?;
    let file = writer.into_inner().map_err(parquet)?;
    file.sync_all().map_err(io(path))
}

fn read_parquet(path: &Path) -> Result<Demonstration, StoreError> {
    let corrupt = |reason: String| StoreError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    let file = File::open(path).map_err(io(path))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.build())
        .map_err(|e| corrupt(e.to_string()))?;
    let mut batches = Vec::new();
    for batch in reader {
        batches.push(batch.map_err(|e| corrupt(e.to_string()))?);
    }
    let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
    let [batch] = batches.as_slice() else {
        return Err(corrupt(format!(
            "holds {rows} rows in {} batches, one row expected",
            batches.len()
        )));
    };
    Demonstration::from_batch(batch).map_err(|e| corrupt(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use gasflow_schemas::Click;

    fn demo(task: &str, id: &str, seed: u8) -> Demonstration {
        let (width, height) = (7u32, 5u32);
        Demonstration {
            task: task.into(),
            id: id.into(),
            scene: "scene_0001".into(),
            frame_index: 42,
            width,
            height,
            rgb: (0..width * height * 3)
                .map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed))
                .collect(),
            mask: (0..width * height)
                .map(|i| if (i + seed as u32) % 3 == 0 { 255 } else { 0 })
                .collect(),
            clicks: vec![
                Click {
                    x: 1,
                    y: 2,
                    positive: true,
                },
                Click {
                    x: 6,
                    y: 4,
                    positive: false,
                },
            ],
            accepted_ns: 1_765_532_229_123_456_789,
        }
    }

    #[test]
    fn survives_a_restart_byte_exact() {
        let dir = tempfile::tempdir().unwrap();
        let a = demo("cup_handle", "100-1", 3);
        let b = demo("cup_handle", "200-2", 9);
        {
            let store = TaskStore::open(dir.path()).unwrap();
            store.write(&a).unwrap();
            store.write(&b).unwrap();
            store
                .create_task(&TaskName::parse("drill_grip").unwrap())
                .unwrap();
        }
        let store = TaskStore::open(dir.path()).unwrap();
        assert_eq!(
            store.tasks().unwrap(),
            vec![
                TaskInfo {
                    name: "cup_handle".into(),
                    demonstrations: 2
                },
                TaskInfo {
                    name: "drill_grip".into(),
                    demonstrations: 0
                }
            ]
        );
        let task = TaskName::parse("cup_handle").unwrap();
        let back = store.read_task(&task).unwrap();
        assert!(back.errors.is_empty(), "{:?}", back.errors);
        assert_eq!(back.demonstrations, vec![a.clone(), b]);
        assert_eq!(store.read(&task, "100-1").unwrap().rgb, a.rgb);
        // No temporary files are left behind.
        let names: Vec<String> = std::fs::read_dir(dir.path().join("cup_handle"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
    }

    #[test]
    fn refuses_duplicates_and_names_that_escape() {
        let dir = tempfile::tempdir().unwrap();
        let store = TaskStore::open(dir.path().join("store")).unwrap();
        store.write(&demo("t", "1", 0)).unwrap();
        assert!(matches!(
            store.write(&demo("t", "1", 1)),
            Err(StoreError::DemonstrationExists { .. })
        ));
        assert_eq!(
            store.read(&TaskName::parse("t").unwrap(), "1").unwrap(),
            demo("t", "1", 0)
        );
        for bad in ["../x", "..", "a/b", ""] {
            assert!(
                matches!(store.write(&demo(bad, "2", 0)), Err(StoreError::BadName(_))),
                "{bad:?}"
            );
            assert!(
                matches!(store.write(&demo("t", bad, 0)), Err(StoreError::BadName(_))),
                "{bad:?}"
            );
        }
        assert!(
            store
                .read(&TaskName::parse("t").unwrap(), "../../x")
                .is_err()
        );
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "nothing written beside the store"
        );
    }

    #[test]
    fn corrupt_files_are_named_and_the_rest_stays_readable() {
        let dir = tempfile::tempdir().unwrap();
        let store = TaskStore::open(dir.path()).unwrap();
        store.write(&demo("t", "1", 0)).unwrap();
        store.write(&demo("t", "3", 2)).unwrap();
        let bad = dir.path().join("t").join("2.parquet");
        std::fs::write(&bad, b"PAR1 this is not parquet").unwrap();
        let back = store.read_task(&TaskName::parse("t").unwrap()).unwrap();
        assert_eq!(back.demonstrations.len(), 2);
        assert_eq!(back.errors.len(), 1);
        let message = back.errors[0].to_string();
        assert!(message.contains(&bad.display().to_string()), "{message}");
        // A truncated real file too.
        let good = std::fs::read(dir.path().join("t").join("3.parquet")).unwrap();
        std::fs::write(&bad, &good[..good.len() / 2]).unwrap();
        let err = store.read(&TaskName::parse("t").unwrap(), "2").unwrap_err();
        assert!(matches!(err, StoreError::Corrupt { .. }), "{err}");
    }

    #[test]
    fn rename_moves_demonstrations_and_refuses_clobbering() {
        let dir = tempfile::tempdir().unwrap();
        let store = TaskStore::open(dir.path()).unwrap();
        let (a, b, c) = (
            TaskName::parse("a").unwrap(),
            TaskName::parse("b").unwrap(),
            TaskName::parse("c").unwrap(),
        );
        store.write(&demo("a", "1", 0)).unwrap();
        store.create_task(&b).unwrap();
        assert!(matches!(
            store.create_task(&b),
            Err(StoreError::TaskExists(_))
        ));
        assert!(matches!(
            store.rename_task(&a, &b),
            Err(StoreError::TaskExists(_))
        ));
        assert!(matches!(
            store.rename_task(&c, &a),
            Err(StoreError::NoSuchTask(_))
        ));
        store.rename_task(&a, &c).unwrap();
        assert_eq!(store.read(&c, "1").unwrap().task, "c");
        let names: Vec<_> = store
            .tasks()
            .unwrap()
            .into_iter()
            .map(|t| (t.name, t.demonstrations))
            .collect();
        assert_eq!(names, vec![("b".to_string(), 0), ("c".to_string(), 1)]);
    }

    #[test]
    fn leftover_temporary_files_are_removed_on_open() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("t")).unwrap();
        std::fs::write(dir.path().join("t").join(".tmp-9.parquet"), b"half").unwrap();
        let store = TaskStore::open(dir.path()).unwrap();
        assert_eq!(
            store.tasks().unwrap(),
            vec![TaskInfo {
                name: "t".into(),
                demonstrations: 0
            }]
        );
        assert!(!dir.path().join("t").join(".tmp-9.parquet").exists());
    }
}
