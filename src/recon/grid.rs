//! A sparse, blocked grid of signed distance samples with trilinear interpolation.
//!
//! Samples sit at `origin + voxel * (i, j, k)` for `i < dims[0]` etc. (world frame, metres).
//! The grid is cut into blocks of [`BLOCK`]^3 samples; only blocks near the surface store
//! values. An absent block is entirely outside (value `+truncation`) or entirely inside
//! (`-truncation`). Stored values are the optimisation parameters of the reconstruction:
//! sample `(i, j, k)` of stored block `b` is `values[b * BLOCK^3 + local index]`.
//!
//! Interpolation inside cell `(i, j, k)` with fractional position `(x, y, z)` in [0, 1)^3:
//!
//! ```text
//! f(p) = sum over corners c in {0,1}^3 of w_c f[i + cx, j + cy, k + cz]
//! w_c  = (cx ? x : 1 - x) (cy ? y : 1 - y) (cz ? z : 1 - z)
//! df/dp = (1 / voxel) * (dw_c/dx, dw_c/dy, dw_c/dz) f[...]
//! ```
//!
//! File format (`sdf.bin`, little endian): 8 bytes `UMBRASDF`, u32 format version (1), u32
//! length N of a UTF-8 JSON header ([`SdfHeader`]), the N header bytes, then one u32 per block
//! (block table, x fastest: a stored block's index, or `u32::MAX` outside / `u32::MAX - 1`
//! inside), then `stored_blocks * BLOCK^3` f32 values (x fastest within a block).

use std::io::{Read, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Samples per block edge.
pub const BLOCK: usize = 8;
/// Samples per block.
pub const BLOCK3: usize = BLOCK * BLOCK * BLOCK;
/// Block-table code of an absent block that is entirely outside the object.
pub const ABSENT_OUTSIDE: u32 = u32::MAX;
/// Block-table code of an absent block that is entirely inside the object.
pub const ABSENT_INSIDE: u32 = u32::MAX - 1;

const MAGIC: &[u8; 8] = b"UMBRASDF";
const VERSION: u32 = 1;
/// Refuses headers that would allocate absurd amounts (hostile or corrupt files).
const MAX_SAMPLES_PER_AXIS: usize = 4096;
const MAX_HEADER_BYTES: u32 = 1 << 20;
/// Largest |value| (and truncation) accepted, metres: no tabletop SDF comes near it, and it keeps
/// trilinear sums and gradients (divided by a voxel of at least [`MIN_VOXEL`]) finite in f32.
const MAX_ABS_VALUE: f32 = 1e6;
const MIN_VOXEL: f64 = 1e-9;

/// Errors reading or building a grid.
#[derive(Debug, Error)]
pub enum GridError {
    /// I/O failure.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// A file that is not a valid `sdf.bin`.
    #[error("{path}: not a valid umbra SDF file: {msg}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        msg: String,
    },
}

/// Bounds-checked little-endian reads from a byte slice (the `sdf.bin` and checkpoint
/// parsers): every read names the offset where the data ran out.
pub(crate) struct ByteReader<'a>(pub &'a [u8]);

