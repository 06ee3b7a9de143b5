//! Checkpoints: one safetensors file holding the model (parameters and BatchNorm running
//! statistics), the inner Adam's moments, and in its metadata the iteration, the random
//! stream's state, the Adam step counts, the run's configuration and a sha256 per tensor;
//! `config.json` is written next to it for people. Resuming from it continues the run exactly.
//!
//! Saving is durable (a temporary file, flushed, renamed, the directory flushed). Loading
//! checks every tensor's checksum (files from before checksums have none) and refuses a NaN or
//! infinite weight by the tensor's name.
//!
//! Tensor names: `model/<path>`, `adam.m/<path>`, `adam.v/<path>` (module paths such as
//! `downs.0.conv.conv1.weight`), all little-endian f32. `adam.m` is left out when the inner
//! Adam's `beta1` is 0 (the paper's): each step overwrites the first moment with its gradient
//! before reading it, so it carries nothing.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use burn::prelude::*;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::adam::{InnerAdam, Moments};
use crate::error::FewshotError;
use crate::model::UNet;
use crate::reptile::{MetaLearner, TrainConfig};
use crate::weights::{Selection, Weight, Weights};

/// Value of the `format` metadata key.
pub const FORMAT: &str = "gasflow-fewshot-checkpoint";
/// Value of the `format_version` metadata key.
pub const FORMAT_VERSION: &str = "1";
/// File name of the checkpoint in a run directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
/// File name of the configuration in a run directory.
pub const CONFIG_FILE: &str = "config.json";

/// The random stream's state (ChaCha8: seed, stream, word position).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
struct RngState {
    seed: String,
    stream: u64,
    word_pos: String,
}

impl RngState {
    fn of(rng: &ChaCha8Rng) -> Self {
        let seed = rng.get_seed().iter().map(|b| format!("{b:02x}")).collect();
        Self {
            seed,
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    fn restore(&self) -> Option<ChaCha8Rng> {
        use rand::SeedableRng;
        // Byte slicing below needs one byte per character.
        if self.seed.len() != 64 || !self.seed.is_ascii() {
            return None;
        }
        let mut seed = [0u8; 32];
        for (i, b) in seed.iter_mut().enumerate() {
            *b = u8::from_str_radix(&self.seed[2 * i..2 * i + 2], 16).ok()?;
        }
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos.parse().ok()?);
        Some(rng)
    }
}

/// Path of the checkpoint for `path`: the file itself, or `path/checkpoint.safetensors` for a
/// run directory.
pub fn checkpoint_path(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join(CHECKPOINT_FILE)
    } else {
        path.to_path_buf()
    }
}

