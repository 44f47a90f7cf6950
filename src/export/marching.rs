//! Marching cubes over the sparse SDF grid, and connected-component filtering.
//!
//! The extracted surface is the zero set of the *clipped field* ([`Field`]):
//! `g(p) = max(f(p), -h(p))` where `f` is the grid's SDF and `h` the height above the ground
//! plane (`h = z` in the board frame). `max` is the SDF of the intersection of the object
//! with the half-space `h >= 0`, so the part below the board is cut off and closed by a flat
//! cap in the ground plane. Without a ground there is no clip.
//!
//! The grid is padded by one sample of value `+truncation` on every side, so the surface is
//! closed even where the object touches the grid's box.
//!
//! Only cells that can hold surface are visited: the cells whose lowest corner lies in block
//! `B` read samples from `B` and its seven neighbours toward +x, +y, +z. When all eight are
//! absent with the same sign (and the clip cannot change that sign), every such cell has
//! constant sign and is skipped. The work and the memory are proportional to the stored
//! blocks, not to the full grid.
//!
//! Each surface vertex sits on a grid edge (one vertex per edge, shared by the up to four
//! cells around it), at the zero of the linear interpolation of the two sample values:
//! `t = g0 / (g0 - g1)`, clamped to `[T_EPS, 1 - T_EPS]` so that two vertices never coincide
//! when a sample is exactly zero. The triangles come from the table in [`super::tables`]
//! (face-ambiguity resolution by the asymptotic decider, manifold by construction), wound
//! counter-clockwise seen from outside (`g > 0`). Vertex normals are the normalised gradient
//! of `g`.

use rayon::prelude::*;

use super::tables::{edge_corners, face_corners, table};
use crate::mesh::Mesh;
use crate::recon::grid::{SdfGrid, ABSENT_INSIDE, ABSENT_OUTSIDE, BLOCK};

/// Vertices never sit closer than this fraction of an edge to a sample, so that no two
/// vertices coincide (a zero sample would otherwise put several at the same point). 1e-3 of
/// a voxel moves a vertex far less than the interpolation error (order voxel^2 / radius).
pub const T_EPS: f64 = 1e-3;

/// The ground clip of the field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Clip {
    /// No clip.
    None,
    /// Keep `z >= 0` (board frame): exact, so the cap is flat at z = 0 to the last bit.
    BoardZ,
    /// Keep `n . p + d >= 0` for a unit normal `n` (world frame).
    Plane {
        /// Unit normal pointing to the kept side.
        n: [f64; 3],
        /// Offset.
        d: f64,
    },
}

/// The field whose zero set is extracted and rendered: the SDF intersected with the clip
/// half-space.
#[derive(Clone, Copy, Debug)]
pub struct Field<'a> {
    /// The SDF.
    pub grid: &'a SdfGrid,
    /// The ground clip.
    pub clip: Clip,
}

impl<'a> Field<'a> {
    /// The field of `grid` under `clip`.
    pub fn new(grid: &'a SdfGrid, clip: Clip) -> Self {
        Field { grid, clip }
    }

    /// Height above the clip plane (metres); `None` without clip.
    #[inline]
    pub(crate) fn height(&self, p: [f64; 3]) -> Option<(f64, [f64; 3])> {
        match self.clip {
            Clip::None => None,
            Clip::BoardZ => Some((p[2], [0.0, 0.0, 1.0])),
            Clip::Plane { n, d } => Some((n[0] * p[0] + n[1] * p[1] + n[2] * p[2] + d, n)),
        }
    }

    /// `g(p)`.
    #[inline]
    pub fn eval(&self, p: [f64; 3]) -> f32 {
        let f = self.grid.eval(p);
        match self.height(p) {
            Some((h, _)) => f.max(-h as f32),
            None => f,
        }
    }

    /// `g(p)` and its gradient (per metre): that of whichever term of the `max` is larger.
    #[inline]
    pub fn eval_grad(&self, p: [f64; 3]) -> (f32, [f32; 3]) {
        let (f, gr) = self.grid.eval_grad(p);
        match self.height(p) {
            Some((h, n)) if (-h as f32) > f => (-h as f32, [-n[0] as f32, -n[1] as f32, -n[2] as f32]),
            _ => (f, gr),
        }
    }

    /// World position of (padded) sample (i, j, k); indices may be -1 or `dims`.
    #[inline]
    pub fn sample_pos(&self, i: i64, j: i64, k: i64) -> [f64; 3] {
        let g = self.grid;
        [g.origin[0] + g.voxel * i as f64, g.origin[1] + g.voxel * j as f64, g.origin[2] + g.voxel * k as f64]
    }