impl<'a> ByteReader<'a> {
    /// `n` bytes at `at`.
    pub fn take(&self, at: usize, n: usize) -> Result<&'a [u8], String> {
        self.0
            .get(at..at.checked_add(n).ok_or("size overflow")?)
            .ok_or_else(|| format!("truncated at byte {at}"))
    }

    /// A u32 at `at`.
    pub fn u32_at(&self, at: usize) -> Result<u32, String> {
        let b = self.take(at, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// `n` f32 values at `at`.
    pub fn f32s(&self, at: usize, n: usize) -> Result<Vec<f32>, String> {
        let b = self.take(at, n.checked_mul(4).ok_or("size overflow")?)?;
        Ok(b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }
}

/// The JSON header of `sdf.bin`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SdfHeader {
    /// World position of sample (0, 0, 0), metres.
    pub origin: [f64; 3],
    /// Sample spacing, metres.
    pub voxel: f64,
    /// Samples per axis (multiples of `block`).
    pub dims: [usize; 3],
    /// Block edge in samples (always [`BLOCK`]).
    pub block: usize,
    /// Value of absent blocks' samples (positive), metres.
    pub truncation: f32,
    /// Number of stored blocks.
    pub stored_blocks: usize,
    /// `"board"` or `"camera"`: the world frame the grid lives in.
    pub frame: String,
}

/// A sparse blocked SDF grid.
#[derive(Clone, Debug, PartialEq)]
pub struct SdfGrid {
    /// World position of sample (0, 0, 0), metres.
    pub origin: [f64; 3],
    /// Sample spacing, metres.
    pub voxel: f64,
    /// Samples per axis (multiples of [`BLOCK`]).
    pub dims: [usize; 3],
    /// Value of samples in absent blocks, positive, metres.
    pub truncation: f32,
    /// `"board"` or `"camera"`.
    pub frame: String,
    /// Per block (x fastest): stored index or an `ABSENT_*` code.
    pub block_table: Vec<u32>,
    /// Stored samples, `BLOCK3` per stored block.
    pub values: Vec<f32>,
}

/// What a ray march finds at a point ([`SdfGrid::march_cell`]).
#[derive(Clone, Copy, Debug)]
pub enum MarchCell {
    /// At least one corner of the cell is stored.
    Stored(Stencil),
    /// Nothing to evaluate: outside the sampled box, or every corner absent (a constant
    /// field, zero gradient). `Some(d)`: the ray stays in such cells for `d` metres, so the
    /// march can jump them.
    Skip(Option<f64>),
}

/// Interpolation stencil of one point: the 8 corner samples and their weights.
#[derive(Clone, Copy, Debug)]
pub struct Stencil {
    /// Index into `values` of each corner, or `usize::MAX` for an absent (constant) corner.
    pub index: [usize; 8],
    /// Corner values.
    pub value: [f32; 8],
    /// Fractional position in the cell.
    pub frac: [f32; 3],
}

impl Stencil {
    /// Trilinear weights of the 8 corners (corner c = bits x | y << 1 | z << 2).
    #[inline(always)]
    pub fn weights(&self) -> [f32; 8] {
        let [x, y, z] = self.frac;
        let mut w = [0.0; 8];
        for (c, wc) in w.iter_mut().enumerate() {
            let wx = if c & 1 != 0 { x } else { 1.0 - x };
            let wy = if c & 2 != 0 { y } else { 1.0 - y };
            let wz = if c & 4 != 0 { z } else { 1.0 - z };
            *wc = wx * wy * wz;
        }
        w
    }

    /// Gradient weights: d w_c / d p (per metre, given `inv_voxel`).
    #[inline]
    pub fn grad_weights(&self, inv_voxel: f32) -> [[f32; 3]; 8] {
        let [x, y, z] = self.frac;
        let mut g = [[0.0; 3]; 8];
        for (c, gc) in g.iter_mut().enumerate() {
            let (bx, by, bz) = (c & 1 != 0, c & 2 != 0, c & 4 != 0);
            let wx = if bx { x } else { 1.0 - x };
            let wy = if by { y } else { 1.0 - y };
            let wz = if bz { z } else { 1.0 - z };
            let dx = if bx { 1.0 } else { -1.0 };
            let dy = if by { 1.0 } else { -1.0 };
            let dz = if bz { 1.0 } else { -1.0 };
            *gc = [dx * wy * wz * inv_voxel, wx * dy * wz * inv_voxel, wx * wy * dz * inv_voxel];
        }
        g
    }

    /// Adds `coef` times each corner's weight to the gradient of the stored corners (the
    /// derivative of `coef * value()` with respect to the grid values).
    #[inline]
    pub fn scatter(&self, coef: f32, grad: &mut [f32]) {
        let w = self.weights();
        for k in 0..8 {
            if self.index[k] != usize::MAX {
                grad[self.index[k]] += coef * w[k];
            }
        }
    }

    /// Interpolated value.
    #[inline(always)]
    pub fn value(&self) -> f32 {
        let w = self.weights();
        (0..8).map(|c| w[c] * self.value[c]).sum()
    }

    /// Interpolated gradient, per metre.
    #[inline(always)]
    pub fn gradient(&self, inv_voxel: f32) -> [f32; 3] {
        let g = self.grad_weights(inv_voxel);
        let mut out = [0.0f32; 3];
        for c in 0..8 {
            for a in 0..3 {
                out[a] += g[c][a] * self.value[c];
            }
        }
        out
    }
}

impl SdfGrid {
    /// Blocks per axis.
    pub fn blocks(&self) -> [usize; 3] {
        [self.dims[0] / BLOCK, self.dims[1] / BLOCK, self.dims[2] / BLOCK]
    }

    /// Number of stored blocks.
    pub fn stored_blocks(&self) -> usize {
        self.values.len() / BLOCK3
    }

    /// (block-table index, stored index) of every stored block, in table order.
    pub fn stored_block_list(&self) -> Vec<(usize, usize)> {
        let stored = self.stored_blocks();
        (0..self.block_table.len())
            .filter_map(|b| {
                let s = self.block_table[b] as usize;
                (s < stored).then_some((b, s))
            })
            .collect()
    }

    /// Grid coordinates (i, j, k) of sample `l` (x fastest, `l < BLOCK3`) of the block at
    /// table index `b`.
    #[inline]
    pub fn block_sample_ijk(&self, b: usize, l: usize) -> [usize; 3] {
        let nb = self.blocks();
        let (bx, by, bz) = (b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1]));
        [bx * BLOCK + l % BLOCK, by * BLOCK + (l / BLOCK) % BLOCK, bz * BLOCK + l / (BLOCK * BLOCK)]
    }

    /// World position of sample (i, j, k).
    pub fn sample_pos(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        [
            self.origin[0] + self.voxel * i as f64,
            self.origin[1] + self.voxel * j as f64,
            self.origin[2] + self.voxel * k as f64,
        ]
    }

    /// World-space box covered by the samples: (min, max).
    pub fn extent(&self) -> ([f64; 3], [f64; 3]) {
        let max = self.sample_pos(self.dims[0] - 1, self.dims[1] - 1, self.dims[2] - 1);
        (self.origin, max)
    }

    /// Builds a grid by sampling `f` (world position -> signed distance), storing only blocks
    /// where some sample (or the block's neighbourhood up to `band`) is within `band` of zero.
    /// `dims` is rounded up to multiples of [`BLOCK`].
    pub fn from_fn<F>(origin: [f64; 3], voxel: f64, dims: [usize; 3], band: f32, frame: &str, f: F) -> Self
    where
        F: Fn([f64; 3]) -> f32 + Sync,
    {
        use rayon::prelude::*;
        let dims = dims.map(|d| d.div_ceil(BLOCK).max(1) * BLOCK);
        let nb = [dims[0] / BLOCK, dims[1] / BLOCK, dims[2] / BLOCK];
        let total = nb[0] * nb[1] * nb[2];
        let grid0 = SdfGrid {
            origin,
            voxel,
            dims,
            truncation: band.abs().max(voxel as f32),
            frame: frame.to_string(),
            block_table: Vec::new(),
            values: Vec::new(),
        };
        let blocks: Vec<(bool, Vec<f32>)> = (0..total)
            .into_par_iter()
            .map(|b| {
                let (bx, by, bz) = (b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1]));
                let mut vals = Vec::with_capacity(BLOCK3);
                for lz in 0..BLOCK {
                    for ly in 0..BLOCK {
                        for lx in 0..BLOCK {
                            let p = grid0.sample_pos(bx * BLOCK + lx, by * BLOCK + ly, bz * BLOCK + lz);
                            vals.push(f(p));
                        }
                    }
                }
                (vals[0] < 0.0, vals)
            })
            .collect();
        // A block is stored if it or any face/edge/corner neighbour has a sample in the band,
        // so that every cell whose corners straddle zero has all 8 corners stored.
        let near: Vec<bool> = blocks.iter().map(|(_, v)| v.iter().any(|x| x.abs() <= band)).collect();
        let mut table = vec![ABSENT_OUTSIDE; total];
        let mut values = Vec::new();
        for b in 0..total {
            let (bx, by, bz) = (b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1]));
            let mut keep = false;
            for dz in -1i64..=1 {
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (x, y, z) = (bx as i64 + dx, by as i64 + dy, bz as i64 + dz);
                        if x < 0
                            || y < 0
                            || z < 0
                            || x >= nb[0] as i64
                            || y >= nb[1] as i64
                            || z >= nb[2] as i64
                        {
                            continue;
                        }
                        keep |= near[x as usize + nb[0] * (y as usize + nb[1] * z as usize)];
                    }
                }
            }
            if keep {
                table[b] = (values.len() / BLOCK3) as u32;
                values.extend_from_slice(&blocks[b].1);
            } else {
                table[b] = if blocks[b].0 { ABSENT_INSIDE } else { ABSENT_OUTSIDE };
            }
        }
        let trunc = grid0.truncation;
        // Clamp stored values to the truncation so absent and stored neighbours agree in scale.
        values.iter_mut().for_each(|v| *v = v.clamp(-trunc, trunc));
        SdfGrid { block_table: table, values, ..grid0 }
    }

    /// Value of sample (i, j, k) and its index into `values` (`usize::MAX` if absent).
    #[inline]
    pub fn sample(&self, i: usize, j: usize, k: usize) -> (f32, usize) {
        let nb = self.blocks();
        let b = (i / BLOCK) + nb[0] * ((j / BLOCK) + nb[1] * (k / BLOCK));
        match self.block_table[b] {
            ABSENT_OUTSIDE => (self.truncation, usize::MAX),
            ABSENT_INSIDE => (-self.truncation, usize::MAX),
            s => {
                let local = (i % BLOCK) + BLOCK * ((j % BLOCK) + BLOCK * (k % BLOCK));
                let idx = s as usize * BLOCK3 + local;
                (self.values[idx], idx)
            }
        }
    }

    /// The cell of world point `p` (its lowest corner's sample indices), the fractional
    /// position in it and `p` in grid units; `None` outside the sampled box.
    #[inline(always)]
    fn cell_of(&self, p: [f64; 3]) -> Option<([usize; 3], [f32; 3], [f64; 3])> {
        let inv = 1.0 / self.voxel;
        let mut cell = [0usize; 3];
        let mut frac = [0f32; 3];
        let mut grid_at = [0f64; 3];
        for a in 0..3 {
            let g = (p[a] - self.origin[a]) * inv;
            if !(g >= 0.0 && g <= (self.dims[a] - 1) as f64) {
                return None;
            }
            // g >= 0, so truncation is floor; g < 4096 (MAX_SAMPLES_PER_AXIS), so the
            // conversion through i32 is exact and cheaper than a saturating one to usize.
            let c = (g as i32 as usize).min(self.dims[a] - 2);
            cell[a] = c;
            frac[a] = (g - c as f64) as f32;
            grid_at[a] = g;
        }
        Some((cell, frac, grid_at))
    }

    /// The interpolation stencil at world point `p`; `None` outside the sampled box.
    #[inline]
    pub fn stencil(&self, p: [f64; 3]) -> Option<Stencil> {
        let (cell, frac, _) = self.cell_of(p)?;
        self.stencil_at(cell, frac, false)
    }

    /// What a march along unit direction `l` finds at `p`: [`Self::stencil`] where at least
    /// one corner is stored (`stencil(p).filter(|s| s.index.iter().any(|&k| k != usize::MAX))`),
    /// else a skip, with how far the ray stays in cells that have no stored corner either.
    ///
    /// Block `b`'s cells are those with `cell / BLOCK == b`: the cube `[BLOCK b, BLOCK (b + 1))`
    /// of grid coordinates. Their corners lie in blocks `b` and `b + 1` on each axis, so when
    /// those (up to eight) blocks are all absent, the ray can jump to the cube's exit. When
    /// only block `b` is absent, its interior cells (`cell % BLOCK < BLOCK - 1`) are skipped
    /// the same way. A shadow ray's march meets such cells for most of its length (60 % of
    /// its samples on fixtures/chair), and a cell on a block face, one voxel thick, would
    /// otherwise be stepped through one sample at a time.
    #[inline(always)]
    pub fn march_cell(&self, p: [f64; 3], l: [f64; 3]) -> MarchCell {
        let Some((cell, frac, grid_at)) = self.cell_of(p) else { return MarchCell::Skip(None) };
        if let Some(st) = self.stencil_at(cell, frac, true) {
            return MarchCell::Stored(st);
        }
        let nb = self.blocks();
        let b = cell.map(|c| c / BLOCK);
        let absent =
            |x: usize, y: usize, z: usize| self.block_table[x + nb[0] * (y + nb[1] * z)] >= ABSENT_INSIDE;
        let up = [0, 1, 2].map(|a| (b[a] + 1).min(nb[a] - 1));
        let mut cube_absent = true;
        for z in b[2]..=up[2] {
            for y in b[1]..=up[1] {
                for x in b[0]..=up[0] {
                    cube_absent &= absent(x, y, z);
                }
            }
        }
        // The box of grid coordinates the ray stays in: the whole cube, or the block's
        // interior cells (a boundary cell of a partly stored cube is stepped over).
        let extent = if cube_absent {
            BLOCK
        } else if cell.iter().all(|&c| c % BLOCK != BLOCK - 1) {
            BLOCK - 1
        } else {
            return MarchCell::Skip(None);
        };
        let inv = 1.0 / self.voxel;
        let mut exit = f64::INFINITY;
        for a in 0..3 {
            let lo = (b[a] * BLOCK) as f64;
            // The last block's cube ends at the box's far face.
            let hi = ((b[a] * BLOCK + extent).min(self.dims[a] - 1)) as f64;
            let v = l[a] * inv;
            let t = if v > 0.0 {
                (hi - grid_at[a]) / v
            } else if v < 0.0 {
                (lo - grid_at[a]) / v
            } else {
                f64::INFINITY
            };
            exit = exit.min(t);
        }
        MarchCell::Skip(Some(exit.max(0.0)))
    }

    /// The stencil of `cell`; `None` only with `skip_absent`, when no corner is stored.
    #[inline(always)]
    fn stencil_at(&self, cell: [usize; 3], frac: [f32; 3], skip_absent: bool) -> Option<Stencil> {
        let mut index = [usize::MAX; 8];
        let mut value = [0f32; 8];
        let nb = self.blocks();
        let interior = cell.iter().all(|&c| c % BLOCK != BLOCK - 1);
        if interior {
            // All 8 corners in one block: one table lookup.
            let b = (cell[0] / BLOCK) + nb[0] * ((cell[1] / BLOCK) + nb[1] * (cell[2] / BLOCK));
            let entry = self.block_table[b];
            if skip_absent && entry >= ABSENT_INSIDE {
                return None;
            }
            match entry {
                ABSENT_OUTSIDE => value = [self.truncation; 8],
                ABSENT_INSIDE => value = [-self.truncation; 8],
                s => {
                    let base = s as usize * BLOCK3
                        + (cell[0] % BLOCK)
                        + BLOCK * ((cell[1] % BLOCK) + BLOCK * (cell[2] % BLOCK));
                    for c in 0..8 {
                        let idx = base + (c & 1) + BLOCK * (((c >> 1) & 1) + BLOCK * ((c >> 2) & 1));
                        index[c] = idx;
                        value[c] = self.values[idx];
                    }
                }
            }
            return Some(Stencil { index, value, frac });
        }
        if skip_absent {
            // The corners span two to eight blocks: stored if any of them is.
            let lo = cell.map(|c| c / BLOCK);
            let hi = cell.map(|c| (c + 1) / BLOCK);
            let mut any_stored = false;
            for bz in lo[2]..=hi[2] {
                for by in lo[1]..=hi[1] {
                    for bx in lo[0]..=hi[0] {
                        any_stored |= self.block_table[bx + nb[0] * (by + nb[1] * bz)] < ABSENT_INSIDE;
                    }
                }
            }
            if !any_stored {
                return None;
            }
        }
        for c in 0..8 {
            let (v, idx) = self.sample(cell[0] + (c & 1), cell[1] + ((c >> 1) & 1), cell[2] + ((c >> 2) & 1));
            index[c] = idx;
            value[c] = v;
        }
        Some(Stencil { index, value, frac })
    }

    /// Signed distance at `p`; `+truncation` outside the sampled box.
    #[inline]
    pub fn eval(&self, p: [f64; 3]) -> f32 {
        self.stencil(p).map_or(self.truncation, |s| s.value())
    }

    /// Signed distance and gradient (per metre) at `p`; outside the box, `+truncation` and 0.
    #[inline]
    pub fn eval_grad(&self, p: [f64; 3]) -> (f32, [f32; 3]) {
        match self.stencil(p) {
            Some(s) => (s.value(), s.gradient((1.0 / self.voxel) as f32)),
            None => (self.truncation, [0.0; 3]),
        }
    }

    /// The header written to `sdf.bin`.
    pub fn header(&self) -> SdfHeader {
        SdfHeader {
            origin: self.origin,
            voxel: self.voxel,
            dims: self.dims,
            block: BLOCK,
            truncation: self.truncation,
            stored_blocks: self.stored_blocks(),
            frame: self.frame.clone(),
        }
    }

    /// Serialises to the `sdf.bin` format.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.header()).unwrap_or_default();
        let mut out =
            Vec::with_capacity(16 + header.len() + 4 * (self.block_table.len() + self.values.len()));
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
        out.extend_from_slice(&header);
        for b in &self.block_table {
            out.extend_from_slice(&b.to_le_bytes());
        }
        for v in &self.values {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }

    /// Writes `sdf.bin` atomically (temporary name, then rename).
    pub fn write(&self, path: &Path) -> Result<(), GridError> {
        let io = |source| GridError::Io { path: path.display().to_string(), source };
        let tmp = crate::io::tmp_path(path);
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(&self.to_bytes()).map_err(io)?;
        f.sync_all().map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads `sdf.bin`.
    pub fn read(path: &Path) -> Result<Self, GridError> {
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|source| GridError::Io { path: path.display().to_string(), source })?;
        Self::from_bytes(&bytes).map_err(|msg| GridError::Format { path: path.display().to_string(), msg })
    }

    /// Parses the `sdf.bin` format, checking every size and value.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        let rd = ByteReader(bytes);
        let take = |at: usize, n: usize| rd.take(at, n);
        if take(0, 8)? != MAGIC {
            return Err("missing UMBRASDF magic".into());
        }
        let u32_at = |at: usize| rd.u32_at(at);
        let version = u32_at(8)?;
        if version != VERSION {
            return Err(format!("format version {version}, this umbra reads {VERSION}"));
        }
        let hlen = u32_at(12)?;
        if hlen > MAX_HEADER_BYTES {
            return Err(format!("header of {hlen} bytes is too large"));
        }
        let header: SdfHeader =
            serde_json::from_slice(take(16, hlen as usize)?).map_err(|e| format!("header: {e}"))?;
        if header.block != BLOCK {
            return Err(format!("block size {} (expected {BLOCK})", header.block));
        }
        if header.dims.iter().any(|&d| d < BLOCK || d % BLOCK != 0 || d > MAX_SAMPLES_PER_AXIS) {
            return Err(format!(
                "dims {:?} must be multiples of {BLOCK} between {BLOCK} and {MAX_SAMPLES_PER_AXIS}",
                header.dims
            ));
        }
        if !(header.voxel.is_finite() && header.voxel >= MIN_VOXEL)
            || header.origin.iter().any(|v| !v.is_finite())
        {
            return Err("voxel must be positive and origin finite".into());
        }
        if !(header.truncation.is_finite() && header.truncation > 0.0 && header.truncation <= MAX_ABS_VALUE) {
            return Err(format!("truncation must be positive and at most {MAX_ABS_VALUE} m"));
        }
        let total = header.dims.iter().map(|d| d / BLOCK).product::<usize>();
        if header.stored_blocks > total {
            return Err(format!("{} stored blocks but the grid has {total}", header.stored_blocks));
        }
        let mut at = 16 + hlen as usize;
        let table_bytes = take(at, total * 4)?;
        let block_table: Vec<u32> =
            table_bytes.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        at += total * 4;
        let mut seen = vec![false; header.stored_blocks];
        for &b in &block_table {
            if b != ABSENT_OUTSIDE && b != ABSENT_INSIDE {
                let s = seen.get_mut(b as usize).ok_or_else(|| format!("block index {b} out of range"))?;
                if *s {
                    return Err(format!("block index {b} used twice"));
                }
                *s = true;
            }
        }
        if seen.iter().any(|s| !s) {
            return Err("a stored block is not referenced".into());
        }
        let n = header.stored_blocks * BLOCK3;
        let values = rd.f32s(at, n)?;
        if bytes.len() != at + n * 4 {
            return Err(format!("{} trailing bytes", bytes.len() - at - n * 4));
        }
        // Fuzzing found finite but huge values (1e38) whose interpolation overflows to inf.
        if values.iter().any(|v| !v.is_finite() || v.abs() > MAX_ABS_VALUE) {
            return Err(format!("a stored value is NaN, infinite or above {MAX_ABS_VALUE} m"));
        }
        Ok(SdfGrid {
            origin: header.origin,
            voxel: header.voxel,
            dims: header.dims,
            truncation: header.truncation,
            frame: header.frame,
            block_table,
            values,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere_grid() -> SdfGrid {
        SdfGrid::from_fn([-1.0; 3], 2.0 / 63.0, [64; 3], 0.1, "board", |p| {
            ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.6) as f32
        })
    }

    #[test]
    fn sphere_values_and_gradient() {
        let g = sphere_grid();
        assert!(g.stored_blocks() < g.block_table.len());
        // Trilinear interpolation of a smooth field: error O(h^2 * curvature), h = 0.032.
        // Points within half the band of the surface, so no corner is clamped to the truncation.
        for p in [[0.6f64, 0.0, 0.0], [0.0, -0.55, 0.2], [0.33, 0.33, 0.33]] {
            let exact = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.6;
            let (v, gr) = g.eval_grad(p);
            assert!((v as f64 - exact).abs() < 0.01, "{v} vs {exact}");
            let n = (gr[0] * gr[0] + gr[1] * gr[1] + gr[2] * gr[2]).sqrt();
            assert!((n - 1.0).abs() < 0.1, "|grad| = {n}");
        }
        assert!(g.eval([0.0; 3]) < 0.0);
        assert!(g.eval([0.95, 0.95, 0.95]) > 0.0);
    }

    /// The march's fast paths: `march_cell` stores `stencil` except on all-absent cells, and
    /// every point before a jump's end is one of those too. Some jumps cross a block face
    /// (the cube of an absent neighbourhood), not only a block's interior cells.
    #[test]
    fn march_cell_agrees_with_stencil() {
        let g = sphere_grid();
        let mut rng = crate::rng::SplitMix64(7);
        let (mut skipped, mut jumps, mut on_faces) = (0usize, 0usize, 0usize);
        for _ in 0..400 {
            let o = [0.0; 3].map(|_: f64| rng.next_f64() * 2.2 - 1.1);
            let d = [0.0; 3].map(|_: f64| rng.next_f64() * 2.0 - 1.0);
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
            let l = d.map(|v| v / n);
            for k in 0..300 {
                let t = k as f64 * 0.007;
                let p = [o[0] + t * l[0], o[1] + t * l[1], o[2] + t * l[2]];
                let full = g.stencil(p).filter(|st| st.index.iter().any(|&i| i != usize::MAX));
                let fast = match g.march_cell(p, l) {
                    MarchCell::Stored(st) => Some(st),
                    MarchCell::Skip(_) => None,
                };
                assert_eq!(
                    full.map(|st| (st.index, st.value, st.frac)),
                    fast.map(|st| (st.index, st.value, st.frac))
                );
                skipped += usize::from(fast.is_none());
                let MarchCell::Skip(Some(dt)) = g.march_cell(p, l) else { continue };
                jumps += 1;
                for m in 0..20 {
                    let s = dt * (m as f64 / 20.0) * (1.0 - 1e-9);
                    let q = [p[0] + s * l[0], p[1] + s * l[1], p[2] + s * l[2]];
                    assert!(
                        matches!(g.march_cell(q, l), MarchCell::Skip(Some(_))),
                        "{q:?}, {s} of {dt} along the jump, left the absent cells"
                    );
                    let (cell, _, _) = g.cell_of(q).expect("a skipped point inside the box");
                    on_faces += usize::from(cell.iter().any(|&c| c % BLOCK == BLOCK - 1));
                }
            }
        }
        assert!(
            skipped > 1000 && jumps > 1000 && on_faces > 100,
            "{skipped} skipped, {jumps} jumps, {on_faces} jumped points on block faces: the rays \
             missed the absent blocks"
        );
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let g = sphere_grid();
        let p = [0.41, -0.23, 0.17];
        let (_, gr) = g.eval_grad(p);
        let h = 1e-4;
        for a in 0..3 {
            let (mut pp, mut pm) = (p, p);
            pp[a] += h;
            pm[a] -= h;
            let fd = (g.eval(pp) - g.eval(pm)) / (2.0 * h as f32);
            assert!((fd - gr[a]).abs() < 1e-2, "axis {a}: fd {fd} analytic {}", gr[a]);
        }
    }

    #[test]
    fn file_round_trip_and_rejects_garbage() {
        let g = sphere_grid();
        let bytes = g.to_bytes();
        assert_eq!(SdfGrid::from_bytes(&bytes).unwrap(), g);
        assert!(SdfGrid::from_bytes(&bytes[..bytes.len() - 3]).is_err());
        assert!(SdfGrid::from_bytes(b"UMBRASDF").is_err());
        assert!(SdfGrid::from_bytes(&[]).is_err());
    }
}
