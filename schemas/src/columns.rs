//! Building and reading the one-row record batches that carry messages. Reading checks every
//! type and length, so that a decoded message is always well formed.

use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    ListArray, RecordBatch, StringArray, UInt16Array, UInt32Array, UInt64Array,
};
use arrow_buffer::{Buffer, OffsetBuffer, ScalarBuffer};
use arrow_schema::{DataType, Field, FieldRef};

use crate::DecodeError;

pub fn fixed_list_type(item: DataType, len: i32) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new_list_field(item, false)), len)
}

pub fn list_type(item: DataType) -> DataType {
    DataType::List(Arc::new(Field::new_list_field(item, false)))
}

fn list_field(data_type: &DataType) -> FieldRef {
    match data_type {
        DataType::List(f) | DataType::FixedSizeList(f, _) => f.clone(),
        other => unreachable!("not a list type: {other}"),
    }
}

pub fn utf8(value: &str) -> ArrayRef {
    Arc::new(StringArray::from(vec![value]))
}

pub fn opt_utf8(value: Option<&str>) -> ArrayRef {
    Arc::new(StringArray::from(vec![value]))
}

pub fn u32(value: u32) -> ArrayRef {
    Arc::new(UInt32Array::from(vec![value]))
}

pub fn opt_u32(value: Option<u32>) -> ArrayRef {
    Arc::new(UInt32Array::from(vec![value]))
}

pub fn u64(value: u64) -> ArrayRef {
    Arc::new(UInt64Array::from(vec![value]))
}

pub fn f32(value: f32) -> ArrayRef {
    Arc::new(Float32Array::from(vec![value]))
}

pub fn opt_f32(value: Option<f32>) -> ArrayRef {
    Arc::new(Float32Array::from(vec![value]))
}

pub fn boolean(value: bool) -> ArrayRef {
    Arc::new(BooleanArray::from(vec![value]))
}

/// One binary value that shares `bytes` (no copy).
pub fn binary(bytes: Buffer) -> ArrayRef {
    let offsets = OffsetBuffer::from_lengths([bytes.len()]);
    Arc::new(BinaryArray::new(offsets, bytes, None))
}

pub fn opt_binary(bytes: Option<Buffer>) -> ArrayRef {
    match bytes {
        Some(b) => binary(b),
        None => Arc::new(BinaryArray::from(vec![None::<&[u8]>])),
    }
}

/// One fixed-size list of f64 (a matrix, row-major).
pub fn f64_fixed(values: &[f64]) -> ArrayRef {
    let data_type = fixed_list_type(DataType::Float64, values.len() as i32);
    let values: ArrayRef = Arc::new(Float64Array::from(values.to_vec()));
    Arc::new(FixedSizeListArray::new(
        list_field(&data_type),
        values.len() as i32,
        values,
        None,
    ))
}

/// One list whose items are the given array (which may be a fixed-size list itself).
pub fn list_of(item_type: DataType, items: ArrayRef) -> ArrayRef {
    let data_type = list_type(item_type);
    let offsets = OffsetBuffer::from_lengths([items.len()]);
    Arc::new(ListArray::new(list_field(&data_type), offsets, items, None))
}

pub fn u16_list(values: ScalarBuffer<u16>) -> ArrayRef {
    list_of(DataType::UInt16, Arc::new(UInt16Array::new(values, None)))
}

pub fn u32_list(values: Vec<u32>) -> ArrayRef {
    list_of(DataType::UInt32, Arc::new(UInt32Array::from(values)))
}

pub fn bool_list(values: Vec<bool>) -> ArrayRef {
    list_of(DataType::Boolean, Arc::new(BooleanArray::from(values)))
}

/// A list of fixed-size lists of `len` values each: `values.len() / len` rows.
pub fn fixed_rows(item: DataType, len: i32, values: ArrayRef) -> ArrayRef {
    let row_type = fixed_list_type(item, len);
    let rows: ArrayRef = Arc::new(FixedSizeListArray::new(
        list_field(&row_type),
        len,
        values,
        None,
    ));
    list_of(row_type, rows)
}

/// Typed access to row 0 of a batch whose schema has already been checked.
pub struct Row<'a> {
    pub batch: &'a RecordBatch,
}

impl<'a> Row<'a> {
    fn column<A: Array + 'static>(&self, name: &str) -> Result<&'a A, DecodeError> {
        self.batch
            .column_by_name(name)
            .and_then(|c| c.as_any().downcast_ref::<A>())
            .ok_or_else(|| DecodeError::Field {
                field: name.to_string(),
                what: "missing or of the wrong type".into(),
            })
    }

    fn non_null<A: Array + 'static>(&self, name: &str) -> Result<&'a A, DecodeError> {
        let c = self.column::<A>(name)?;
        if c.is_null(0) {
            return Err(DecodeError::Field {
                field: name.to_string(),
                what: "is null".into(),
            });
        }
        Ok(c)
    }

    pub fn utf8(&self, name: &str) -> Result<String, DecodeError> {
        Ok(self.non_null::<StringArray>(name)?.value(0).to_string())
    }

    pub fn opt_utf8(&self, name: &str) -> Result<Option<String>, DecodeError> {
        let c = self.column::<StringArray>(name)?;
        Ok((!c.is_null(0)).then(|| c.value(0).to_string()))
    }

