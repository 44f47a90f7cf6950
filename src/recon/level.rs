//! One level of the coarse-to-fine schedule: its grid box and image scale, and the sparse
//! grid built from dense samples or resampled from the coarser level.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::grid::{ABSENT_INSIDE, ABSENT_OUTSIDE, BLOCK, BLOCK3};
use super::hits::world_ground;
use super::shading::ShadingImages;
use super::{ReconError, ReconInput, SdfGrid};

/// The input seen at 1 / `k` of the resolution: pixel (u, v) covers the full-resolution
/// pixels k u .. k u + k - 1 (a partial last row or column is dropped), its ray passes
/// through their centre, its mask and confidence are their means, its silhouette their union.
/// The camera keeps its distortion (in normalised coordinates) with `f / k` and
/// `c' = (c - (k - 1) / 2) / k`.
pub fn downsample_input(input: &ReconInput, k: usize) -> ReconInput {
    let k = k.max(1);
    let (w, h) = (input.width as usize, input.height as usize);
    let (wd, hd) = ((w / k).max(1), (h / k).max(1));
    let mut rig = input.rig.clone();
    let c = &mut rig.camera;
    let kf = k as f64;
    c.fx /= kf;
    c.fy /= kf;
    c.cx = (c.cx - (kf - 1.0) / 2.0) / kf;
    c.cy = (c.cy - (kf - 1.0) / 2.0) / kf;
    c.width = wd as u32;
    c.height = hd as u32;
    let box_mean = |src: &[f32]| -> Vec<f32> {
        (0..wd * hd)
            .map(|p| {
                let (u, v) = (p % wd, p / wd);
                let mut sum = 0.0f32;
                for y in v * k..(v * k + k).min(h) {
                    for x in u * k..(u * k + k).min(w) {
                        sum += src[y * w + x];
                    }
                }
                sum / (k * k) as f32
            })
            .collect()
    };
    let box_min = |src: &[f32]| -> Vec<f32> {
        (0..wd * hd)
            .map(|p| {
                let (u, v) = (p % wd, p / wd);
                let mut low = f32::INFINITY;
                for y in v * k..(v * k + k).min(h) {
                    for x in u * k..(u * k + k).min(w) {
                        low = low.min(src[y * w + x]);
                    }
                }
                low
            })
            .collect()
    };
    let silhouette = input.silhouette.as_ref().map(|s| {
        (0..wd * hd)
            .map(|p| {
                let (u, v) = (p % wd, p / wd);
                (v * k..(v * k + k).min(h)).any(|y| (u * k..(u * k + k).min(w)).any(|x| s[y * w + x]))
            })
            .collect()
    });
    ReconInput {
        rig,
        width: wd as u32,
        height: hd as u32,
        masks: input.masks.par_iter().map(|m| box_mean(m)).collect(),
        confidence: input.confidence.as_ref().map(|cs| cs.par_iter().map(|c| box_mean(c)).collect()),
        silhouette,
        shading: input.shading.as_ref().map(|sh| ShadingImages {
            intensity: sh.intensity.par_iter().map(|m| box_mean(m)).collect(),
            // A block with a saturated pixel is saturated.
            weight: sh.weight.par_iter().map(|m| box_min(m)).collect(),
            light_scale: sh.light_scale.clone(),
            groups: sh.groups.clone(),
            masks_from_photos: sh.masks_from_photos,
            // The mean of k^2 independent pixels.
            noise: sh.noise / k as f32,
            encoding: sh.encoding,
        }),
    }
}

/// Image downsampling for a level of voxel size `voxel`: about one image pixel per 1.5
/// voxels (rounded), with a ground plane; none without. Measured (`umbra recon CAPTURE
/// --gt-masks --set image_scales=[..]`, depth L1 / normal MAE / Chamfer; `docs/recon.md`):
/// the rendered 512 x 512 chair (5.6 and 2.8 px per voxel) [4, 2] against [1, 1]: 1.08 mm /
/// 14.1 deg / 1.45 mm against 1.20 / 15.0 / 1.50, 13 % faster; fixtures/chair (2.8, 1.4 px)
/// [2, 1]: 1.04 / 14.0 / 1.50 against 1.08 / 14.4 / 1.50; fixtures/knot (1.6, 0.8 px) [2, 1]
/// was worse (2.05 mm against 1.81), so 1.6 px per voxel rounds to 1. DeepShadow's scenes
/// (no ground, 4 / 2 / 1 px per voxel) were worse with [2, 1, 1] and [4, 2, 1] (cactus nMZE
/// 0.086 -> 0.102 / 0.110, sine_surface 0.026 -> 0.032 / 0.042).
pub fn auto_image_scale(input: &ReconInput, bound: &crate::rig::Bound, voxel: f64) -> usize {
    if !world_ground(&input.rig) {
        return 1;
    }
    let cam = input.rig.cam_from_world.inverse() * Point3::origin();
    let dist = (Vector3::from(bound.center) - cam.coords).norm();
    if dist <= 0.0 || !dist.is_finite() {
        return 1;
    }
    let px_per_voxel = voxel * input.rig.camera.fx.max(input.rig.camera.fy) / dist;
    ((px_per_voxel / 1.5).round() as usize).clamp(1, 8)
}