    /// Value of (padded) sample (i, j, k): `+truncation` outside the grid.
    #[inline]
    pub fn sample(&self, i: i64, j: i64, k: i64) -> f32 {
        let g = self.grid;
        let d = g.dims;
        let f = if i < 0 || j < 0 || k < 0 || i >= d[0] as i64 || j >= d[1] as i64 || k >= d[2] as i64 {
            g.truncation
        } else {
            g.sample(i as usize, j as usize, k as usize).0
        };
        match self.height(self.sample_pos(i, j, k)) {
            Some((h, _)) => f.max(-h as f32),
            None => f,
        }
    }
}

/// What extraction did, for reports and benchmarks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MarchStats {
    /// Blocks whose cells were visited.
    pub active_blocks: usize,
    /// Cells that produced triangles.
    pub surface_cells: usize,
    /// Bytes of the working buffers (per-block triangle lists, keys, index maps), peak
    /// estimate.
    pub work_bytes: usize,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Class {
    Outside,
    Inside,
    Mixed,
}

/// Padded sample coordinates run from -1 to `dims`; keys use them shifted by one.
#[derive(Clone, Copy)]
struct KeySpace {
    px: u64,
    py: u64,
}

impl KeySpace {
    #[inline]
    fn key(&self, i: i64, j: i64, k: i64, axis: usize) -> u64 {
        ((((k + 1) as u64 * self.py + (j + 1) as u64) * self.px + (i + 1) as u64) << 2) | axis as u64
    }

    #[inline]
    fn decode(&self, key: u64) -> (i64, i64, i64, usize) {
        let axis = (key & 3) as usize;
        let rest = key >> 2;
        let i = (rest % self.px) as i64 - 1;
        let j = ((rest / self.px) % self.py) as i64 - 1;
        let k = (rest / (self.px * self.py)) as i64 - 1;
        (i, j, k, axis)
    }
}

/// Samples per axis of a block's corner cube (its 8 cells plus the far layer).
const S: usize = BLOCK + 1;

/// Extracts the zero set of `field` as a closed, oriented, manifold triangle mesh (all
/// components) with vertex normals.
pub fn extract(field: &Field) -> (Mesh, MarchStats) {
    let grid = field.grid;
    let nb = grid.blocks();
    let class = block_classes(field);
    let class_at = |bx: i64, by: i64, bz: i64| -> Class {
        if bx < 0 || by < 0 || bz < 0 || bx >= nb[0] as i64 || by >= nb[1] as i64 || bz >= nb[2] as i64 {
            Class::Outside
        } else {
            class[bx as usize + nb[0] * (by as usize + nb[1] * bz as usize)]
        }
    };
    // Block positions from -1 (the padding layer's cells) to nb - 1.
    let (ex, ey, ez) = (nb[0] as i64 + 1, nb[1] as i64 + 1, nb[2] as i64 + 1);
    let active: Vec<[i64; 3]> = (0..ex * ey * ez)
        .into_par_iter()
        .filter_map(|b| {
            let (bx, by, bz) = (b % ex - 1, (b / ex) % ey - 1, b / (ex * ey) - 1);
            let c0 = class_at(bx, by, bz);
            let mut varies = c0 == Class::Mixed;
            for n in 1..8 {
                let c = class_at(bx + (n & 1), by + ((n >> 1) & 1), bz + ((n >> 2) & 1));
                varies |= c != c0 || c == Class::Mixed;
            }
            varies.then_some([bx, by, bz])
        })
        .collect();
    let ks = KeySpace { px: grid.dims[0] as u64 + 2, py: grid.dims[1] as u64 + 2 };
    let per_block: Vec<(Vec<[u64; 3]>, usize)> =
        active.par_iter().map(|&b| march_block(field, b, &ks)).collect();
    let surface_cells = per_block.iter().map(|b| b.1).sum();
    let tri_keys: Vec<[u64; 3]> = per_block.into_iter().flat_map(|b| b.0).collect();
    let mut keys: Vec<u64> = tri_keys.iter().flatten().copied().collect();
    keys.par_sort_unstable();
    keys.dedup();
    let work_bytes = tri_keys.capacity() * 24 + keys.capacity() * 8;
    let triangles: Vec<[u32; 3]> =
        tri_keys.par_iter().map(|t| t.map(|k| keys.binary_search(&k).map_or(0, |i| i as u32))).collect();
    let positions: Vec<[f64; 3]> = keys.par_iter().map(|&k| vertex_position(field, &ks, k)).collect();
    let mut mesh = Mesh { positions, normals: Vec::new(), triangles };
    mesh.normals = vertex_normals(field, &mesh);
    let stats = MarchStats { active_blocks: active.len(), surface_cells, work_bytes };
    (mesh, stats)
}

