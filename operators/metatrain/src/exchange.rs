//! What crosses Zenoh between the coordinator and a worker, and back into the learner: a
//! weight version out, a task result in. Both directions of each live here, with their tests.

use std::collections::BTreeMap;

use arrow_buffer::Buffer;
use gasflow_fewshot::adam::{InnerAdam, Moments};
use gasflow_fewshot::reptile::{InnerAdamState, MetaLearner, TaskOutcome, TrainConfig};
use gasflow_fewshot::weight_blob::{self, BlobDtype};
use gasflow_fewshot::weights::{Selection, Weights};
use gasflow_fewshot::{Device, UNet};
use gasflow_schemas::{MetaTask, MetaTaskResult, MetaWeights};

/// The weight version the learner's next iteration starts from: its parameters and, in
/// `per_iteration` mode, its Adam state.
pub fn weights_message(
    run: &str,
    learner: &MetaLearner,
    shards: &str,
    wire: BlobDtype,
) -> MetaWeights {
    let theta = Weights::of(&learner.model, Selection::Parameters);
    let adam = match learner.config.reptile.inner_adam_state {
        InnerAdamState::PerIteration => Some(&learner.adam),
        InnerAdamState::Carried => None,
    };
    MetaWeights {
        run: run.to_string(),
        version: learner.iteration,
        config: serde_json::to_string(&learner.config).expect("config serialises"),
        shards: shards.to_string(),
        wire: wire.name().to_string(),
        tensors: Buffer::from_vec(weight_blob::encode(&[("model", &theta, wire)], adam)),
    }
}

/// An Adam state as the payload of a `carried`-mode task.
pub fn adam_blob(adam: &InnerAdam) -> Buffer {
    Buffer::from_vec(weight_blob::encode(&[], Some(adam)))
}

/// A weight version as a worker holds it.
pub struct Version {
    pub run: String,
    pub version: u64,
    pub config: TrainConfig,
    pub shards: String,
    pub wire: BlobDtype,
    /// The meta-model theta, on the worker's autodiff device.
    pub theta: UNet,
    /// Its parameters (to compute deltas).
    theta_weights: Weights,
    /// The iteration's Adam state (`per_iteration` mode).
    pub adam: Option<InnerAdam>,
}

impl Version {
    /// Reads a weight version onto `device`.
    pub fn from_message(message: &MetaWeights, device: &Device) -> Result<Self, String> {
        let config: TrainConfig = serde_json::from_str(&message.config)
            .map_err(|e| format!("the coordinator's config: {e}"))?;
        config
            .validate()
            .map_err(|e| format!("the coordinator's config: {e}"))?;
        let wire = BlobDtype::from_name(&message.wire)
            .ok_or_else(|| format!("unknown wire format `{}`", message.wire))?;
        let blob =
            weight_blob::decode(message.tensors.as_slice(), device).map_err(|e| e.to_string())?;
        let theta_weights = blob.groups.get("model").cloned().unwrap_or_default();
        let device = device.clone().autodiff();
        let theta = theta_weights
            .apply_to(config.model.init(&device), Selection::Parameters)
            .map_err(|e| format!("the weights do not fit the config's model: {e}"))?;
        let adam = blob.adam.map(|state| InnerAdam {
            settings: config.reptile.inner_adam,
            state,
        });
        Ok(Self {
            run: message.run.clone(),
            version: message.version,
            config,
            shards: message.shards.clone(),
            wire,
            theta,
            theta_weights,
            adam,
        })
    }

    /// The Adam state task `task` starts from: the iteration's, or the one it carries.
    pub fn adam_for(&self, task: &MetaTask, device: &Device) -> Result<InnerAdam, String> {
        let settings = self.config.reptile.inner_adam;
        match (&task.adam, &self.adam) {
            (Some(bytes), _) => {
                let blob =
                    weight_blob::decode(bytes.as_slice(), device).map_err(|e| e.to_string())?;
                Ok(InnerAdam {
                    settings,
                    state: blob.adam.unwrap_or_default(),
                })
            }
            (None, Some(adam)) => Ok(adam.clone()),
            (None, None) => Ok(InnerAdam::new(settings)),
        }
    }

    /// The result message of `task`: phi exactly in f32, else its change in the wire dtype,
    /// with the Adam state after the task.
    pub fn result(
        &self,
        task: &MetaTask,
        outcome: &TaskOutcome,
        adam: &InnerAdam,
        compute_s: f64,
        worker: &str,
    ) -> MetaTaskResult {
        let tensors = match self.wire {
            BlobDtype::F32 => {
                weight_blob::encode(&[("phi", &outcome.phi, BlobDtype::F32)], Some(adam))
            }
            dtype => {
                let delta = outcome.phi.add(&self.theta_weights.scale(-1.0));
                weight_blob::encode(&[("delta", &delta, dtype)], Some(adam))
            }
        };
        MetaTaskResult {
            run: self.run.clone(),
            version: self.version,
            slot: task.slot,
            task: task.task,
            loss: outcome.loss,
            compute_s,
            worker: worker.to_string(),
            tensors: Buffer::from_vec(tensors),
        }
    }
}

