//! Weights and inner-Adam states as one safetensors blob in memory, for sending between
//! processes (`metatrain`): named groups of weights (`<group>/<path>`) in f32, f16 or bf16, and
//! optionally an Adam state (`adam.m/<path>`, `adam.v/<path>`, steps in the `adam_steps`
//! metadata), always f32: second moments are squared gradients, far below f16's smallest
//! number, and rounding them to zero would turn Adam's step into a division by `eps`. First
//! moments are left out when `beta1 = 0` (the paper's), which never reads them again; they
//! decode as zeros.

use std::collections::{BTreeMap, HashMap};

use burn::prelude::*;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::adam::{InnerAdam, Moments};
use crate::weights::{Weight, Weights};

/// Number format of weights in a blob.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BlobDtype {
    /// Exact.
    #[default]
    F32,
    /// Half the bytes; 11-bit mantissa.
    F16,
    /// Half the bytes; f32's range, 8-bit mantissa.
    Bf16,
}

impl BlobDtype {
    /// Its name in configs and messages: `f32`, `f16`, `bf16`.
    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::F16 => "f16",
            Self::Bf16 => "bf16",
        }
    }

    /// The dtype named `name` ([`BlobDtype::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::F32, Self::F16, Self::Bf16]
            .into_iter()
            .find(|d| d.name() == name)
    }

    fn safetensors(self) -> Dtype {
        match self {
            Self::F32 => Dtype::F32,
            Self::F16 => Dtype::F16,
            Self::Bf16 => Dtype::BF16,
        }
    }

    fn bytes_of(self, values: &[f32]) -> Vec<u8> {
        match self {
            Self::F32 => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Self::F16 => values
                .iter()
                .flat_map(|&v| half::f16::from_f32(v).to_le_bytes())
                .collect(),
            Self::Bf16 => values
                .iter()
                .flat_map(|&v| half::bf16::from_f32(v).to_le_bytes())
                .collect(),
        }
    }
}

/// A blob that cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("weight blob: {0}")]
pub struct BlobError(pub String);

/// What a blob holds.
#[derive(Debug, Clone, Default)]
pub struct Blob {
    /// Weights by group name, then by module path.
    pub groups: BTreeMap<String, Weights>,
    /// The Adam state by module path, if the blob has one.
    pub adam: Option<BTreeMap<String, Moments>>,
}

fn values_of(t: &Tensor<1>) -> Vec<f32> {
    t.to_data().convert::<f32>().try_to_vec().expect("f32 data")
}