/// Sign class of every block under the clipped field.
fn block_classes(field: &Field) -> Vec<Class> {
    let grid = field.grid;
    let nb = grid.blocks();
    (0..grid.block_table.len())
        .into_par_iter()
        .map(|b| {
            let (bx, by, bz) = (b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1]));
            match grid.block_table[b] {
                ABSENT_OUTSIDE => Class::Outside,
                ABSENT_INSIDE => {
                    if field.clip == Clip::None {
                        return Class::Inside;
                    }
                    // The height is linear, so its minimum over the block is at a corner.
                    let lo = [bx * BLOCK, by * BLOCK, bz * BLOCK].map(|v| v as i64);
                    let min_h = (0..8)
                        .map(|c| {
                            let o = |bit: i64| if c & bit != 0 { BLOCK as i64 - 1 } else { 0 };
                            let p = field.sample_pos(lo[0] + o(1), lo[1] + o(2), lo[2] + o(4));
                            field.height(p).map_or(f64::INFINITY, |(h, _)| h)
                        })
                        .fold(f64::INFINITY, f64::min);
                    if min_h > 0.0 {
                        Class::Inside
                    } else {
                        Class::Mixed
                    }
                }
                _ => Class::Mixed,
            }
        })
        .collect()
}

/// Triangles (as edge keys) of the cells whose lowest corner lies in block `b`, and the
/// number of surface cells.
fn march_block(field: &Field, b: [i64; 3], ks: &KeySpace) -> (Vec<[u64; 3]>, usize) {
    let tab = table();
    let dims = field.grid.dims.map(|d| d as i64);
    let lo = b.map(|v| v * BLOCK as i64);
    let mut vals = [0f32; S * S * S];
    for z in 0..S {
        for y in 0..S {
            for x in 0..S {
                vals[x + S * (y + S * z)] =
                    field.sample(lo[0] + x as i64, lo[1] + y as i64, lo[2] + z as i64);
            }
        }
    }
    let mut out = Vec::new();
    let mut cells = 0;
    for z in 0..BLOCK {
        for y in 0..BLOCK {
            for x in 0..BLOCK {
                let (i, j, k) = (lo[0] + x as i64, lo[1] + y as i64, lo[2] + z as i64);
                // Cells run from -1 (padding) to dims - 1; a block at -1 owns only its last one.
                if i < -1 || j < -1 || k < -1 || i >= dims[0] || j >= dims[1] || k >= dims[2] {
                    continue;
                }
                let mut v = [0f32; 8];
                let mut case = 0usize;
                for c in 0..8 {
                    v[c] = vals[(x + (c & 1)) + S * ((y + ((c >> 1) & 1)) + S * (z + ((c >> 2) & 1)))];
                    if v[c] < 0.0 {
                        case |= 1 << c;
                    }
                }
                if case == 0 || case == 255 {
                    continue;
                }
                let mut faces = 0usize;
                let amb = tab.ambiguous[case];
                for f in 0..6 {
                    if amb & (1 << f) != 0 && face_joined(&v, f) {
                        faces |= 1 << f;
                    }
                }
                cells += 1;
                for tri in tab.triangles(case | (faces << 8)) {
                    out.push(tri.map(|e| {
                        let e = e as usize;
                        let (c0, _) = edge_corners(e);
                        ks.key(
                            i + (c0 & 1) as i64,
                            j + ((c0 >> 1) & 1) as i64,
                            k + ((c0 >> 2) & 1) as i64,
                            e / 4,
                        )
                    }));
                }
            }
        }
    }
    (out, cells)
}

/// Asymptotic decider: whether the inside corners of an ambiguous face are joined, i.e. the
/// bilinear interpolant's saddle value `(a00 a11 - a10 a01) / (a00 + a11 - a10 - a01)` is
/// negative. It reads only the face's four values in face-local order, so both cells sharing
/// the face decide alike.
#[inline]
fn face_joined(v: &[f32; 8], f: usize) -> bool {
    let q = face_corners(f).map(|c| v[c] as f64);
    let num = q[0] * q[3] - q[1] * q[2];
    let den = q[0] + q[3] - q[1] - q[2];
    den != 0.0 && num / den < 0.0
}

fn vertex_position(field: &Field, ks: &KeySpace, key: u64) -> [f64; 3] {
    let (i, j, k, axis) = ks.decode(key);
    let mut o = [0i64; 3];
    o[axis] = 1;
    let (g0, g1) = (field.sample(i, j, k) as f64, field.sample(i + o[0], j + o[1], k + o[2]) as f64);
    let t = (g0 / (g0 - g1)).clamp(T_EPS, 1.0 - T_EPS);
    let mut p = field.sample_pos(i, j, k);
    p[axis] += t * field.grid.voxel;
    // The cap of the board clip sits exactly at z = 0 (the clamp would lift it by
    // T_EPS voxel where a sample lies on the plane).
    if field.clip == Clip::BoardZ && axis == 2 && p[2].abs() <= 2.0 * T_EPS * field.grid.voxel {
        p[2] = 0.0;
    }
    p
}