/// A worker's result back as the learner's: phi (theta + delta for a half-precision result) and
/// the Adam state after the task.
pub fn outcome_of(
    result: &MetaTaskResult,
    theta: &Weights,
    settings: gasflow_fewshot::AdamSettings,
    device: &Device,
) -> Result<(TaskOutcome, InnerAdam), String> {
    let mut blob =
        weight_blob::decode(result.tensors.as_slice(), device).map_err(|e| e.to_string())?;
    let phi = if let Some(phi) = blob.groups.remove("phi") {
        phi
    } else if let Some(delta) = blob.groups.remove("delta") {
        check_paths(theta, &delta)?;
        theta.add(&delta)
    } else {
        return Err("no `phi` or `delta` tensors".into());
    };
    check_paths(theta, &phi)?;
    let state: BTreeMap<String, Moments> = blob.adam.ok_or("no Adam state")?;
    Ok((
        TaskOutcome {
            phi,
            loss: result.loss,
        },
        InnerAdam { settings, state },
    ))
}

/// The first parameter of `weights` that holds a NaN or an infinity: a diverged inner loop.
pub fn first_non_finite(weights: &Weights) -> Option<&str> {
    weights.entries.iter().find_map(|(path, w)| {
        let sum = w.value.clone().sum().into_scalar::<f32>();
        (!sum.is_finite()).then_some(path.as_str())
    })
}

/// The result must have every parameter theta has, with its shape.
fn check_paths(theta: &Weights, other: &Weights) -> Result<(), String> {
    for (path, w) in &theta.entries {
        match other.entries.get(path) {
            Some(o) if o.shape == w.shape => {}
            Some(o) => {
                return Err(format!(
                    "`{path}` has shape {:?}, not {:?}",
                    o.shape, w.shape
                ));
            }
            None => return Err(format!("no tensor for `{path}`")),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use gasflow_fewshot::UNetConfig;
    use gasflow_fewshot::reptile::adapt_task;
    use gasflow_fewshot::synthetic::{SyntheticTasks, generate_tasks};

    fn learner(state: InnerAdamState) -> MetaLearner {
        let mut config = TrainConfig::default();
        config.model = UNetConfig::new().with_base_width(2).with_depth(2);
        config.reptile.image_size = 32;
        config.reptile.inner_steps = 2;
        config.reptile.inner_adam_state = state;
        MetaLearner::new(config, &Device::flex()).unwrap()
    }

    #[test]
    fn a_diverged_result_is_found() {
        let l = learner(InnerAdamState::PerIteration);
        let mut w = Weights::of(&l.model, Selection::Parameters);
        assert_eq!(first_non_finite(&w), None);
        let entry = w.entries.get_mut("outc.bias").unwrap();
        entry.value = entry.value.clone().mul_scalar(f32::NAN);
        assert_eq!(first_non_finite(&w), Some("outc.bias"));
    }

    #[test]
    fn a_task_computed_from_the_messages_equals_the_local_one() {
        let tasks = generate_tasks(
            &SyntheticTasks {
                tasks: 1,
                size: 32,
                ..Default::default()
            },
            3,
        );
        let device = Device::flex();
        for (state, wire) in [
            (InnerAdamState::PerIteration, BlobDtype::F32),
            (InnerAdamState::Carried, BlobDtype::F32),
            (InnerAdamState::PerIteration, BlobDtype::F16),
        ] {
            let l = learner(state);
            let message = weights_message("run", &l, "digest", wire);
            let version = Version::from_message(&message, &device).unwrap();
            let task = MetaTask {
                run: "run".into(),
                version: 0,
                slot: 0,
                task: 0,
                seed: 11,
                adam: (state == InnerAdamState::Carried).then(|| adam_blob(&l.adam)),
            };
            let mut adam = version.adam_for(&task, &device).unwrap();
            let r = &version.config.reptile;
            let outcome = adapt_task(
                &version.theta,
                &mut adam,
                &tasks[0],
                11,
                r,
                &device.clone().autodiff(),
            )
            .unwrap();
            let result = version.result(&task, &outcome, &adam, 0.1, "w");
            let theta = Weights::of(&l.model, Selection::Parameters);
            let (back, back_adam) = outcome_of(&result, &theta, r.inner_adam, &device).unwrap();

            let mut local_adam = l.adam.clone();
            let local =
                adapt_task(&l.model, &mut local_adam, &tasks[0], 11, r, l.device()).unwrap();
            let path = "outc.weight";
            let got: Vec<f32> = back.phi.entries[path].value.to_data().try_to_vec().unwrap();
            let want: Vec<f32> = local.phi.entries[path]
                .value
                .to_data()
                .try_to_vec()
                .unwrap();
            if wire == BlobDtype::F32 {
                assert_eq!(got, want, "{state:?}");
                assert_eq!(back.loss, local.loss);
            } else {
                for (g, w) in got.iter().zip(&want) {
                    assert!((g - w).abs() < 1e-5, "{g} vs {w}");
                }
            }
            assert_eq!(back_adam.state[path].step, 2);
        }
    }
}
