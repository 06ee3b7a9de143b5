//! The columns of the one-row record batches that carry messages. A message lists its
//! columns once, each a name and the part of the message it holds ([`column`]); the Rust
//! type of that part ([`Column`]) gives the Arrow type, the nullability, the array, and the
//! checks on reading. Reading checks every type and length, so that a decoded message is
//! always well formed.

use std::sync::Arc;

use arrow_array::types::{Float32Type, Float64Type, UInt16Type, UInt32Type, UInt64Type};
use arrow_array::{
    Array, ArrayRef, ArrowPrimitiveType, BinaryArray, BooleanArray, FixedSizeListArray,
    Float64Array, ListArray, PrimitiveArray, RecordBatch, StringArray,
};
use arrow_buffer::{ArrowNativeType, Buffer, OffsetBuffer, ScalarBuffer};
use arrow_schema::{DataType, Field, FieldRef};

use crate::DecodeError;

/// A Rust type that is one column of a message: its Arrow type, how to build the one-row
/// array of a value, and how to read the value back from that array.
pub trait Column: Sized {
    /// The Arrow array the column is read from.
    type Array: Array + 'static;
    /// Whether the value may be absent (an `Option`).
    const NULLABLE: bool = false;

    fn data_type() -> DataType;

    fn to_array(&self) -> ArrayRef;

    /// The value in row 0 of `array` (not null there), for column `name`.
    fn from_array(array: &Self::Array, name: &str) -> Result<Self, DecodeError>;

    /// Reads column `name` of `row`: present, of this type, not null.
    fn read(row: &Row<'_>, name: &str) -> Result<Self, DecodeError> {
        Self::from_array(row.non_null::<Self::Array>(name)?, name)
    }
}

/// A column type that can be left empty: `Option<Self>` is a column too.
pub trait Nullable: Column {
    /// The one-row array of a value that may be absent.
    fn optional_array(value: Option<&Self>) -> ArrayRef;
}

impl<T: Nullable> Column for Option<T> {
    type Array = T::Array;
    const NULLABLE: bool = true;

    fn data_type() -> DataType {
        T::data_type()
    }

    fn to_array(&self) -> ArrayRef {
        T::optional_array(self.as_ref())
    }

    fn from_array(array: &T::Array, name: &str) -> Result<Self, DecodeError> {
        T::from_array(array, name).map(Some)
    }

    fn read(row: &Row<'_>, name: &str) -> Result<Self, DecodeError> {
        let c = row.column::<T::Array>(name)?;
        if c.is_null(0) {
            return Ok(None);
        }
        Self::from_array(c, name)
    }
}

/// The field of column `name` holding a `T`.
fn field<T: Column>(name: &str) -> Field {
    Field::new(name, T::data_type(), T::NULLABLE)
}

/// One column of message `M`: its schema field and how to build its array from a message.
pub struct MessageColumn<M> {
    pub field: Field,
    to_array: Box<dyn Fn(&M) -> ArrayRef>,
}

impl<M> MessageColumn<M> {
    pub fn to_array(&self, message: &M) -> ArrayRef {
        (self.to_array)(message)
    }
}

/// Column `name`, holding the field of a message that `get` picks.
pub fn column<M: 'static, T: Column + 'static>(name: &str, get: fn(&M) -> &T) -> MessageColumn<M> {
    MessageColumn {
        field: field::<T>(name),
        to_array: Box::new(move |m| get(m).to_array()),
    }
}

/// Column `name`, holding a value that `value` computes from a message (one part of a field).
pub fn computed<M: 'static, T: Column>(
    name: &str,
    value: impl Fn(&M) -> T + 'static,
) -> MessageColumn<M> {
    MessageColumn {
        field: field::<T>(name),
        to_array: Box::new(move |m| value(m).to_array()),
    }
}

fn fixed_list_type(item: DataType, len: i32) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new_list_field(item, false)), len)
}

fn list_type(item: DataType) -> DataType {
    DataType::List(Arc::new(Field::new_list_field(item, false)))
}

fn list_field(data_type: &DataType) -> FieldRef {
    match data_type {
        DataType::List(f) | DataType::FixedSizeList(f, _) => f.clone(),
        other => unreachable!("not a list type: {other}"),
    }
}

/// One string value.
pub fn utf8(value: &str) -> ArrayRef {
    Arc::new(StringArray::from(vec![value]))
}

impl Column for String {
    type Array = StringArray;

    fn data_type() -> DataType {
        DataType::Utf8
    }

    fn to_array(&self) -> ArrayRef {
        utf8(self)
    }

    fn from_array(array: &StringArray, _: &str) -> Result<Self, DecodeError> {
        Ok(array.value(0).to_string())
    }
}

impl Nullable for String {
    fn optional_array(value: Option<&Self>) -> ArrayRef {
        Arc::new(StringArray::from(vec![value.map(String::as_str)]))
    }
}

