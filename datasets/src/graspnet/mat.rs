//! A small MATLAB Level-5 MAT-file reader and writer, for GraspNet's `meta/NNNN.mat`.
//!
//! Supported: little- and big-endian files, `miCOMPRESSED` (zlib) elements, the short
//! ("small data element") tag form, and numeric matrices of every class (double, single,
//! int8..uint64), real part only. Cells, structs, sparse, char and complex arrays are skipped
//! (listed in [`MatFile::skipped`]) rather than refused, so a file with extra variables still
//! reads. Every length is checked against the bytes present: corrupt input is an error, never a
//! panic, and decompression is bounded.

use std::io::Read;
use std::path::Path;

use crate::DatasetError;

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;

/// MATLAB array classes (`mxDOUBLE_CLASS` = 6, ...).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MatClass {
    Double,
    Single,
    Int8,
    UInt8,
    Int16,
    UInt16,
    Int32,
    UInt32,
    Int64,
    UInt64,
}

impl MatClass {
    fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            6 => Self::Double,
            7 => Self::Single,
            8 => Self::Int8,
            9 => Self::UInt8,
            10 => Self::Int16,
            11 => Self::UInt16,
            12 => Self::Int32,
            13 => Self::UInt32,
            14 => Self::Int64,
            15 => Self::UInt64,
            _ => return None,
        })
    }

    fn code(self) -> u8 {
        match self {
            Self::Double => 6,
            Self::Single => 7,
            Self::Int8 => 8,
            Self::UInt8 => 9,
            Self::Int16 => 10,
            Self::UInt16 => 11,
            Self::Int32 => 12,
            Self::UInt32 => 13,
            Self::Int64 => 14,
            Self::UInt64 => 15,
        }
    }
}

/// One numeric variable. `data` is in MATLAB's column-major order, converted to f64
/// (int64 values above 2^53 lose precision; GraspNet's are small ids).
#[derive(Clone, Debug, PartialEq)]
pub struct MatArray {
    pub name: String,
    pub class: MatClass,
    pub dims: Vec<usize>,
    pub data: Vec<f64>,
}

impl MatArray {
    /// The element at a multi-index (column-major), or `None` when out of range.
    pub fn at(&self, index: &[usize]) -> Option<f64> {
        if index.len() > self.dims.len().max(1) && index[self.dims.len()..].iter().any(|&i| i != 0)
        {
            return None;
        }
        let mut flat = 0usize;
        let mut stride = 1usize;
        for (k, &i) in index.iter().enumerate() {
            let d = self.dims.get(k).copied().unwrap_or(1);
            if i >= d {
                return None;
            }
            flat += i * stride;
            stride *= d;
        }
        self.data.get(flat).copied()
    }
}

/// The numeric variables of a MAT file, in file order.
#[derive(Clone, Debug, Default)]
pub struct MatFile {
    pub arrays: Vec<MatArray>,
    /// Names of variables that were skipped (unsupported class or complex).
    pub skipped: Vec<String>,
}

impl MatFile {
    pub fn get(&self, name: &str) -> Option<&MatArray> {
        self.arrays.iter().find(|a| a.name == name)
    }
}

