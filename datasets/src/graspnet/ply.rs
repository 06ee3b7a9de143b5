//! `models/NNN/nontextured.ply`: triangle meshes in metres, model frame. Reads ascii,
//! binary little-endian and binary big-endian PLY with any extra vertex properties (normals,
//! colours) and polygon faces (fanned into triangles); writes binary little-endian.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;

use crate::DatasetError;

/// A triangle mesh: vertices in metres, triangles as vertex indices.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }
}

#[derive(Clone, Debug)]
enum Property {
    Scalar(String, Scalar),
    List(String, Scalar, Scalar),
}

struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

#[derive(PartialEq)]
enum Format {
    Ascii,
    Le,
    Be,
}

/// Faces, vertices or list lengths beyond this are treated as corruption.
const MAX_COUNT: usize = 50_000_000;

/// Reads a PLY mesh.
pub fn read_ply(path: &Path) -> Result<Mesh, DatasetError> {
    let file = std::fs::File::open(path).map_err(|e| DatasetError::io(path, e))?;
    read_ply_from(BufReader::new(file))
        .map_err(|what| DatasetError::invalid(path, format!("not a readable PLY mesh: {what}")))
}

fn read_ply_from<R: BufRead>(mut r: R) -> Result<Mesh, String> {
    let mut line = String::new();
    let next_line = |r: &mut R, line: &mut String| -> Result<(), String> {
        line.clear();
        let n = r
            .by_ref()
            .take(4096)
            .read_line(line)
            .map_err(|e| e.to_string())?;
        if n == 0 {
            return Err("header ended before `end_header`".into());
        }
        Ok(())
    };
    next_line(&mut r, &mut line)?;
    if line.trim() != "ply" {
        return Err("does not start with `ply`".into());
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        next_line(&mut r, &mut line)?;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["end_header"] => break,
            ["format", f, _] => {
                format = Some(match *f {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::Le,
                    "binary_big_endian" => Format::Be,
                    other => return Err(format!("unknown format `{other}`")),
                })
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            ["element", name, count] => {
                let count: usize = count
                    .parse()
                    .map_err(|_| format!("bad element count `{count}`"))?;
                if count > MAX_COUNT {
                    return Err(format!("element `{name}` claims {count} entries"));
                }
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            ["property", "list", c, t, name] => {
                let el = elements.last_mut().ok_or("property before any element")?;
                let c = Scalar::parse(c).ok_or_else(|| format!("unknown type `{c}`"))?;
                let t = Scalar::parse(t).ok_or_else(|| format!("unknown type `{t}`"))?;
                el.props.push(Property::List(name.to_string(), c, t));
            }
            ["property", t, name] => {
                let el = elements.last_mut().ok_or("property before any element")?;
                let t = Scalar::parse(t).ok_or_else(|| format!("unknown type `{t}`"))?;
                el.props.push(Property::Scalar(name.to_string(), t));
            }
            _ => return Err(format!("unexpected header line `{}`", line.trim())),
        }
    }
    let format = format.ok_or("no `format` line")?;
    let mut mesh = Mesh::default();
    let mut body: Box<dyn ValueSource + '_> = match format {
        Format::Ascii => Box::new(AsciiSource {
            r: &mut r,
            words: Vec::new(),
            pos: 0,
        }),
        Format::Le => Box::new(BinarySource {
            r: &mut r,
            big: false,
        }),
        Format::Be => Box::new(BinarySource {
            r: &mut r,
            big: true,
        }),
    };
    let mut vertex_count = 0usize;
    for el in &elements {
        let is_vertex = el.name == "vertex";
        let is_face = el.name == "face";
        if is_vertex {
            vertex_count = el.count;
            mesh.vertices.reserve(el.count.min(1 << 20));
        }
        for i in 0..el.count {
            let mut v = [f32::NAN; 3];
            for p in &el.props {
                match p {
                    Property::Scalar(name, t) => {
                        let x = body
                            .value(*t)
                            .map_err(|e| format!("{} {i}: {e}", el.name))?;
                        if is_vertex {
                            match name.as_str() {
                                "x" => v[0] = x as f32,
                                "y" => v[1] = x as f32,
                                "z" => v[2] = x as f32,
                                _ => {}
                            }
                        }
                    }
                    Property::List(name, c, t) => {
                        let n = body
                            .value(*c)
                            .map_err(|e| format!("{} {i}: {e}", el.name))?;
                        if !(0.0..=1024.0).contains(&n) {
                            return Err(format!("{} {i}: list of {n} entries", el.name));
                        }
                        let mut idx = Vec::with_capacity(n as usize);
                        for _ in 0..n as usize {
                            idx.push(
                                body.value(*t)
                                    .map_err(|e| format!("{} {i}: {e}", el.name))?,
                            );
                        }
                        if is_face && (name == "vertex_indices" || name == "vertex_index") {
                            if idx.len() < 3 {
                                return Err(format!("face {i} has {} vertices", idx.len()));
                            }
                            let idx: Vec<u32> = idx
                                .iter()
                                .map(|&k| {
                                    if k >= 0.0 && (k as usize) < vertex_count && k.fract() == 0.0 {
                                        Ok(k as u32)
                                    } else {
                                        Err(format!(
                                            "face {i} refers to vertex {k}, mesh has {vertex_count}"
                                        ))
                                    }
                                })
                                .collect::<Result<_, _>>()?;
                            for k in 1..idx.len() - 1 {
                                mesh.triangles.push([idx[0], idx[k], idx[k + 1]]);
                            }
                        }
                    }
                }
            }
            if is_vertex {
                if v.iter().any(|c| !c.is_finite()) {
                    return Err(format!("vertex {i} lacks finite x, y, z"));
                }
                mesh.vertices.push(v);
            }
        }
    }
    if mesh.vertices.is_empty() || mesh.triangles.is_empty() {
        return Err(format!(
            "{} vertices and {} triangles, expected a non-empty triangle mesh",
            mesh.vertices.len(),
            mesh.triangles.len()
        ));
    }
    Ok(mesh)
}

