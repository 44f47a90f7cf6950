//! Mesh writers: binary little-endian PLY and glTF 2.0 binary (`.glb`). OBJ is
//! [`crate::mesh::Mesh::write_obj`]. Every file is written atomically (temporary name, then
//! rename).
//!
//! glTF is y-up, right-handed, metres. The board frame is z-up, so positions and normals are
//! rotated by `(x, y, z) -> (x, z, -y)` (a rotation of -90 degrees about x: winding and
//! handedness are kept). Without a board the world frame is the OpenCV camera frame (x right,
//! y down, z forward); it is rotated by `(x, y, z) -> (x, -y, -z)`, so a glTF viewer's default
//! camera (looking along -z, y up) sees the object as the rig's camera did.

use std::path::Path;

use crate::io::write_atomic;
use crate::mesh::Mesh;

/// The world frame of a mesh, which decides the rotation into glTF's y-up frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WorldFrame {
    /// Board frame: z up.
    Board,
    /// OpenCV camera frame: y down, z forward.
    Camera,
}

impl WorldFrame {
    /// The rotation from this frame into glTF's frame.
    #[inline]
    pub fn to_gltf(self, p: [f64; 3]) -> [f64; 3] {
        match self {
            WorldFrame::Board => [p[0], p[2], -p[1]],
            WorldFrame::Camera => [p[0], -p[1], -p[2]],
        }
    }
}

/// PLY file bytes: `binary_little_endian 1.0`, float x y z nx ny nz, `list uchar uint` faces.
pub fn ply_bytes(mesh: &Mesh) -> Vec<u8> {
    let with_n = mesh.normals.len() == mesh.positions.len() && !mesh.normals.is_empty();
    let mut header = String::from("ply\nformat binary_little_endian 1.0\ncomment umbra mesh, metres\n");
    header += &format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
        mesh.positions.len()
    );
    if with_n {
        header += "property float nx\nproperty float ny\nproperty float nz\n";
    }
    header += &format!(
        "element face {}\nproperty list uchar uint vertex_indices\nend_header\n",
        mesh.triangles.len()
    );
    let per_vertex = if with_n { 24 } else { 12 };
    let mut out =
        Vec::with_capacity(header.len() + per_vertex * mesh.positions.len() + 13 * mesh.triangles.len());
    out.extend_from_slice(header.as_bytes());
    for (i, p) in mesh.positions.iter().enumerate() {
        for v in p {
            out.extend_from_slice(&(*v as f32).to_le_bytes());
        }
        if with_n {
            for v in &mesh.normals[i] {
                out.extend_from_slice(&(*v as f32).to_le_bytes());
            }
        }
    }
    for t in &mesh.triangles {
        out.push(3);
        for v in t {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Writes a binary PLY atomically.
pub fn write_ply(mesh: &Mesh, path: &Path) -> std::io::Result<()> {
    write_atomic(path, &ply_bytes(mesh))
}

const GLB_MAGIC: u32 = 0x4654_6C67; // "glTF"
const CHUNK_JSON: u32 = 0x4E4F_534A; // "JSON"
const CHUNK_BIN: u32 = 0x004E_4942; // "BIN\0"
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;
const TRIANGLES: u32 = 4;

/// glTF 2.0 binary bytes: one buffer (positions, normals, u32 indices), one mesh, one node.
/// `None` for a mesh without triangles (glTF accessors must not be empty).
pub fn glb_bytes(mesh: &Mesh, frame: WorldFrame) -> Option<Vec<u8>> {
    if mesh.triangles.is_empty() || mesh.positions.is_empty() {
        return None;
    }
    let nv = mesh.positions.len();
    let with_n = mesh.normals.len() == nv;
    let pos: Vec<[f32; 3]> = mesh.positions.iter().map(|&p| frame.to_gltf(p).map(|v| v as f32)).collect();
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in &pos {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let mut bin = Vec::with_capacity(nv * 24 + mesh.triangles.len() * 12);
    for p in &pos {
        p.iter().for_each(|v| bin.extend_from_slice(&v.to_le_bytes()));
    }
    let pos_len = bin.len();
    if with_n {
        for &n in &mesh.normals {
            // Renormalised in f32: the validator checks unit length to about 5e-4.
            let n = frame.to_gltf(n);
            let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            let n = if l > 0.0 { n.map(|v| v / l) } else { [0.0, 1.0, 0.0] };
            n.iter().for_each(|v| bin.extend_from_slice(&(*v as f32).to_le_bytes()));
        }
    }
    let norm_len = bin.len() - pos_len;
    for t in &mesh.triangles {
        t.iter().for_each(|v| bin.extend_from_slice(&v.to_le_bytes()));
    }
    let idx_len = bin.len() - pos_len - norm_len;
    let max_index = mesh.triangles.iter().flatten().copied().max().unwrap_or(0);
    let min_index = mesh.triangles.iter().flatten().copied().min().unwrap_or(0);
    let f = |v: f32| serde_json::Value::from(v as f64);
    let mut views = vec![
        serde_json::json!({"buffer": 0, "byteOffset": 0, "byteLength": pos_len, "target": ARRAY_BUFFER}),
    ];
    let mut accessors = vec![serde_json::json!({
        "bufferView": 0, "componentType": FLOAT, "count": nv, "type": "VEC3",
        "min": [f(lo[0]), f(lo[1]), f(lo[2])], "max": [f(hi[0]), f(hi[1]), f(hi[2])]
    })];
    let mut attributes = serde_json::json!({"POSITION": 0});
    if with_n {
        views.push(serde_json::json!({"buffer": 0, "byteOffset": pos_len, "byteLength": norm_len, "target": ARRAY_BUFFER}));
        accessors
            .push(serde_json::json!({"bufferView": 1, "componentType": FLOAT, "count": nv, "type": "VEC3"}));
        attributes["NORMAL"] = serde_json::json!(1);
    }
    let idx_view = views.len();
    views.push(serde_json::json!({
        "buffer": 0, "byteOffset": pos_len + norm_len, "byteLength": idx_len, "target": ELEMENT_ARRAY_BUFFER
    }));
    let idx_accessor = accessors.len();
    accessors.push(serde_json::json!({
        "bufferView": idx_view, "componentType": UNSIGNED_INT, "count": 3 * mesh.triangles.len(),
        "type": "SCALAR", "min": [min_index], "max": [max_index]
    }));
    let json = serde_json::json!({
        "asset": {"version": "2.0", "generator": concat!("umbra ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "object"}],
        "meshes": [{"name": "object", "primitives": [{"attributes": attributes, "indices": idx_accessor, "mode": TRIANGLES}]}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": bin.len()}],
    });
    let mut json_bytes = json.to_string().into_bytes();
    // Chunks are 4-byte aligned: JSON padded with spaces, BIN with zeros.
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let total = 12 + 8 + json_bytes.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    for v in [GLB_MAGIC, 2, total as u32, json_bytes.len() as u32, CHUNK_JSON] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
    out.extend_from_slice(&bin);
    Some(out)
}

/// Writes a `.glb` atomically; `InvalidInput` for a mesh without triangles.
pub fn write_glb(mesh: &Mesh, frame: WorldFrame, path: &Path) -> std::io::Result<()> {
    let bytes = glb_bytes(mesh, frame).ok_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "a glTF mesh needs triangles")
    })?;
    write_atomic(path, &bytes)
}