/// A number stored as an Arrow primitive column.
pub trait Primitive: ArrowNativeType {
    type Arrow: ArrowPrimitiveType<Native = Self>;
}

impl Primitive for u16 {
    type Arrow = UInt16Type;
}

impl Primitive for u32 {
    type Arrow = UInt32Type;
}

impl Primitive for u64 {
    type Arrow = UInt64Type;
}

impl Primitive for f32 {
    type Arrow = Float32Type;
}

impl Primitive for f64 {
    type Arrow = Float64Type;
}

impl<T: Primitive> Column for T {
    type Array = PrimitiveArray<T::Arrow>;

    fn data_type() -> DataType {
        T::Arrow::DATA_TYPE
    }

    fn to_array(&self) -> ArrayRef {
        Arc::new(PrimitiveArray::<T::Arrow>::new(vec![*self].into(), None))
    }

    fn from_array(array: &Self::Array, _: &str) -> Result<Self, DecodeError> {
        Ok(array.value(0))
    }
}

impl<T: Primitive> Nullable for T {
    fn optional_array(value: Option<&Self>) -> ArrayRef {
        Arc::new(PrimitiveArray::<T::Arrow>::from_iter([value.copied()]))
    }
}

impl Column for bool {
    type Array = BooleanArray;

    fn data_type() -> DataType {
        DataType::Boolean
    }

    fn to_array(&self) -> ArrayRef {
        Arc::new(BooleanArray::from(vec![*self]))
    }

    fn from_array(array: &BooleanArray, _: &str) -> Result<Self, DecodeError> {
        Ok(array.value(0))
    }
}

/// One binary value that shares `bytes` (no copy).
fn binary(bytes: Buffer) -> ArrayRef {
    let offsets = OffsetBuffer::from_lengths([bytes.len()]);
    Arc::new(BinaryArray::new(offsets, bytes, None))
}

/// The bytes of row 0, sharing the decoded buffer (no copy).
fn binary_value(c: &BinaryArray) -> Buffer {
    let offsets = c.value_offsets();
    let (start, end) = (offsets[0] as usize, offsets[1] as usize);
    c.values().slice_with_length(start, end - start)
}

/// Bytes shared with the message (pixels): no copy either way.
impl Column for Buffer {
    type Array = BinaryArray;

    fn data_type() -> DataType {
        DataType::Binary
    }

    fn to_array(&self) -> ArrayRef {
        binary(self.clone())
    }

    fn from_array(array: &BinaryArray, _: &str) -> Result<Self, DecodeError> {
        Ok(binary_value(array))
    }
}

impl Nullable for Buffer {
    fn optional_array(value: Option<&Self>) -> ArrayRef {
        match value {
            Some(b) => b.to_array(),
            None => Arc::new(BinaryArray::from(vec![None::<&[u8]>])),
        }
    }
}

/// Bytes the message owns: copied in and out.
impl Column for Vec<u8> {
    type Array = BinaryArray;

    fn data_type() -> DataType {
        DataType::Binary
    }

    fn to_array(&self) -> ArrayRef {
        binary(Buffer::from_slice_ref(self))
    }

    fn from_array(array: &BinaryArray, _: &str) -> Result<Self, DecodeError> {
        Ok(binary_value(array).to_vec())
    }
}

impl Nullable for Vec<u8> {
    fn optional_array(value: Option<&Self>) -> ArrayRef {
        Buffer::optional_array(value.map(Buffer::from_slice_ref).as_ref())
    }
}

/// `items`, which must be an `A`, seen through `read`.
fn items_as<A: Array + 'static, R>(
    items: &ArrayRef,
    name: &str,
    read: impl FnOnce(&A) -> R,
) -> Result<R, DecodeError> {
    items
        .as_any()
        .downcast_ref::<A>()
        .map(read)
        .ok_or_else(|| DecodeError::field(name, "has items of the wrong type"))
}

/// A matrix, row-major: one fixed-size list of `N` values.
impl<const N: usize> Column for [f64; N] {
    type Array = FixedSizeListArray;

    fn data_type() -> DataType {
        fixed_list_type(DataType::Float64, N as i32)
    }

    fn to_array(&self) -> ArrayRef {
        let data_type = Self::data_type();
        let values: ArrayRef = Arc::new(Float64Array::from(self.to_vec()));
        Arc::new(FixedSizeListArray::new(
            list_field(&data_type),
            N as i32,
            values,
            None,
        ))
    }

    fn from_array(array: &FixedSizeListArray, name: &str) -> Result<Self, DecodeError> {
        items_as(&array.value(0), name, |values: &Float64Array| {
            values.values().as_ref().try_into().map_err(|_| {
                DecodeError::field(name, format!("holds {} values, {N} expected", values.len()))
            })
        })?
    }
}