/// Unit gradient of the field at each vertex; the area-weighted face normal where the
/// gradient vanishes (outside the grid, or a flat spot of the interpolant).
fn vertex_normals(field: &Field, mesh: &Mesh) -> Vec<[f64; 3]> {
    let mut face_n = vec![[0.0f64; 3]; mesh.positions.len()];
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
        let n = cross(sub(b, a), sub(c, a));
        for &i in t {
            for k in 0..3 {
                face_n[i as usize][k] += n[k];
            }
        }
    }
    mesh.positions
        .par_iter()
        .zip(face_n.par_iter())
        .map(|(p, fallback)| {
            let (_, g) = field.eval_grad(*p);
            let g = g.map(|x| x as f64);
            normalize(g).or_else(|| normalize(*fallback)).unwrap_or([0.0, 0.0, 1.0])
        })
        .collect()
}

fn normalize(v: [f64; 3]) -> Option<[f64; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (n > 1e-12 && n.is_finite()).then(|| v.map(|x| x / n))
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// Which connected components to keep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Components {
    /// Only the one with the most triangles (the first of them on a tie).
    Largest,
    /// Every component with at least this many triangles (0: all).
    AtLeast(usize),
    /// Every component with at least this fraction of the largest one's triangles. A thin
    /// part that the reconstruction cut in two (a knot's tube at a crossing) keeps both
    /// halves, while floaters (a few hundred triangles against tens of thousands) go.
    Significant(f64),
}

/// The default share of the largest component a kept component needs. Measured on
/// fixtures/knot (`umbra recon --gt-masks`, then `umbra export --all-components`): the
/// second piece of the tube is 7.6 % (68 % with silhouette blending) of the largest, the
/// biggest floater 3.5 %; keeping the second piece lowers the Chamfer distance from 2.22 to
/// 1.97 mm.
pub const SIGNIFICANT_SHARE: f64 = 0.05;

/// Component statistics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ComponentStats {
    /// Components found.
    pub found: usize,
    /// Components kept.
    pub kept: usize,
}

/// Keeps the chosen components (vertex-connected) and drops unused vertices.
pub fn filter_components(mesh: &Mesh, which: Components) -> (Mesh, ComponentStats) {
    let n = mesh.positions.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            let up = parent[parent[x as usize] as usize];
            parent[x as usize] = up;
            x = up;
        }
        x
    }
    for t in &mesh.triangles {
        for &o in &t[1..] {
            let (ra, rb) = (find(&mut parent, t[0]), find(&mut parent, o));
            if ra != rb {
                // Smaller index as root keeps the result independent of triangle order.
                let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
                parent[hi as usize] = lo;
            }
        }
    }
    let mut tri_count = vec![0usize; n];
    let roots: Vec<u32> = mesh.triangles.iter().map(|t| find(&mut parent, t[0])).collect();
    for &r in &roots {
        tri_count[r as usize] += 1;
    }
    let found = tri_count.iter().filter(|&&c| c > 0).count();
    let keep_root: Vec<bool> = match which {
        Components::Largest => {
            let best = tri_count.iter().enumerate().max_by_key(|&(i, &c)| (c, std::cmp::Reverse(i)));
            let mut k = vec![false; n];
            if let Some((i, &c)) = best {
                k[i] = c > 0;
            }
            k
        }
        Components::AtLeast(m) => tri_count.iter().map(|&c| c > 0 && c >= m).collect(),
        Components::Significant(share) => {
            let largest = tri_count.iter().copied().max().unwrap_or(0);
            let m = (largest as f64 * share).ceil() as usize;
            tri_count.iter().map(|&c| c > 0 && c >= m).collect()
        }
    };
    let kept = keep_root.iter().filter(|&&k| k).count();
    let mut remap = vec![u32::MAX; n];
    let mut out = Mesh::default();
    let with_n = mesh.normals.len() == n;
    for (t, &r) in mesh.triangles.iter().zip(&roots) {
        if !keep_root[r as usize] {
            continue;
        }
        let nt = t.map(|v| {
            if remap[v as usize] == u32::MAX {
                remap[v as usize] = out.positions.len() as u32;
                out.positions.push(mesh.positions[v as usize]);
                if with_n {
                    out.normals.push(mesh.normals[v as usize]);
                }
            }
            remap[v as usize]
        });
        out.triangles.push(nt);
    }
    (out, ComponentStats { found, kept })
}

/// Enclosed volume (divergence theorem): positive for an outward-wound closed mesh.
pub fn volume(mesh: &Mesh) -> f64 {
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                + a[2] * (b[0] * c[1] - b[1] * c[0]))
                / 6.0
        })
        .sum()
}
