//! Small `.npy` helpers: GraspNet stores intrinsics and camera poses as float arrays.

use std::path::Path;

use npyz::WriterBuilder;

use crate::DatasetError;

/// A float array read from a `.npy` file, converted to f64, with its shape.
pub struct FloatArray {
    pub shape: Vec<u64>,
    pub data: Vec<f64>,
}

/// Reads a float32 or float64 `.npy` file (C order).
pub fn read_float_array(path: &Path) -> Result<FloatArray, DatasetError> {
    let bytes = std::fs::read(path).map_err(|e| DatasetError::io(path, e))?;
    let npy = npyz::NpyFile::new(&bytes[..])
        .map_err(|e| DatasetError::invalid(path, format!("not a .npy file: {e}")))?;
    if npy.order() != npyz::Order::C {
        return Err(DatasetError::invalid(path, "expected a C-ordered array"));
    }
    let shape = npy.shape().to_vec();
    let type_str = npy.dtype().descr();
    let data = match type_str.as_str() {
        "'<f8'" => npy.into_vec::<f64>(),
        "'<f4'" => npy
            .into_vec::<f32>()
            .map(|v| v.into_iter().map(f64::from).collect()),
        other => {
            return Err(DatasetError::invalid(
                path,
                format!("expected a float32 or float64 array, found dtype {other}"),
            ));
        }
    }
    .map_err(|e| DatasetError::invalid(path, format!("truncated or corrupt array data: {e}")))?;
    let expected: u64 = shape.iter().product();
    if data.len() as u64 != expected {
        return Err(DatasetError::invalid(
            path,
            format!(
                "shape {shape:?} needs {expected} values, file holds {}",
                data.len()
            ),
        ));
    }
    Ok(FloatArray { shape, data })
}

/// Writes a float64 C-ordered `.npy` file (used by the scene generator and by tests).
pub fn write_f64_array(path: &Path, shape: &[u64], data: &[f64]) -> Result<(), DatasetError> {
    let mut out = Vec::new();
    {
        let mut writer = npyz::WriteOptions::<f64>::new()
            .default_dtype()
            .shape(shape)
            .writer(&mut out)
            .begin_nd()
            .map_err(|e| DatasetError::io(path, e))?;
        writer
            .extend(data.iter().copied())
            .map_err(|e| DatasetError::io(path, e))?;
        writer.finish().map_err(|e| DatasetError::io(path, e))?;
    }
    std::fs::write(path, out).map_err(|e| DatasetError::io(path, e))
}
