//! Triangle meshes shared by the synthetic rig (objects), export (results) and evaluation
//! (ground truth), with an OBJ reader and writer.

use std::fmt::Write as _;
use std::path::Path;

use thiserror::Error;

/// An indexed triangle mesh. Frame and units are the caller's (board frame, metres, in files).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<[f64; 3]>,
    /// Per-vertex unit normals (empty, or one per position).
    pub normals: Vec<[f64; 3]>,
    /// Triangles, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

/// Errors reading a mesh file.
#[derive(Debug, Error)]
pub enum MeshError {
    /// I/O failure.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// A line that is not valid OBJ (or uses what this reader does not support).
    #[error("{path}:{line}: {msg}")]
    Parse {
        /// The file.
        path: String,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        msg: String,
    },
}

impl Mesh {
    /// Reads the `v`, `vn` and `f` records of an OBJ file; polygons are fanned into
    /// triangles; negative (relative) indices are supported; other records are ignored.
    pub fn read_obj(path: &Path) -> Result<Mesh, MeshError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| MeshError::Io { path: path.display().to_string(), source })?;
        Self::parse_obj(&text).map_err(|(line, msg)| MeshError::Parse {
            path: path.display().to_string(),
            line,
            msg,
        })
    }

    /// Parses OBJ text; errors carry the 1-based line.
    pub fn parse_obj(text: &str) -> Result<Mesh, (usize, String)> {
        let mut mesh = Mesh::default();
        let mut file_normals: Vec<[f64; 3]> = Vec::new();
        for (ln, line) in text.lines().enumerate() {
            let ln = ln + 1;
            let mut it = line.split_whitespace();
            let Some(tag) = it.next() else { continue };
            let floats = |it: std::str::SplitWhitespace| -> Result<[f64; 3], (usize, String)> {
                let v: Vec<f64> = it
                    .take(3)
                    .map(|s| s.parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|e| (ln, e.to_string()))?;
                if v.len() < 3 || v.iter().any(|x| !x.is_finite()) {
                    return Err((ln, "expected three finite numbers".into()));
                }
                Ok([v[0], v[1], v[2]])
            };
            match tag {
                "v" => mesh.positions.push(floats(it)?),
                "vn" => file_normals.push(floats(it)?),
                "f" => {
                    let n = mesh.positions.len() as i64;
                    let idx: Vec<u32> = it
                        .map(|s| {
                            let first = s.split('/').next().unwrap_or("");
                            let i: i64 = first.parse().map_err(|_| (ln, format!("bad face index `{s}`")))?;
                            let i = if i < 0 { n + i } else { i - 1 };
                            if i < 0 || i >= n {
                                return Err((ln, format!("face index {s} out of range (1..={n})")));
                            }
                            Ok(i as u32)
                        })
                        .collect::<Result<_, _>>()?;
                    if idx.len() < 3 {
                        return Err((ln, "a face needs at least three vertices".into()));
                    }
                    for k in 1..idx.len() - 1 {
                        mesh.triangles.push([idx[0], idx[k], idx[k + 1]]);
                    }
                }
                _ => {}
            }
        }
        // Per-vertex normals only when the file gives exactly one per vertex (as umbra writes).
        if file_normals.len() == mesh.positions.len() {
            mesh.normals = file_normals;
        }
        Ok(mesh)
    }

    /// OBJ text: `v`, optional `vn`, and `f` records (1-based, `v//vn` when normals exist).
    pub fn to_obj(&self) -> String {
        let mut s = String::with_capacity(64 * (self.positions.len() + self.triangles.len()));
        s.push_str("# umbra mesh: board frame (z up), metres\n");
        for p in &self.positions {
            let _ = writeln!(s, "v {:.7} {:.7} {:.7}", p[0], p[1], p[2]);
        }
        let with_n = self.normals.len() == self.positions.len() && !self.normals.is_empty();
        if with_n {
            for n in &self.normals {
                // A NaN normal (zero gradient) would make the file unreadable, here and in
                // other tools; a zero normal says "unknown" and keeps `v//vn` indexing intact.
                let n = n.map(|c| if c.is_finite() { c } else { 0.0 });
                let _ = writeln!(s, "vn {:.6} {:.6} {:.6}", n[0], n[1], n[2]);
            }
        }
        for t in &self.triangles {
            let [a, b, c] = [t[0] + 1, t[1] + 1, t[2] + 1];
            if with_n {
                let _ = writeln!(s, "f {a}//{a} {b}//{b} {c}//{c}");
            } else {
                let _ = writeln!(s, "f {a} {b} {c}");
            }
        }
        s
    }

    /// Writes an OBJ file atomically.
    pub fn write_obj(&self, path: &Path) -> std::io::Result<()> {
        crate::io::write_atomic(path, self.to_obj().as_bytes())
    }

    /// Axis-aligned bounds (min, max); `None` for an empty mesh.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        let first = *self.positions.first()?;
        Some(self.positions.iter().fold((first, first), |(mut lo, mut hi), p| {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
            (lo, hi)
        }))
    }

    /// Appends another mesh.
    pub fn append(&mut self, other: &Mesh) {
        let off = self.positions.len() as u32;
        let both_n =
            self.normals.len() == self.positions.len() && other.normals.len() == other.positions.len();
        self.positions.extend_from_slice(&other.positions);
        if both_n {
            self.normals.extend_from_slice(&other.normals);
        } else {
            self.normals.clear();
        }
        self.triangles.extend(other.triangles.iter().map(|t| [t[0] + off, t[1] + off, t[2] + off]));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obj_round_trip_and_errors() {
        let m = Mesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            normals: vec![],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        };
        assert_eq!(Mesh::parse_obj(&m.to_obj()).unwrap(), m);
        let quad = Mesh::parse_obj("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1/1 2/2 3/3 -1\n").unwrap();
        assert_eq!(quad.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(Mesh::parse_obj("v 0 0 0\nf 1 2 3\n").unwrap_err().0, 2);
        assert!(Mesh::parse_obj("v 0 nan 0\n").is_err());
    }
}