/// One list whose items are the given array (which may be a fixed-size list itself).
fn list_of(item_type: DataType, items: ArrayRef) -> ArrayRef {
    let data_type = list_type(item_type);
    let offsets = OffsetBuffer::from_lengths([items.len()]);
    Arc::new(ListArray::new(list_field(&data_type), offsets, items, None))
}

/// A list of numbers shared with the message (depth pixels): no copy either way.
impl<T: Primitive> Column for ScalarBuffer<T> {
    type Array = ListArray;

    fn data_type() -> DataType {
        list_type(T::Arrow::DATA_TYPE)
    }

    fn to_array(&self) -> ArrayRef {
        let items = Arc::new(PrimitiveArray::<T::Arrow>::new(self.clone(), None));
        list_of(T::Arrow::DATA_TYPE, items)
    }

    fn from_array(array: &ListArray, name: &str) -> Result<Self, DecodeError> {
        items_as(&array.value(0), name, |v: &PrimitiveArray<T::Arrow>| {
            v.values().clone()
        })
    }
}

/// A list of numbers the message owns (click coordinates).
impl<T: Primitive> Column for Vec<T> {
    type Array = ListArray;

    fn data_type() -> DataType {
        ScalarBuffer::<T>::data_type()
    }

    fn to_array(&self) -> ArrayRef {
        ScalarBuffer::from(self.clone()).to_array()
    }

    fn from_array(array: &ListArray, name: &str) -> Result<Self, DecodeError> {
        ScalarBuffer::<T>::from_array(array, name).map(|v| v.to_vec())
    }
}

impl Column for Vec<bool> {
    type Array = ListArray;

    fn data_type() -> DataType {
        list_type(DataType::Boolean)
    }

    fn to_array(&self) -> ArrayRef {
        let items = Arc::new(BooleanArray::from(self.clone()));
        list_of(DataType::Boolean, items)
    }

    fn from_array(array: &ListArray, name: &str) -> Result<Self, DecodeError> {
        items_as(&array.value(0), name, |v: &BooleanArray| {
            v.iter().map(|b| b.unwrap_or(false)).collect()
        })
    }
}

/// A list of rows of `N` numbers each (grasps, poses).
impl<T: Primitive, const N: usize> Column for Vec<[T; N]> {
    type Array = ListArray;

    fn data_type() -> DataType {
        list_type(fixed_list_type(T::Arrow::DATA_TYPE, N as i32))
    }

    fn to_array(&self) -> ArrayRef {
        let flat: Vec<T> = self.iter().flatten().copied().collect();
        let values: ArrayRef = Arc::new(PrimitiveArray::<T::Arrow>::new(flat.into(), None));
        let row_type = fixed_list_type(T::Arrow::DATA_TYPE, N as i32);
        let rows: ArrayRef = Arc::new(FixedSizeListArray::new(
            list_field(&row_type),
            N as i32,
            values,
            None,
        ));
        list_of(row_type, rows)
    }

    fn from_array(array: &ListArray, name: &str) -> Result<Self, DecodeError> {
        items_as(&array.value(0), name, |rows: &FixedSizeListArray| {
            if rows.value_length() as usize != N {
                return Err(DecodeError::field(
                    name,
                    format!("rows of {} values, {N} expected", rows.value_length()),
                ));
            }
            let wrong = || DecodeError::field(name, "has items of the wrong type");
            let values = rows
                .values()
                .as_any()
                .downcast_ref::<PrimitiveArray<T::Arrow>>()
                .ok_or_else(wrong)?;
            let start = rows.offset() * N;
            let end = start + rows.len() * N;
            let slice = values.values().get(start..end).ok_or_else(wrong)?;
            Ok(slice
                .chunks_exact(N)
                .map(|c| c.try_into().expect("chunk of N"))
                .collect())
        })?
    }
}

/// Typed access to row 0 of a batch whose schema has already been checked.
pub struct Row<'a> {
    pub batch: &'a RecordBatch,
}

impl<'a> Row<'a> {
    /// The value of column `name`.
    pub fn get<T: Column>(&self, name: &str) -> Result<T, DecodeError> {
        T::read(self, name)
    }

    fn column<A: Array + 'static>(&self, name: &str) -> Result<&'a A, DecodeError> {
        self.batch
            .column_by_name(name)
            .and_then(|c| c.as_any().downcast_ref::<A>())
            .ok_or_else(|| DecodeError::field(name, "missing or of the wrong type"))
    }

    fn non_null<A: Array + 'static>(&self, name: &str) -> Result<&'a A, DecodeError> {
        let c = self.column::<A>(name)?;
        if c.is_null(0) {
            return Err(DecodeError::field(name, "is null"));
        }
        Ok(c)
    }
}