fn f32_bytes(t: &Tensor<1>) -> Vec<u8> {
    let values: Vec<f32> = t.to_data().convert::<f32>().try_to_vec().expect("f32 data");
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Save `learner` into `dir` (created if needed): `checkpoint.safetensors` (written to a
/// temporary name, then renamed) and `config.json`. Returns the checkpoint's path.
pub fn save(learner: &MetaLearner, dir: &Path) -> Result<PathBuf, FewshotError> {
    std::fs::create_dir_all(dir).map_err(FewshotError::io(dir))?;
    let path = dir.join(CHECKPOINT_FILE);
    write_durably(&path, &to_bytes(learner))?;
    let json = serde_json::to_string_pretty(&learner.config).expect("config serialises");
    write_durably(&dir.join(CONFIG_FILE), (json + "\n").as_bytes())?;
    Ok(path)
}

/// Writes `bytes` to `path` so that a crash or power loss leaves either the old file or the
/// new one: a temporary file, flushed to disk, renamed over `path`, then the directory flushed.
pub fn write_durably(path: &Path, bytes: &[u8]) -> Result<(), FewshotError> {
    use std::io::Write;
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let mut file = std::fs::File::create(&tmp).map_err(FewshotError::io(&tmp))?;
    file.write_all(bytes).map_err(FewshotError::io(&tmp))?;
    file.sync_all().map_err(FewshotError::io(&tmp))?;
    drop(file);
    std::fs::rename(&tmp, path).map_err(FewshotError::io(path))?;
    // The rename itself is durable once the directory is.
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// sha256 of a tensor's bytes, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The checkpoint of `learner` as safetensors bytes.
pub fn to_bytes(learner: &MetaLearner) -> Vec<u8> {
    let weights = Weights::of(&learner.model, Selection::All);
    let mut buffers: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (path, w) in &weights.entries {
        buffers.push((
            format!("model/{path}"),
            w.shape.clone(),
            f32_bytes(&w.value),
        ));
    }
    let mut steps = BTreeMap::new();
    for (path, m) in &learner.adam.state {
        let n = m.m.dims()[0];
        if learner.adam.keeps_first_moment() {
            buffers.push((format!("adam.m/{path}"), vec![n], f32_bytes(&m.m)));
        }
        buffers.push((format!("adam.v/{path}"), vec![n], f32_bytes(&m.v)));
        steps.insert(path.clone(), m.step);
    }
    let checksums: BTreeMap<&str, String> = buffers
        .iter()
        .map(|(name, _, data)| (name.as_str(), sha256_hex(data)))
        .collect();
    let mut metadata = HashMap::new();
    metadata.insert(
        "sha256".to_string(),
        serde_json::to_string(&checksums).expect("json"),
    );
    metadata.insert("format".to_string(), FORMAT.to_string());
    metadata.insert("format_version".to_string(), FORMAT_VERSION.to_string());
    metadata.insert("iteration".to_string(), learner.iteration.to_string());
    metadata.insert(
        "adam_steps".to_string(),
        serde_json::to_string(&steps).expect("json"),
    );
    metadata.insert(
        "rng".to_string(),
        serde_json::to_string(&RngState::of(&learner.rng)).expect("json"),
    );
    metadata.insert(
        "config".to_string(),
        serde_json::to_string(&learner.config).expect("json"),
    );
    let views: Vec<(String, TensorView<'_>)> = buffers
        .iter()
        .map(|(name, shape, data)| {
            (
                name.clone(),
                TensorView::new(Dtype::F32, shape.clone(), data)
                    .expect("f32 view of its own shape"),
            )
        })
        .collect();
    safetensors::serialize(views, Some(metadata))
        .expect("safetensors serialisation of in-memory tensors")
}

/// A loaded checkpoint.
pub struct Loaded {
    /// The run's configuration.
    pub config: TrainConfig,
    /// The meta-model, on the autodiff variant of the device it was loaded to.
    pub model: UNet,
    /// The inner Adam with its carried state.
    pub adam: InnerAdam,
    /// Meta-iterations taken.
    pub iteration: u64,
    rng: ChaCha8Rng,
    device: Device,
}

impl Loaded {
    /// The run, ready to continue.
    pub fn into_learner(self) -> MetaLearner {
        MetaLearner::from_parts(
            self.config,
            self.model,
            self.adam,
            self.iteration,
            self.rng,
            &self.device,
        )
    }
}

/// Load a checkpoint file (or a run directory's) onto `device`.
pub fn load(path: &Path, device: &Device) -> Result<Loaded, FewshotError> {
    let path = checkpoint_path(path);
    let bytes = std::fs::read(&path).map_err(FewshotError::io(&path))?;
    from_bytes(&bytes, device).map_err(|e| match e {
        LoadError::Corrupt(reason) => FewshotError::CorruptCheckpoint {
            path: path.clone(),
            reason,
        },
        LoadError::Incompatible(reason) => FewshotError::IncompatibleCheckpoint {
            path: path.clone(),
            reason,
        },
    })
}

/// Why bytes are no checkpoint.
#[derive(Debug)]
pub enum LoadError {
    /// Not readable as a checkpoint at all.
    Corrupt(String),
    /// Readable, but not for this model / format.
    Incompatible(String),
}

/// Load a checkpoint from safetensors bytes.
pub fn from_bytes(bytes: &[u8], device: &Device) -> Result<Loaded, LoadError> {
    use LoadError::{Corrupt, Incompatible};
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| Corrupt(format!("not a safetensors file: {e}")))?;
    let tensors = SafeTensors::deserialize(bytes)
        .map_err(|e| Corrupt(format!("not a safetensors file: {e}")))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let get = |key: &str| {
        meta.get(key)
            .ok_or_else(|| Incompatible(format!("no `{key}` metadata (not a {FORMAT})")))
    };
    if get("format")? != FORMAT {
        return Err(Incompatible(format!(
            "format is `{}`, expected `{FORMAT}`",
            meta["format"]
        )));
    }
    if get("format_version")? != FORMAT_VERSION {
        return Err(Incompatible(format!(
            "format version {}, this build reads {FORMAT_VERSION}",
            meta["format_version"]
        )));
    }
    let config: TrainConfig = serde_json::from_str(get("config")?)
        .map_err(|e| Incompatible(format!("metadata `config`: {e}")))?;
    config
        .validate()
        .map_err(|e| Incompatible(format!("metadata `config`: {e}")))?;
    let iteration: u64 = get("iteration")?
        .parse()
        .map_err(|e| Corrupt(format!("metadata `iteration`: {e}")))?;
    let rng_state: RngState =
        serde_json::from_str(get("rng")?).map_err(|e| Corrupt(format!("metadata `rng`: {e}")))?;
    let rng = rng_state
        .restore()
        .ok_or_else(|| Corrupt("metadata `rng` is not a ChaCha8 state".into()))?;
    let steps: BTreeMap<String, u64> = serde_json::from_str(get("adam_steps")?)
        .map_err(|e| Corrupt(format!("metadata `adam_steps`: {e}")))?;

    // Checkpoints written before checksums existed have none; every later one has one per
    // tensor, and a tensor without its checksum is refused.
    let checksums: Option<BTreeMap<String, String>> = meta
        .get("sha256")
        .map(|text| {
            serde_json::from_str(text).map_err(|e| Corrupt(format!("metadata `sha256`: {e}")))
        })
        .transpose()?;
    let inner = device.clone().without_autodiff();
    let read = |name: &str| -> Result<Weight, LoadError> {
        let view = tensors
            .tensor(name)
            .map_err(|_| Incompatible(format!("no tensor `{name}`")))?;
        if view.dtype() != Dtype::F32 {
            return Err(Incompatible(format!(
                "tensor `{name}` is {:?}, expected F32",
                view.dtype()
            )));
        }
        if let Some(sums) = &checksums {
            let found = sha256_hex(view.data());
            match sums.get(name) {
                Some(expected) if *expected == found => {}
                Some(_) => {
                    return Err(Corrupt(format!(
                        "tensor `{name}` does not match its checksum (the file was changed or damaged)"
                    )));
                }
                None => return Err(Corrupt(format!("tensor `{name}` has no checksum"))),
            }
        }
        let values: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(Corrupt(format!(
                "tensor `{name}` holds {} at index {i}: a diverged run; resume from an earlier checkpoint or lower the learning rates",
                values[i]
            )));
        }
        let n = values.len();
        Ok(Weight {
            shape: view.shape().to_vec(),
            value: Tensor::from_data(TensorData::new(values, [n]), &inner),
        })
    };

    let device = device.clone().autodiff();
    let model = config.model.init(&device);
    let mut weights = Weights::default();
    for name in tensors.names() {
        if let Some(path) = name.strip_prefix("model/") {
            weights.entries.insert(path.to_string(), read(name)?);
        }
    }
    let model = weights
        .apply_to(model, Selection::All)
        .map_err(|e| Incompatible(e.to_string()))?;

    let params = Weights::of(&model, Selection::Parameters);
    let mut adam = InnerAdam::new(config.reptile.inner_adam);
    for (path, step) in steps {
        let Some(p) = params.entries.get(&path) else {
            return Err(Incompatible(format!(
                "Adam state for `{path}`, which the model does not have"
            )));
        };
        let n = p.shape.iter().product::<usize>();
        let v = read(&format!("adam.v/{path}"))?;
        // Left out when beta1 = 0, which never reads it (`InnerAdam::keeps_first_moment`).
        let m = if adam.keeps_first_moment() || tensors.tensor(&format!("adam.m/{path}")).is_ok() {
            read(&format!("adam.m/{path}"))?
        } else {
            Weight {
                shape: v.shape.clone(),
                value: Tensor::zeros(v.shape.clone(), &inner),
            }
        };
        if m.shape != [n] || v.shape != [n] {
            return Err(Incompatible(format!(
                "Adam state for `{path}` has {:?} / {:?} values, expected [{n}]",
                m.shape, v.shape
            )));
        }
        adam.state.insert(
            path,
            Moments {
                step,
                m: m.value,
                v: v.value,
            },
        );
    }
    Ok(Loaded {
        config,
        model,
        adam,
        iteration,
        rng,
        device,
    })
}

/// Read the configuration saved next to a checkpoint (`config.json`), or any config file.
pub fn read_config(path: &Path) -> Result<TrainConfig, FewshotError> {
    let text = std::fs::read_to_string(path).map_err(FewshotError::io(path))?;
    let config: TrainConfig =
        serde_json::from_str(&text).map_err(|source| FewshotError::Config {
            path: path.to_path_buf(),
            source,
        })?;
    config.validate()?;
    Ok(config)
}

/// Why a run directory cannot be opened as asked.
#[derive(Debug, thiserror::Error)]
pub enum OpenRunError {
    /// A new run was asked for where one exists.
    #[error("{0} already holds a run: resume it or choose another directory")]
    Exists(PathBuf),
    /// A resumed run was given another config than its own.
    #[error("config {config} differs from the config of the run in {run}")]
    ConfigDiffers { config: PathBuf, run: PathBuf },
    #[error(transparent)]
    Fewshot(#[from] FewshotError),
}

/// The run of directory `dir`: resumed from its checkpoint (then `config`, if given, must be
/// its config), or new from `config` (the paper's settings without one) in a directory that
/// holds no run.
pub fn open_run(
    dir: &Path,
    config: Option<&Path>,
    resume: bool,
    device: &Device,
) -> Result<MetaLearner, OpenRunError> {
    if resume {
        let loaded = load(dir, device)?;
        if let Some(path) = config
            && read_config(path)? != loaded.config
        {
            return Err(OpenRunError::ConfigDiffers {
                config: path.to_path_buf(),
                run: dir.to_path_buf(),
            });
        }
        return Ok(loaded.into_learner());
    }
    let config = match config {
        Some(path) => read_config(path)?,
        None => TrainConfig::default(),
    };
    if dir.join(CHECKPOINT_FILE).exists() {
        return Err(OpenRunError::Exists(dir.to_path_buf()));
    }
    Ok(MetaLearner::new(config, device)?)
}

/// The new run `learner` (iteration 0, its own config and random stream) with the meta-weights
/// and inner Adam state of the run (or checkpoint file) `init` instead of its random
/// initialisation: another task set, input width or schedule on top of what a run has learnt.
/// The U-Net of its config must be the one `init` holds.
pub fn start_from(
    mut learner: MetaLearner,
    init: &Path,
    device: &Device,
) -> Result<MetaLearner, FewshotError> {
    let loaded = load(init, device)?;
    let config = &learner.config;
    if loaded.config.model != config.model {
        return Err(FewshotError::IncompatibleCheckpoint {
            path: checkpoint_path(init),
            reason: format!(
                "it holds a U-Net of base width {}, depth {}, {} input channels; the config asks for base width {}, depth {}, {} input channels",
                loaded.config.model.base_width,
                loaded.config.model.depth,
                loaded.config.model.in_channels,
                config.model.base_width,
                config.model.depth,
                config.model.in_channels
            ),
        });
    }
    learner.model = loaded.model;
    learner.adam = loaded.adam;
    Ok(learner)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::UNetConfig;
    use crate::synthetic::{SyntheticTasks, generate_tasks};

    fn tiny_config() -> TrainConfig {
        let mut config = TrainConfig::default();
        config.model = UNetConfig::new().with_base_width(4).with_depth(2);
        config.reptile.image_size = 32;
        config.reptile.meta_batch = 2;
        config.reptile.inner_steps = 2;
        config.reptile.iterations = 4;
        config.reptile.seed = 7;
        config
    }

    fn max_abs_diff(a: &Weights, b: &Weights) -> f32 {
        assert_eq!(a.entries.len(), b.entries.len());
        a.entries
            .iter()
            .map(|(k, w)| {
                (w.value.clone() - b.entries[k].value.clone())
                    .abs()
                    .max()
                    .into_scalar::<f32>()
            })
            .fold(0.0, f32::max)
    }

    /// 2 iterations, save, load in a "new process" (fresh learner from disk), 2 more: the same
    /// weights as 4 iterations straight.
    #[test]
    fn resuming_is_exact() {
        let tasks = generate_tasks(
            &SyntheticTasks {
                tasks: 6,
                size: 32,
                ..Default::default()
            },
            11,
        );
        let device = Device::flex();
        let mut straight = MetaLearner::new(tiny_config(), &device).unwrap();
        for _ in 0..4 {
            straight.meta_iteration(&tasks).unwrap();
        }

        let dir = tempfile::tempdir().unwrap();
        let mut first = MetaLearner::new(tiny_config(), &device).unwrap();
        for _ in 0..2 {
            first.meta_iteration(&tasks).unwrap();
        }
        save(&first, dir.path()).unwrap();
        drop(first);
        assert!(dir.path().join(CONFIG_FILE).exists());
        let mut resumed = load(dir.path(), &device).unwrap().into_learner();
        assert_eq!(resumed.iteration, 2);
        for _ in 0..2 {
            resumed.meta_iteration(&tasks).unwrap();
        }
        assert_eq!(resumed.iteration, 4);
        let a = Weights::of(&straight.model, Selection::All);
        let b = Weights::of(&resumed.model, Selection::Parameters);
        let a_params = Weights::of(&straight.model, Selection::Parameters);
        assert!(a.entries.len() > a_params.entries.len());
        let diff = max_abs_diff(&a_params, &b);
        assert_eq!(diff, 0.0, "resumed weights differ by up to {diff}");
        assert_eq!(
            straight.adam.state["outc.weight"].step,
            resumed.adam.state["outc.weight"].step
        );
    }

    /// `--init`: a new run (iteration 0, its own config) on another run's weights and Adam
    /// state; another architecture is refused, naming both.
    #[test]
    fn a_run_starts_from_another_runs_weights() {
        let tasks = generate_tasks(
            &SyntheticTasks {
                tasks: 4,
                size: 32,
                ..Default::default()
            },
            3,
        );
        let device = Device::flex();
        let dir = tempfile::tempdir().unwrap();
        let mut first = MetaLearner::new(tiny_config(), &device).unwrap();
        first.meta_iteration(&tasks).unwrap();
        save(&first, dir.path()).unwrap();
        let mut config = tiny_config();
        config.reptile.input_width = 64;
        config.reptile.seed = 99;
        let new = |config: &TrainConfig| MetaLearner::new(config.clone(), &device).unwrap();
        let started = start_from(new(&config), dir.path(), &device).unwrap();
        assert_eq!(started.iteration, 0);
        assert_eq!(started.config, config);
        let a = Weights::of(&first.model, Selection::Parameters);
        let b = Weights::of(&started.model, Selection::Parameters);
        assert_eq!(max_abs_diff(&a, &b), 0.0);
        let fresh = MetaLearner::new(config.clone(), &device).unwrap();
        assert!(max_abs_diff(&a, &Weights::of(&fresh.model, Selection::Parameters)) > 0.0);
        assert_eq!(
            started.adam.state["outc.weight"].step,
            first.adam.state["outc.weight"].step
        );
        config.model = UNetConfig::new().with_base_width(8).with_depth(2);
        let err = start_from(new(&config), dir.path(), &device)
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("base width 4") && err.contains("base width 8"),
            "{err}"
        );
    }

    #[test]
    fn corrupt_and_incompatible_checkpoints_are_named() {
        let device = Device::flex();
        let learner = MetaLearner::new(tiny_config(), &device).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = save(&learner, dir.path()).unwrap();

        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let err = load(&path, &device).err().unwrap();
        assert!(
            matches!(err, FewshotError::CorruptCheckpoint { .. }),
            "{err}"
        );
        assert!(err.to_string().contains("checkpoint.safetensors"), "{err}");

        std::fs::write(&path, b"hello").unwrap();
        assert!(matches!(
            load(&path, &device).err().unwrap(),
            FewshotError::CorruptCheckpoint { .. }
        ));

        // Same format, another model: base-3 tensors under the tiny (base-4) config.
        let mut other = tiny_config();
        other.model = UNetConfig::new().with_base_width(3).with_depth(2);
        let other = MetaLearner::new(other, &device).unwrap();
        let tiny_json = serde_json::to_string(&tiny_config()).unwrap();
        let bytes = with_metadata(&to_bytes(&other), "config", &tiny_json);
        let Err(LoadError::Incompatible(reason)) = from_bytes(&bytes, &device) else {
            panic!("loaded")
        };
        assert!(reason.contains("has shape"), "{reason}");
        let bytes = with_metadata(&to_bytes(&learner), "format_version", "99");
        let Err(LoadError::Incompatible(reason)) = from_bytes(&bytes, &device) else {
            panic!("loaded")
        };
        assert!(reason.contains("version 99"), "{reason}");

        let missing = load(&dir.path().join("nope.safetensors"), &device)
            .err()
            .unwrap();
        assert!(matches!(missing, FewshotError::Io { .. }), "{missing}");
    }

    fn with_metadata(bytes: &[u8], key: &str, value: &str) -> Vec<u8> {
        let (_, header) = SafeTensors::read_metadata(bytes).unwrap();
        let mut meta = header.metadata().clone().unwrap();
        meta.insert(key.into(), value.into());
        let st = SafeTensors::deserialize(bytes).unwrap();
        safetensors::serialize(st.tensors(), Some(meta)).unwrap()
    }

    #[test]
    fn damaged_tensors_non_finite_weights_and_crafted_metadata_are_refused() {
        let device = Device::flex();
        let learner = MetaLearner::new(tiny_config(), &device).unwrap();
        let bytes = to_bytes(&learner);

        // One bit flipped in the last tensor's data.
        let mut damaged = bytes.clone();
        *damaged.last_mut().unwrap() ^= 1;
        let Err(LoadError::Corrupt(reason)) = from_bytes(&damaged, &device) else {
            panic!("loaded a damaged checkpoint")
        };
        assert!(
            reason.contains("tensor `") && reason.contains("checksum"),
            "{reason}"
        );

        // A NaN weight in a file without checksums (as written before they existed).
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let mut meta = header.metadata().clone().unwrap();
        meta.remove("sha256");
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let mut nan = st.tensor("model/outc.weight").unwrap().data().to_vec();
        nan[..4].copy_from_slice(&f32::NAN.to_le_bytes());
        let views: Vec<(String, TensorView<'_>)> = st
            .tensors()
            .into_iter()
            .map(|(name, view)| {
                if name == "model/outc.weight" {
                    let v = TensorView::new(Dtype::F32, view.shape().to_vec(), &nan).unwrap();
                    (name, v)
                } else {
                    (name, view)
                }
            })
            .collect();
        let poisoned = safetensors::serialize(views, Some(meta)).unwrap();
        let Err(LoadError::Corrupt(reason)) = from_bytes(&poisoned, &device) else {
            panic!("loaded a NaN weight")
        };
        assert!(
            reason.contains("`model/outc.weight`") && reason.contains("NaN"),
            "{reason}"
        );

        // Multi-byte characters where the random stream's hex seed belongs: an error, no panic.
        // (64 bytes; the second byte pair splits an `é`.)
        let rng = format!(
            r#"{{"seed": "a{}a", "stream": 0, "word_pos": "0"}}"#,
            "é".repeat(31)
        );
        let crafted = with_metadata(&bytes, "rng", &rng);
        assert!(matches!(
            from_bytes(&crafted, &device),
            Err(LoadError::Corrupt(_))
        ));
        // Unchanged, it loads.
        assert!(from_bytes(&bytes, &device).is_ok());
    }

    /// Seeded corruptions of a whole checkpoint (bit flips, overwritten bytes, huge header
    /// lengths, truncations): each loads or is refused, none panics.
    #[test]
    fn corrupted_checkpoints_never_panic_the_loader() {
        use rand::{Rng, SeedableRng};
        let device = Device::flex();
        let learner = MetaLearner::new(tiny_config(), &device).unwrap();
        let bytes = to_bytes(&learner);
        let mut panics = Vec::new();
        for seed in 0..200u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut b = bytes.clone();
            // The header (its 8-byte length, then JSON) is where structure lives: aim there
            // half of the time.
            let header = 8 + u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
            let span = if seed % 2 == 0 { header } else { b.len() };
            match seed % 4 {
                0 | 1 => {
                    for _ in 0..rng.random_range(1..8) {
                        let i = rng.random_range(0..span);
                        b[i] ^= 1 << rng.random_range(0..8);
                    }
                }
                2 => {
                    let i = rng.random_range(0..span.saturating_sub(8));
                    b[i..i + 8].copy_from_slice(&u64::MAX.to_le_bytes()[..8]);
                }
                _ => b.truncate(rng.random_range(0..b.len())),
            }
            let loaded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                let _ = from_bytes(&b, &device);
            }));
            if loaded.is_err() {
                panics.push(seed);
            }
        }
        assert!(panics.is_empty(), "the loader panicked on seeds {panics:?}");
    }

    #[test]
    fn a_foreign_safetensors_file_is_incompatible() {
        let data = vec![0u8; 16];
        let view = TensorView::new(Dtype::F32, vec![4], &data).unwrap();
        let bytes = safetensors::serialize(vec![("weight", view)], None).unwrap();
        let err = from_bytes(&bytes, &Device::flex()).err().unwrap();
        assert!(
            matches!(&err, LoadError::Incompatible(r) if r.contains("format")),
            "{err:?}"
        );
    }
}