/// What is wrong with the bytes of a MAT v5 file; positions are byte offsets into the file
/// (or, inside a compressed element, into its decompressed bytes).
#[derive(Debug, thiserror::Error)]
pub enum MatError {
    #[error("{len} bytes, shorter than the 128-byte header")]
    ShortHeader { len: usize },
    #[error(
        "header does not start with `MATLAB 5.0 MAT-file` (v4 and v7.3/HDF5 files are not supported)"
    )]
    NotVersion5,
    #[error("bad endian indicator {found:?}, expected `IM` or `MI`")]
    EndianIndicator { found: [u8; 2] },
    #[error("corrupt zlib stream in a compressed element: {0}")]
    Zlib(#[source] std::io::Error),
    #[error("compressed element holds data type {found}, expected a matrix (14)")]
    CompressedNotMatrix { found: u32 },
    #[error("top-level element of data type {found}, expected a matrix (14) or compressed (15)")]
    TopLevelNotMatrix { found: u32 },
    #[error("truncated at byte {at}")]
    Truncated { at: usize },
    #[error("small element at byte {at} claims {size} bytes (at most 4)")]
    SmallElementTooLong { at: usize, size: u32 },
    #[error("truncated small element")]
    TruncatedSmallElement,
    #[error("element size overflows")]
    ElementSizeOverflow,
    #[error("element at byte {at} claims {size} bytes, only {remain} remain")]
    ElementTruncated {
        at: usize,
        size: usize,
        remain: usize,
    },
    #[error("matrix without an array-flags subelement")]
    NoArrayFlags,
    #[error("matrix without an int32 dimensions subelement")]
    NoDimensions,
    #[error("negative dimension {0}")]
    NegativeDimension(i32),
    #[error("matrix without an array-name subelement")]
    NoArrayName,
    #[error("dimensions overflow")]
    DimensionsOverflow,
    #[error("variable `{name}` has dimensions {dims:?} ({count} values) but holds {held}")]
    ValueCount {
        name: String,
        dims: Vec<usize>,
        count: usize,
        held: usize,
    },
    #[error("{len} bytes of data type {ty} is not a whole number of values")]
    PartialValue { len: usize, ty: u32 },
    #[error("numeric data of unsupported data type {0}")]
    UnsupportedDataType(u32),
}

/// Decompressed bytes allowed per compressed element (GraspNet's are a few hundred bytes).
const MAX_INFLATED: u64 = 256 << 20;

/// Reads a MAT v5 file.
pub fn read_mat(path: &Path) -> Result<MatFile, DatasetError> {
    let bytes = std::fs::read(path).map_err(|e| DatasetError::io(path, e))?;
    parse_mat(&bytes)
        .map_err(|what| DatasetError::invalid(path, format!("not a readable MAT v5 file: {what}")))
}

/// Parses MAT v5 bytes; the error says what was wrong.
pub fn parse_mat(bytes: &[u8]) -> Result<MatFile, MatError> {
    if bytes.len() < 128 {
        return Err(MatError::ShortHeader { len: bytes.len() });
    }
    if !bytes.starts_with(b"MATLAB 5.0 MAT-file") {
        return Err(MatError::NotVersion5);
    }
    let big = match [bytes[126], bytes[127]] {
        [b'I', b'M'] => false,
        [b'M', b'I'] => true,
        found => return Err(MatError::EndianIndicator { found }),
    };
    let mut out = MatFile::default();
    let mut cur = Cursor {
        bytes,
        pos: 128,
        big,
    };
    while cur.pos < bytes.len() {
        // Trailing zero padding is tolerated.
        if bytes[cur.pos..].iter().all(|&b| b == 0) {
            break;
        }
        let (ty, data) = cur.element()?;
        match ty {
            MI_COMPRESSED => {
                let mut inflated = Vec::new();
                flate2::read::ZlibDecoder::new(data)
                    .take(MAX_INFLATED)
                    .read_to_end(&mut inflated)
                    .map_err(MatError::Zlib)?;
                let mut inner = Cursor {
                    bytes: &inflated,
                    pos: 0,
                    big,
                };
                let (ity, idata) = inner.element()?;
                if ity != MI_MATRIX {
                    return Err(MatError::CompressedNotMatrix { found: ity });
                }
                read_matrix(idata, big, &mut out)?;
            }
            MI_MATRIX => read_matrix(data, big, &mut out)?,
            found => return Err(MatError::TopLevelNotMatrix { found }),
        }
    }
    Ok(out)
}

struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
    big: bool,
}