/// Builds the sparse grid from dense samples: blocks with any sample below `band` are stored.
pub(crate) fn grid_from_dense(
    origin: [f64; 3],
    voxel: f64,
    dims: [usize; 3],
    dense: &[f32],
    band: f32,
    frame: &str,
) -> SdfGrid {
    let nb = [dims[0] / BLOCK, dims[1] / BLOCK, dims[2] / BLOCK];
    let mut table = vec![ABSENT_OUTSIDE; nb[0] * nb[1] * nb[2]];
    let mut values = Vec::new();
    for bz in 0..nb[2] {
        for by in 0..nb[1] {
            for bx in 0..nb[0] {
                let mut block = Vec::with_capacity(BLOCK3);
                for lz in 0..BLOCK {
                    for ly in 0..BLOCK {
                        for lx in 0..BLOCK {
                            let (i, j, k) = (bx * BLOCK + lx, by * BLOCK + ly, bz * BLOCK + lz);
                            block.push(dense[i + dims[0] * (j + dims[1] * k)].min(band));
                        }
                    }
                }
                let b = bx + nb[0] * (by + nb[1] * bz);
                if block.iter().any(|&v| v < band) {
                    if block.iter().all(|&v| v < -band) {
                        table[b] = ABSENT_INSIDE;
                        continue;
                    }
                    table[b] = (values.len() / BLOCK3) as u32;
                    values.extend_from_slice(&block);
                }
            }
        }
    }
    SdfGrid { origin, voxel, dims, truncation: band, frame: frame.into(), block_table: table, values }
}

/// The grid box of a level: the bound's box (cut below the board), `n` samples on the
/// longest axis, rounded up to whole blocks.
pub(crate) fn level_box(input: &ReconInput, n: usize) -> Result<([f64; 3], f64, [usize; 3]), ReconError> {
    let b = input
        .rig
        .bound
        .ok_or_else(|| ReconError::Input("no bounding sphere ([object] in capture.toml)".into()))?;
    let (mut lo, mut hi) = ([0.0; 3], [0.0; 3]);
    for a in 0..3 {
        lo[a] = b.center[a] - b.radius;
        hi[a] = b.center[a] + b.radius;
    }
    if !world_ground(&input.rig) {
        // Everything seen is learned, so only the part of the bound inside the view matters:
        // its box is far smaller than the sphere's for a scene that fills the view.
        (lo, hi) = visible_box(input, &b).unwrap_or((lo, hi));
    }
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let voxel = extent / (n as f64 - 1.0);
    if let Some(s) = input.rig.ground.surface() {
        // Down to the lowest ground point seen, which may lie below the board.
        lo[2] = lo[2].max(s.z_range_world[0] - 3.0 * voxel);
    } else if world_ground(&input.rig) {
        lo[2] = lo[2].max(-3.0 * voxel);
    }
    let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / voxel).ceil() as usize + 1).div_ceil(BLOCK) * BLOCK);
    Ok((lo, voxel, dims))
}

/// The box around the points of the bound that project into the image, padded by one
/// lattice step; `None` when none does.
pub(crate) fn visible_box(input: &ReconInput, b: &crate::rig::Bound) -> Option<([f64; 3], [f64; 3])> {
    const N: usize = 48;
    let step = 2.0 * b.radius / N as f64;
    let (w, h) = (input.width as f64, input.height as f64);
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for k in 0..=N {
        for j in 0..=N {
            for i in 0..=N {
                let p = Vector3::new(
                    b.center[0] - b.radius + step * i as f64,
                    b.center[1] - b.radius + step * j as f64,
                    b.center[2] - b.radius + step * k as f64,
                );
                if (p - Vector3::from(b.center)).norm() > b.radius {
                    continue;
                }
                let pc = input.rig.cam_from_world * Point3::from(p);
                let Some(uv) = input.rig.camera.project(&pc) else { continue };
                if pc.z <= 0.0 || uv.x < -1.0 || uv.y < -1.0 || uv.x > w || uv.y > h {
                    continue;
                }
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a] - step);
                    hi[a] = hi[a].max(p[a] + step);
                }
            }
        }
    }
    (lo[0] <= hi[0]).then_some((lo, hi))
}

/// Resamples `src` trilinearly onto a new box (coarse to fine).
pub(crate) fn resample(src: &SdfGrid, origin: [f64; 3], voxel: f64, dims: [usize; 3], band: f32) -> SdfGrid {
    let n = dims[0] * dims[1] * dims[2];
    let dense: Vec<f32> = (0..n)
        .into_par_iter()
        .map(|idx| {
            let (i, j, k) = (idx % dims[0], (idx / dims[0]) % dims[1], idx / (dims[0] * dims[1]));
            src.eval([
                origin[0] + voxel * i as f64,
                origin[1] + voxel * j as f64,
                origin[2] + voxel * k as f64,
            ])
        })
        .collect();
    grid_from_dense(origin, voxel, dims, &dense, band, &src.frame)
}

/// `map(position, value)` at every sample of `g`'s box, densely.
pub(crate) fn dense_map<T: Send>(g: &SdfGrid, map: impl Fn([f64; 3], f32) -> T + Sync) -> Vec<T> {
    let dims = g.dims;
    (0..dims[0] * dims[1] * dims[2])
        .into_par_iter()
        .map(|idx| {
            let (i, j, k) = (idx % dims[0], (idx / dims[0]) % dims[1], idx / (dims[0] * dims[1]));
            map(g.sample_pos(i, j, k), g.sample(i, j, k).0)
        })
        .collect()
}

/// The dense hull distance (clamped to the band) at every stored sample of `g`.
pub(crate) fn hull_floor(g: &SdfGrid, dense: &[f32], band: f32) -> Vec<f32> {
    let mut floor = vec![f32::NEG_INFINITY; g.values.len()];
    for (b, s) in g.stored_block_list() {
        for l in 0..BLOCK3 {
            let [i, j, k] = g.block_sample_ijk(b, l);
            floor[s * BLOCK3 + l] = dense[i + g.dims[0] * (j + g.dims[1] * k)].min(band);
        }
    }
    floor
}