    pub fn u32(&self, name: &str) -> Result<u32, DecodeError> {
        Ok(self.non_null::<UInt32Array>(name)?.value(0))
    }

    pub fn opt_u32(&self, name: &str) -> Result<Option<u32>, DecodeError> {
        let c = self.column::<UInt32Array>(name)?;
        Ok((!c.is_null(0)).then(|| c.value(0)))
    }

    pub fn u64(&self, name: &str) -> Result<u64, DecodeError> {
        Ok(self.non_null::<UInt64Array>(name)?.value(0))
    }

    pub fn f32(&self, name: &str) -> Result<f32, DecodeError> {
        Ok(self.non_null::<Float32Array>(name)?.value(0))
    }

    pub fn opt_f32(&self, name: &str) -> Result<Option<f32>, DecodeError> {
        let c = self.column::<Float32Array>(name)?;
        Ok((!c.is_null(0)).then(|| c.value(0)))
    }

    pub fn boolean(&self, name: &str) -> Result<bool, DecodeError> {
        Ok(self.non_null::<BooleanArray>(name)?.value(0))
    }

    /// The bytes of a binary value, sharing the decoded buffer (no copy).
    pub fn binary(&self, name: &str) -> Result<Buffer, DecodeError> {
        let c = self.non_null::<BinaryArray>(name)?;
        Ok(binary_value(c))
    }

    pub fn opt_binary(&self, name: &str) -> Result<Option<Buffer>, DecodeError> {
        let c = self.column::<BinaryArray>(name)?;
        Ok((!c.is_null(0)).then(|| binary_value(c)))
    }

    pub fn f64_fixed<const N: usize>(&self, name: &str) -> Result<[f64; N], DecodeError> {
        let c = self.non_null::<FixedSizeListArray>(name)?;
        let values = c.value(0);
        let values = values
            .as_any()
            .downcast_ref::<Float64Array>()
            .ok_or_else(|| self.wrong(name))?;
        values
            .values()
            .as_ref()
            .try_into()
            .map_err(|_| DecodeError::Field {
                field: name.to_string(),
                what: format!("holds {} values, {N} expected", values.len()),
            })
    }

    fn list_values(&self, name: &str) -> Result<ArrayRef, DecodeError> {
        Ok(self.non_null::<ListArray>(name)?.value(0))
    }

    pub fn u16_list(&self, name: &str) -> Result<ScalarBuffer<u16>, DecodeError> {
        let values = self.list_values(name)?;
        let values = values
            .as_any()
            .downcast_ref::<UInt16Array>()
            .ok_or_else(|| self.wrong(name))?;
        Ok(values.values().clone())
    }

    pub fn u32_list(&self, name: &str) -> Result<Vec<u32>, DecodeError> {
        let values = self.list_values(name)?;
        let values = values
            .as_any()
            .downcast_ref::<UInt32Array>()
            .ok_or_else(|| self.wrong(name))?;
        Ok(values.values().to_vec())
    }

    pub fn bool_list(&self, name: &str) -> Result<Vec<bool>, DecodeError> {
        let values = self.list_values(name)?;
        let values = values
            .as_any()
            .downcast_ref::<BooleanArray>()
            .ok_or_else(|| self.wrong(name))?;
        Ok(values.iter().map(|v| v.unwrap_or(false)).collect())
    }

    /// A list of fixed-size rows of `N` values each (f32 or f64 items, as `A`).
    pub fn fixed_rows<A, const N: usize>(
        &self,
        name: &str,
    ) -> Result<Vec<[A::Native; N]>, DecodeError>
    where
        A: Array + 'static + PrimitiveValues,
    {
        let rows = self.list_values(name)?;
        let rows = rows
            .as_any()
            .downcast_ref::<FixedSizeListArray>()
            .ok_or_else(|| self.wrong(name))?;
        if rows.value_length() as usize != N {
            return Err(DecodeError::Field {
                field: name.to_string(),
                what: format!("rows of {} values, {N} expected", rows.value_length()),
            });
        }
        let values = rows
            .values()
            .as_any()
            .downcast_ref::<A>()
            .ok_or_else(|| self.wrong(name))?;
        let all = values.native_values();
        let start = rows.offset() * N;
        let end = start + rows.len() * N;
        let slice = all.get(start..end).ok_or_else(|| self.wrong(name))?;
        Ok(slice
            .chunks_exact(N)
            .map(|c| c.try_into().expect("chunk of N"))
            .collect())
    }

    fn wrong(&self, name: &str) -> DecodeError {
        DecodeError::Field {
            field: name.to_string(),
            what: "has items of the wrong type".into(),
        }
    }
}

fn binary_value(c: &BinaryArray) -> Buffer {
    let offsets = c.value_offsets();
    let (start, end) = (offsets[0] as usize, offsets[1] as usize);
    c.values().slice_with_length(start, end - start)
}

/// Access to the native values of a primitive array.
pub trait PrimitiveValues {
    type Native: Copy;
    fn native_values(&self) -> &[Self::Native];
}

impl PrimitiveValues for Float32Array {
    type Native = f32;
    fn native_values(&self) -> &[f32] {
        self.values()
    }
}

impl PrimitiveValues for Float64Array {
    type Native = f64;
    fn native_values(&self) -> &[f64] {
        self.values()
    }
}