impl<'a> Cursor<'a> {
    fn u32_at(&self, at: usize) -> Result<u32, MatError> {
        let b: [u8; 4] = self
            .bytes
            .get(at..at + 4)
            .ok_or(MatError::Truncated { at })?
            .try_into()
            .expect("4 bytes");
        Ok(if self.big {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    }

    /// Reads one data element tag and its payload, advancing past the 8-byte padding
    /// (compressed elements are not padded).
    fn element(&mut self) -> Result<(u32, &'a [u8]), MatError> {
        let word = self.u32_at(self.pos)?;
        // Small data element: size in the upper 16 bits, data in the next 4 bytes.
        // Both byte orders put the size in the upper half of the word as read.
        let (small_size, small_ty) = (word >> 16, word & 0xffff);
        if small_size != 0 {
            if small_size > 4 {
                return Err(MatError::SmallElementTooLong {
                    at: self.pos,
                    size: small_size,
                });
            }
            let start = self.pos + 4;
            let data = self
                .bytes
                .get(start..start + small_size as usize)
                .ok_or(MatError::TruncatedSmallElement)?;
            self.pos += 8;
            return Ok((small_ty, data));
        }
        let ty = word;
        let size = self.u32_at(self.pos + 4)? as usize;
        let start = self.pos + 8;
        let end = start
            .checked_add(size)
            .ok_or(MatError::ElementSizeOverflow)?;
        let data = self
            .bytes
            .get(start..end)
            .ok_or_else(|| MatError::ElementTruncated {
                at: self.pos,
                size,
                remain: self.bytes.len().saturating_sub(start),
            })?;
        self.pos = if ty == MI_COMPRESSED {
            end
        } else {
            end.div_ceil(8) * 8
        };
        Ok((ty, data))
    }
}

fn read_matrix(data: &[u8], big: bool, out: &mut MatFile) -> Result<(), MatError> {
    if data.is_empty() {
        return Ok(()); // an empty matrix element is legal
    }
    let mut cur = Cursor {
        bytes: data,
        pos: 0,
        big,
    };
    let (fty, flags) = cur.element()?;
    if fty != MI_UINT32 || flags.len() < 8 {
        return Err(MatError::NoArrayFlags);
    }
    let flag_word = if big {
        u32::from_be_bytes(flags[0..4].try_into().expect("4"))
    } else {
        u32::from_le_bytes(flags[0..4].try_into().expect("4"))
    };
    let class_code = (flag_word & 0xff) as u8;
    let complex = flag_word & 0x0800 != 0;
    let (dty, dims_raw) = cur.element()?;
    if dty != MI_INT32 || dims_raw.len() % 4 != 0 || dims_raw.is_empty() {
        return Err(MatError::NoDimensions);
    }
    let mut dims = Vec::new();
    for c in dims_raw.chunks_exact(4) {
        let v = if big {
            i32::from_be_bytes(c.try_into().expect("4"))
        } else {
            i32::from_le_bytes(c.try_into().expect("4"))
        };
        if v < 0 {
            return Err(MatError::NegativeDimension(v));
        }
        dims.push(v as usize);
    }
    let (nty, name_raw) = cur.element()?;
    if nty != MI_INT8 && nty != MI_UTF8 {
        return Err(MatError::NoArrayName);
    }
    let name = String::from_utf8_lossy(name_raw).into_owned();
    let Some(class) = MatClass::from_code(class_code) else {
        out.skipped.push(name);
        return Ok(());
    };
    if complex {
        out.skipped.push(name);
        return Ok(());
    }
    let count = dims
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or(MatError::DimensionsOverflow)?;
    let (rty, real) = cur.element()?;
    let values = numbers(rty, real, big)?;
    if values.len() != count {
        return Err(MatError::ValueCount {
            name,
            dims,
            count,
            held: values.len(),
        });
    }
    out.arrays.push(MatArray {
        name,
        class,
        dims,
        data: values,
    });
    Ok(())
}

fn numbers(ty: u32, raw: &[u8], big: bool) -> Result<Vec<f64>, MatError> {
    macro_rules! conv {
        ($t:ty, $n:expr) => {{
            if raw.len() % $n != 0 {
                return Err(MatError::PartialValue { len: raw.len(), ty });
            }
            raw.chunks_exact($n)
                .map(|c| {
                    let a = c.try_into().expect("width");
                    (if big {
                        <$t>::from_be_bytes(a)
                    } else {
                        <$t>::from_le_bytes(a)
                    }) as f64
                })
                .collect()
        }};
    }
    Ok(match ty {
        MI_INT8 => raw.iter().map(|&b| b as i8 as f64).collect(),
        MI_UINT8 => raw.iter().map(|&b| b as f64).collect(),
        MI_INT16 => conv!(i16, 2),
        MI_UINT16 => conv!(u16, 2),
        MI_INT32 => conv!(i32, 4),
        MI_UINT32 => conv!(u32, 4),
        MI_SINGLE => conv!(f32, 4),
        MI_DOUBLE => conv!(f64, 8),
        MI_INT64 => conv!(i64, 8),
        MI_UINT64 => conv!(u64, 8),
        other => return Err(MatError::UnsupportedDataType(other)),
    })
}

/// Writes numeric variables as a little-endian MAT v5 file with zlib-compressed elements, the
/// way `scipy.io.savemat(..., do_compression=True)` does. Values are stored in the class's own
/// type (`data` is column-major f64, converted).
pub fn write_mat(path: &Path, arrays: &[MatArray]) -> Result<(), DatasetError> {
    let mut out = Vec::with_capacity(1024);
    let mut header =
        b"MATLAB 5.0 MAT-file Platform: gasflow, Created by: gasflow-datasets".to_vec();
    header.resize(116, b' ');
    out.extend_from_slice(&header);
    out.extend_from_slice(&[0u8; 8]);
    out.extend_from_slice(&0x0100u16.to_le_bytes());
    out.extend_from_slice(b"IM");
    for a in arrays {
        let count: usize = a.dims.iter().product();
        if count != a.data.len() {
            return Err(DatasetError::invalid(
                path,
                format!(
                    "variable `{}`: dimensions {:?} need {count} values, got {}",
                    a.name,
                    a.dims,
                    a.data.len()
                ),
            ));
        }
        let matrix = matrix_element(a);
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        std::io::Write::write_all(&mut z, &matrix).map_err(|e| DatasetError::io(path, e))?;
        let compressed = z.finish().map_err(|e| DatasetError::io(path, e))?;
        out.extend_from_slice(&MI_COMPRESSED.to_le_bytes());
        out.extend_from_slice(&(compressed.len() as u32).to_le_bytes());
        out.extend_from_slice(&compressed);
    }
    std::fs::write(path, out).map_err(|e| DatasetError::io(path, e))
}

fn push_element(out: &mut Vec<u8>, ty: u32, data: &[u8]) {
    out.extend_from_slice(&ty.to_le_bytes());
    out.extend_from_slice(&(data.len() as u32).to_le_bytes());
    out.extend_from_slice(data);
    while !out.len().is_multiple_of(8) {
        out.push(0);
    }
}

fn matrix_element(a: &MatArray) -> Vec<u8> {
    let mut body = Vec::new();
    let mut flags = Vec::new();
    flags.extend_from_slice(&(a.class.code() as u32).to_le_bytes());
    flags.extend_from_slice(&0u32.to_le_bytes());
    push_element(&mut body, MI_UINT32, &flags);
    let dims: Vec<u8> = a
        .dims
        .iter()
        .flat_map(|&d| (d as i32).to_le_bytes())
        .collect();
    push_element(&mut body, MI_INT32, &dims);
    push_element(&mut body, MI_INT8, a.name.as_bytes());
    let (ty, raw): (u32, Vec<u8>) = match a.class {
        MatClass::Double => (
            MI_DOUBLE,
            a.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ),
        MatClass::Single => (
            MI_SINGLE,
            a.data
                .iter()
                .flat_map(|&v| (v as f32).to_le_bytes())
                .collect(),
        ),
        MatClass::Int8 => (MI_INT8, a.data.iter().map(|&v| v as i8 as u8).collect()),
        MatClass::UInt8 => (MI_UINT8, a.data.iter().map(|&v| v as u8).collect()),
        MatClass::Int16 => (
            MI_INT16,
            a.data
                .iter()
                .flat_map(|&v| (v as i16).to_le_bytes())
                .collect(),
        ),
        MatClass::UInt16 => (
            MI_UINT16,
            a.data
                .iter()
                .flat_map(|&v| (v as u16).to_le_bytes())
                .collect(),
        ),
        MatClass::Int32 => (
            MI_INT32,
            a.data
                .iter()
                .flat_map(|&v| (v as i32).to_le_bytes())
                .collect(),
        ),
        MatClass::UInt32 => (
            MI_UINT32,
            a.data
                .iter()
                .flat_map(|&v| (v as u32).to_le_bytes())
                .collect(),
        ),
        MatClass::Int64 => (
            MI_INT64,
            a.data
                .iter()
                .flat_map(|&v| (v as i64).to_le_bytes())
                .collect(),
        ),
        MatClass::UInt64 => (
            MI_UINT64,
            a.data
                .iter()
                .flat_map(|&v| (v as u64).to_le_bytes())
                .collect(),
        ),
    };
    push_element(&mut body, ty, &raw);
    let mut out = Vec::with_capacity(body.len() + 8);
    out.extend_from_slice(&MI_MATRIX.to_le_bytes());
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small compressed element that inflates to far more than any real one (a zlib bomb):
    /// inflated only up to the bound, then refused.
    #[test]
    fn a_zlib_bomb_stops_at_the_bound() {
        let mut bytes = b"MATLAB 5.0 MAT-file".to_vec();
        bytes.resize(124, b' ');
        bytes.extend_from_slice(&0x0100u16.to_le_bytes());
        bytes.extend_from_slice(b"IM");
        // A matrix tag claiming 2 GiB, then zeros well past the bound.
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
        std::io::Write::write_all(&mut z, &MI_MATRIX.to_le_bytes()).unwrap();
        std::io::Write::write_all(&mut z, &(2u32 << 30).to_le_bytes()).unwrap();
        let zeros = vec![0u8; 1 << 20];
        for _ in 0..(MAX_INFLATED >> 20) + 16 {
            std::io::Write::write_all(&mut z, &zeros).unwrap();
        }
        let compressed = z.finish().unwrap();
        assert!(compressed.len() < 2 << 20, "{} bytes", compressed.len());
        bytes.extend_from_slice(&MI_COMPRESSED.to_le_bytes());
        bytes.extend_from_slice(&(compressed.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&compressed);
        let e = parse_mat(&bytes).unwrap_err().to_string();
        assert!(e.contains("claims 2147483648 bytes"), "{e}");
    }

    #[test]
    fn round_trip_and_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.mat");
        let arrays = vec![
            MatArray {
                name: "poses".into(),
                class: MatClass::Single,
                dims: vec![3, 4, 2],
                data: (0..24).map(|v| v as f64 * 0.5).collect(),
            },
            MatArray {
                name: "cls_indexes".into(),
                class: MatClass::Int64,
                dims: vec![1, 2],
                data: vec![1.0, 7.0],
            },
            MatArray {
                name: "factor_depth".into(),
                class: MatClass::Double,
                dims: vec![1, 1],
                data: vec![1000.0],
            },
        ];
        write_mat(&path, &arrays).unwrap();
        let m = read_mat(&path).unwrap();
        assert_eq!(m.arrays, arrays);
        assert_eq!(m.get("poses").unwrap().at(&[1, 0, 1]), Some(13.0 * 0.5));
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(
            parse_mat(&bytes[..10]).unwrap_err().to_string(),
            "10 bytes, shorter than the 128-byte header"
        );
        for cut in [10, 127, 140, bytes.len() - 3] {
            assert!(parse_mat(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        let mut flipped = bytes.clone();
        for b in &mut flipped[140..150] {
            *b ^= 0x5a;
        }
        assert!(parse_mat(&flipped).is_err());
    }
}