/// Encodes `groups` (each in its dtype) and `adam`'s state.
pub fn encode(groups: &[(&str, &Weights, BlobDtype)], adam: Option<&InnerAdam>) -> Vec<u8> {
    let mut buffers: Vec<(String, Vec<usize>, Dtype, Vec<u8>)> = Vec::new();
    for (group, weights, dtype) in groups {
        for (path, w) in &weights.entries {
            let bytes = dtype.bytes_of(&values_of(&w.value));
            buffers.push((
                format!("{group}/{path}"),
                w.shape.clone(),
                dtype.safetensors(),
                bytes,
            ));
        }
    }
    let mut metadata = HashMap::new();
    if let Some(adam) = adam {
        let mut steps = BTreeMap::new();
        for (path, m) in &adam.state {
            let n = m.m.dims()[0];
            let f32s = BlobDtype::F32;
            if adam.keeps_first_moment() {
                buffers.push((
                    format!("adam.m/{path}"),
                    vec![n],
                    Dtype::F32,
                    f32s.bytes_of(&values_of(&m.m)),
                ));
            }
            buffers.push((
                format!("adam.v/{path}"),
                vec![n],
                Dtype::F32,
                f32s.bytes_of(&values_of(&m.v)),
            ));
            steps.insert(path.clone(), m.step);
        }
        metadata.insert(
            "adam_steps".to_string(),
            serde_json::to_string(&steps).expect("json"),
        );
    }
    let views: Vec<(String, TensorView<'_>)> = buffers
        .iter()
        .map(|(name, shape, dtype, data)| {
            let view = TensorView::new(*dtype, shape.clone(), data).expect("view of its own data");
            (name.clone(), view)
        })
        .collect();
    safetensors::serialize(views, Some(metadata)).expect("in-memory safetensors")
}

/// Decodes a blob onto `device` (without autodiff).
pub fn decode(bytes: &[u8], device: &Device) -> Result<Blob, BlobError> {
    let err = |m: String| BlobError(m);
    let (_, header) =
        SafeTensors::read_metadata(bytes).map_err(|e| err(format!("not safetensors: {e}")))?;
    let tensors =
        SafeTensors::deserialize(bytes).map_err(|e| err(format!("not safetensors: {e}")))?;
    let device = device.clone().without_autodiff();
    let read = |name: &str| -> Result<Weight, BlobError> {
        let view = tensors
            .tensor(name)
            .map_err(|_| err(format!("no tensor `{name}`")))?;
        let data = view.data();
        let values: Vec<f32> = match view.dtype() {
            Dtype::F32 => data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            Dtype::F16 => data
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            Dtype::BF16 => data
                .chunks_exact(2)
                .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            other => return Err(err(format!("tensor `{name}` is {other:?}"))),
        };
        let n = values.len();
        Ok(Weight {
            shape: view.shape().to_vec(),
            value: Tensor::from_data(TensorData::new(values, [n]), &device),
        })
    };
    let mut blob = Blob::default();
    let mut m_of = BTreeMap::new();
    for name in tensors.names() {
        let Some((group, path)) = name.split_once('/') else {
            return Err(err(format!("tensor `{name}` has no group")));
        };
        match group {
            "adam.m" => {
                m_of.insert(path.to_string(), read(name)?);
            }
            "adam.v" => {}
            _ => {
                blob.groups
                    .entry(group.to_string())
                    .or_default()
                    .entries
                    .insert(path.to_string(), read(name)?);
            }
        }
    }
    let meta = header.metadata().clone().unwrap_or_default();
    if let Some(steps) = meta.get("adam_steps") {
        let steps: BTreeMap<String, u64> =
            serde_json::from_str(steps).map_err(|e| err(format!("metadata `adam_steps`: {e}")))?;
        let mut state = BTreeMap::new();
        for (path, step) in steps {
            let v = read(&format!("adam.v/{path}"))?;
            let m = match m_of.remove(&path) {
                Some(m) if m.shape != v.shape => {
                    return Err(err(format!(
                        "`adam.m/{path}` and `adam.v/{path}` differ in shape"
                    )));
                }
                Some(m) => m.value,
                None => Tensor::zeros(v.shape.clone(), &device),
            };
            state.insert(
                path,
                Moments {
                    step,
                    m,
                    v: v.value,
                },
            );
        }
        blob.adam = Some(state);
    }
    Ok(blob)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::adam::AdamSettings;

    fn weights(values: &[f32], device: &Device) -> Weights {
        let mut w = Weights::default();
        w.entries.insert(
            "a.weight".into(),
            Weight {
                shape: vec![values.len()],
                value: Tensor::from_floats(values, device),
            },
        );
        w
    }

    #[test]
    fn round_trips_exactly_in_f32_and_closely_in_half() {
        let device = Device::flex();
        let w = weights(&[0.1, -2.5, 1e-3, 7.0], &device);
        let mut adam = InnerAdam::new(AdamSettings::default());
        adam.state.insert(
            "a.weight".into(),
            Moments {
                step: 3,
                m: Tensor::from_floats([1e-9f32, 0.0, 2.0, -1.0], &device),
                v: Tensor::from_floats([1e-12f32, 0.0, 4.0, 1.0], &device),
            },
        );
        let bytes = encode(&[("phi", &w, BlobDtype::F32)], Some(&adam));
        let blob = decode(&bytes, &device).unwrap();
        blob.groups["phi"].entries["a.weight"]
            .value
            .clone()
            .into_data()
            .assert_eq(&w.entries["a.weight"].value.clone().into_data(), true);
        let state = blob.adam.unwrap();
        assert_eq!(state["a.weight"].step, 3);
        // Tiny second moments survive: the state is always f32.
        let v: Vec<f32> = state["a.weight"].v.to_data().try_to_vec().unwrap();
        assert_eq!(v[0], 1e-12);
        // beta1 = 0 (the paper's) never reads the first moment: it is not sent, and comes back
        // as zeros; with momentum it travels.
        let m: Vec<f32> = state["a.weight"].m.to_data().try_to_vec().unwrap();
        assert_eq!(m, [0.0; 4]);
        adam.settings.beta1 = 0.9;
        let with_m = encode(&[("phi", &w, BlobDtype::F32)], Some(&adam));
        assert!(with_m.len() > bytes.len());
        let m: Vec<f32> = decode(&with_m, &device).unwrap().adam.unwrap()["a.weight"]
            .m
            .to_data()
            .try_to_vec()
            .unwrap();
        assert_eq!(m, [1e-9, 0.0, 2.0, -1.0]);

        for dtype in [BlobDtype::F16, BlobDtype::Bf16] {
            let bytes = encode(&[("delta", &w, dtype)], None);
            let blob = decode(&bytes, &device).unwrap();
            assert!(blob.adam.is_none());
            let got: Vec<f32> = blob.groups["delta"].entries["a.weight"]
                .value
                .to_data()
                .try_to_vec()
                .unwrap();
            for (g, e) in got.iter().zip([0.1f32, -2.5, 1e-3, 7.0]) {
                assert!((g - e).abs() <= e.abs() * 8e-3, "{dtype:?}: {g} vs {e}");
            }
        }
    }

    #[test]
    fn garbage_is_an_error() {
        let device = Device::flex();
        assert!(decode(b"not a blob", &device).is_err());
    }
}