trait ValueSource {
    fn value(&mut self, t: Scalar) -> Result<f64, String>;
}

struct BinarySource<'a, R> {
    r: &'a mut R,
    big: bool,
}

impl<R: Read> ValueSource for BinarySource<'_, R> {
    fn value(&mut self, t: Scalar) -> Result<f64, String> {
        let mut b = [0u8; 8];
        let n = t.size();
        self.r
            .read_exact(&mut b[..n])
            .map_err(|_| "file ends early".to_string())?;
        if self.big {
            b[..n].reverse();
        }
        Ok(match t {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes(b),
        })
    }
}

struct AsciiSource<'a, R> {
    r: &'a mut R,
    words: Vec<String>,
    pos: usize,
}

impl<R: BufRead> ValueSource for AsciiSource<'_, R> {
    fn value(&mut self, _t: Scalar) -> Result<f64, String> {
        while self.pos >= self.words.len() {
            let mut line = String::new();
            let n = self
                .r
                .by_ref()
                .take(1 << 16)
                .read_line(&mut line)
                .map_err(|e| e.to_string())?;
            if n == 0 {
                return Err("file ends early".into());
            }
            self.words = line.split_whitespace().map(String::from).collect();
            self.pos = 0;
        }
        let w = &self.words[self.pos];
        self.pos += 1;
        w.parse::<f64>()
            .map_err(|_| format!("`{w}` is not a number"))
    }
}

/// Writes a binary little-endian PLY (float x y z, uchar-count int vertex_indices).
pub fn write_ply(path: &Path, mesh: &Mesh) -> Result<(), DatasetError> {
    let mut out = Vec::with_capacity(64 + mesh.vertices.len() * 12 + mesh.triangles.len() * 13);
    write!(
        out,
        "ply\nformat binary_little_endian 1.0\ncomment gasflow-datasets\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.vertices.len(),
        mesh.triangles.len()
    )
    .expect("write to Vec");
    for v in &mesh.vertices {
        for c in v {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    for t in &mesh.triangles {
        out.push(3);
        for &i in t {
            out.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    std::fs::write(path, out).map_err(|e| DatasetError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_binary_and_corrupt() {
        let ascii = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0 1\n1 0 0 2\n1 1 0 3\n0 1 0 4\n4 0 1 2 3\n";
        let m = read_ply_from(ascii.as_bytes()).unwrap();
        assert_eq!(m.vertices.len(), 4);
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.ply");
        write_ply(&p, &m).unwrap();
        assert_eq!(read_ply(&p).unwrap(), m);
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 5]).unwrap();
        let e = read_ply(&p).unwrap_err().to_string();
        assert!(e.contains("m.ply") && e.contains("ends early"), "{e}");
        let bad = ascii.replace("4 0 1 2 3", "3 0 1 9");
        assert!(
            read_ply_from(bad.as_bytes())
                .unwrap_err()
                .contains("vertex 9")
        );
        assert!(read_ply_from(&b"\x00\x01garbage"[..]).is_err());
    }
}
