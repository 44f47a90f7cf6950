//! The metrics, each a plain function on typed inputs (no files).
//!
//! Maps are row-major, `width * height` values; pixel (u, v) is index `v * width + u`.
//! A depth of `0` (or any non-finite or negative value) means "no surface at this pixel".
//!
//! ```text
//! depth L1        = mean_{p in M} |D_est(p) - D_gt(p)|            M = mask and both depths valid
//! depth L1 (ICP)  = mean_{p in M} |z(T X_est(p)) - D_gt(p)|        T = rigid ICP of X_est onto X_gt
//! nMZE            = mean_{all p} e(p),  e = |n(D_est)(p) - n(D_gt)(p)| where both are valid,
//!                   1 where exactly one is valid, 0 where neither is;
//!                   n(D) = (D - min D) / (max D - min D) over D's valid pixels (0 if max = min)
//! normal MAE      = mean_{p in mask, both normals non-zero} acos(<n_est, n_gt>) in degrees
//! Chamfer         = (mean_a d(a, B) + mean_b d(b, A)) / 2,  A, B uniform samples of the meshes,
//!                   d(x, S) = distance to the nearest sample of S
//! F-score(tau)    = 2 P R / (P + R), P = frac{a : d(a, B) < tau}, R = frac{b : d(b, A) < tau}
//! shadow agreement= frac{p : [est(p) >= 0.5] == [gt(p) >= 0.5]} over pixels farther than k px
//!                   (Chebyshev) from a true shadow edge
//! ```

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

use super::icp::{icp_point_to_plane, IcpOptions, IcpResult};
use super::EvalError;
use crate::geom::CameraModel;
use crate::mesh::Mesh;
use crate::raster::near_edge;

/// A single-channel map (depth, mask) of the fixed view.
#[derive(Clone, Debug, PartialEq)]
pub struct Map {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` values, row-major.
    pub data: Vec<f32>,
}

impl Map {
    /// A map of `width x height` filled with `v`.
    pub fn filled(width: u32, height: u32, v: f32) -> Self {
        Map { width, height, data: vec![v; (width * height) as usize] }
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// True for a 0 x 0 map.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Pixels where the value is at least `threshold`.
    pub fn to_mask(&self, threshold: f32) -> Vec<bool> {
        self.data.iter().map(|&v| v >= threshold).collect()
    }
}

/// A camera-frame unit normal per pixel; `[0, 0, 0]` where there is none.
#[derive(Clone, Debug, PartialEq)]
pub struct NormalMap {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` normals, row-major.
    pub data: Vec<[f32; 3]>,
}

/// True where a depth value denotes a surface.
#[inline]
pub fn depth_valid(d: f32) -> bool {
    d.is_finite() && d > 0.0
}

fn same_size(what: &str, a: (u32, u32), b: (u32, u32)) -> Result<(), EvalError> {
    if a != b {
        return Err(EvalError::SizeMismatch { what: what.to_string(), est: a, gt: b });
    }
    Ok(())
}

fn check_mask(what: &str, mask: Option<&[bool]>, n: usize) -> Result<(), EvalError> {
    if let Some(m) = mask {
        if m.len() != n {
            return Err(EvalError::Invalid(format!("{what}: mask has {} pixels, map has {n}", m.len())));
        }
    }
    Ok(())
}

/// Depth L1 inside a mask.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DepthL1 {
    /// Mean absolute depth difference, metres (`None` when no pixel qualifies).
    pub l1_m: Option<f64>,
    /// Pixels that entered the mean.
    pub pixels: usize,
    /// Fraction of the mask's pixels with a true depth where the estimate has none.
    pub missing_fraction: f64,
}

/// Mean |D_est - D_gt| over pixels inside `mask` (all pixels when `None`) where both are valid.
pub fn depth_l1(est: &Map, gt: &Map, mask: Option<&[bool]>) -> Result<DepthL1, EvalError> {
    same_size("depth", (est.width, est.height), (gt.width, gt.height))?;
    check_mask("depth", mask, gt.len())?;
    let (mut sum, mut n, mut in_mask, mut missing) = (0.0f64, 0usize, 0usize, 0usize);
    for i in 0..gt.len() {
        if mask.is_some_and(|m| !m[i]) || !depth_valid(gt.data[i]) {
            continue;
        }
        in_mask += 1;
        if !depth_valid(est.data[i]) {
            missing += 1;
            continue;
        }
        sum += (est.data[i] as f64 - gt.data[i] as f64).abs();
        n += 1;
    }
    Ok(DepthL1 {
        l1_m: (n > 0).then(|| sum / n as f64),
        pixels: n,
        missing_fraction: if in_mask > 0 { missing as f64 / in_mask as f64 } else { 0.0 },
    })
}

/// Camera-frame point seen at pixel index `i` with z-depth `d`.
fn back_project(camera: &CameraModel, width: u32, i: usize, d: f64) -> Option<Point3<f64>> {
    let (u, v) = ((i % width as usize) as f64, (i / width as usize) as f64);
    let n = camera.pixel_to_normalized(u, v)?;
    Some(Point3::new(n.x * d, n.y * d, d))
}

/// Camera-frame points of every valid pixel of `depth` (inside `mask`), with their indices.
pub fn depth_to_points(
    camera: &CameraModel,
    depth: &Map,
    mask: Option<&[bool]>,
) -> Vec<(usize, Point3<f64>)> {
    (0..depth.len())
        .into_par_iter()
        .filter(|&i| mask.is_none_or(|m| m[i]) && depth_valid(depth.data[i]))
        .filter_map(|i| back_project(camera, depth.width, i, depth.data[i] as f64).map(|p| (i, p)))
        .collect()
}

/// Depth L1 after rigid ICP alignment of the back-projected clouds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DepthL1Icp {
    /// Mean |z(T X_est(p)) - D_gt(p)|, metres.
    pub l1_m: Option<f64>,
    /// Pixels that entered the mean.
    pub pixels: usize,
    /// The alignment found.
    pub icp: Option<IcpResult>,
}

/// Aligns the estimated cloud (pixels in `mask` where both depths are valid) to the true cloud
/// with point-to-plane ICP, then compares each aligned point's z with the true depth of the
/// pixel it came from. A depth map off by a constant becomes a translation along the optical
/// axis (exactly so for the z component), which ICP removes.
pub fn depth_l1_icp(
    camera: &CameraModel,
    est: &Map,
    gt: &Map,
    mask: Option<&[bool]>,
    opts: &IcpOptions,
) -> Result<DepthL1Icp, EvalError> {
    same_size("depth", (est.width, est.height), (gt.width, gt.height))?;
    check_mask("depth", mask, gt.len())?;
    let both: Vec<bool> = (0..gt.len())
        .map(|i| mask.is_none_or(|m| m[i]) && depth_valid(gt.data[i]) && depth_valid(est.data[i]))
        .collect();
    let src = depth_to_points(camera, est, Some(&both));
    let dst = depth_to_points(camera, gt, Some(&both));
    if src.len() < 3 || dst.len() < 3 {
        return Ok(DepthL1Icp { l1_m: None, pixels: 0, icp: None });
    }
    let src_pts: Vec<Point3<f64>> = src.iter().map(|p| p.1).collect();
    let dst_pts: Vec<Point3<f64>> = dst.iter().map(|p| p.1).collect();
    let res = icp_point_to_plane(&src_pts, &dst_pts, opts);
    let t = res.gt_from_est();
    let sum: f64 = src.iter().map(|(i, p)| ((t * p).z - gt.data[*i] as f64).abs()).sum();
    Ok(DepthL1Icp { l1_m: Some(sum / src.len() as f64), pixels: src.len(), icp: Some(res) })
}

/// Rescales the valid pixels of a depth map to [0, 1]; invalid pixels become `None`.
pub fn minmax_normalise(depth: &Map) -> Vec<Option<f64>> {
    let (lo, hi) = depth
        .data
        .iter()
        .filter(|d| depth_valid(**d))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &d| (lo.min(d as f64), hi.max(d as f64)));
    let span = hi - lo;
    depth
        .data
        .iter()
        .map(|&d| depth_valid(d).then(|| if span > 0.0 { (d as f64 - lo) / span } else { 0.0 }))
        .collect()
}

/// nMZE: mean over all pixels of |minmax(D_est) - minmax(D_gt)|. A pixel with depth in only
/// one of the maps counts as the largest possible error (1), one with depth in neither as 0,
/// so holes in an estimate cannot improve the score.
pub fn nmze(est: &Map, gt: &Map) -> Result<f64, EvalError> {
    same_size("depth", (est.width, est.height), (gt.width, gt.height))?;
    if gt.is_empty() {
        return Err(EvalError::Invalid("nMZE of an empty depth map".into()));
    }
    let (ne, ng) = (minmax_normalise(est), minmax_normalise(gt));
    let sum: f64 = ne
        .iter()
        .zip(&ng)
        .map(|(a, b)| match (a, b) {
            (Some(a), Some(b)) => (a - b).abs(),
            (None, None) => 0.0,
            _ => 1.0,
        })
        .sum();
    Ok(sum / gt.len() as f64)
}

/// Normal MAE inside a mask.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NormalMae {
    /// Mean angle, degrees.
    pub mae_deg: Option<f64>,
    /// Median angle, degrees.
    pub median_deg: Option<f64>,
    /// Pixels that entered the mean.
    pub pixels: usize,
}

/// Mean angle between estimated and true normals inside `mask`, over pixels where both are
/// non-zero (each is normalised first, so slightly non-unit encodings do not bias it).
pub fn normal_mae(est: &NormalMap, gt: &NormalMap, mask: Option<&[bool]>) -> Result<NormalMae, EvalError> {
    same_size("normal", (est.width, est.height), (gt.width, gt.height))?;
    check_mask("normal", mask, gt.data.len())?;
    let mut angles: Vec<f64> = (0..gt.data.len())
        .filter(|&i| mask.is_none_or(|m| m[i]))
        .filter_map(|i| {
            let a = Vector3::from(est.data[i].map(f64::from));
            let b = Vector3::from(gt.data[i].map(f64::from));
            let (na, nb) = (a.norm(), b.norm());
            if !(na > 1e-6 && nb > 1e-6 && na.is_finite() && nb.is_finite()) {
                return None;
            }
            Some((a.dot(&b) / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees())
        })
        .collect();
    if angles.is_empty() {
        return Ok(NormalMae { mae_deg: None, median_deg: None, pixels: 0 });
    }
    let mae = angles.iter().sum::<f64>() / angles.len() as f64;
    angles.sort_by(f64::total_cmp);
    Ok(NormalMae { mae_deg: Some(mae), median_deg: Some(angles[angles.len() / 2]), pixels: angles.len() })
}

pub use crate::rng::SplitMix64;

/// `n` points uniformly distributed over the surface of `mesh` (area-weighted choice of the
/// triangle, then uniform barycentric coordinates by the square-root method).
pub fn sample_surface(mesh: &Mesh, n: usize, seed: u64) -> Result<Vec<[f64; 3]>, EvalError> {
    let tri = |t: &[u32; 3]| -> Option<[Vector3<f64>; 3]> {
        let g = |k: usize| mesh.positions.get(t[k] as usize).map(|p| Vector3::from(*p));
        Some([g(0)?, g(1)?, g(2)?])
    };
    let mut cumulative = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0;
    for t in &mesh.triangles {
        let [a, b, c] = tri(t).ok_or_else(|| EvalError::Invalid("mesh face index out of range".into()))?;
        total += 0.5 * (b - a).cross(&(c - a)).norm();
        cumulative.push(total);
    }
    if !(total > 0.0 && total.is_finite()) {
        return Err(EvalError::Invalid("mesh has no area to sample".into()));
    }
    let mut rng = SplitMix64::new(seed);
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let r = rng.next_f64() * total;
        let k = cumulative.partition_point(|&c| c <= r).min(cumulative.len() - 1);
        let [a, b, c] = tri(&mesh.triangles[k]).ok_or_else(|| EvalError::Invalid("bad face".into()))?;
        let (r1, r2) = (rng.next_f64().sqrt(), rng.next_f64());
        let p = a * (1.0 - r1) + b * (r1 * (1.0 - r2)) + c * (r1 * r2);
        out.push([p.x, p.y, p.z]);
    }
    Ok(out)
}

/// Distance from each point of `from` to its nearest point in `to`.
pub fn nearest_distances(from: &[[f64; 3]], to: &[[f64; 3]]) -> Vec<f64> {
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(to);
    from.par_iter().map(|p| tree.nearest_one::<SquaredEuclidean>(p).distance.sqrt()).collect()
}

/// Chamfer distance and F-score between two meshes.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MeshMetrics {
    /// Symmetric mean nearest-sample distance, metres.
    pub chamfer_m: f64,
    /// Mean distance from result samples to the truth (accuracy), metres.
    pub accuracy_m: f64,
    /// Mean distance from truth samples to the result (completeness), metres.
    pub completeness_m: f64,
    /// Fraction of result samples within `threshold_m` of the truth.
    pub precision: f64,
    /// Fraction of truth samples within `threshold_m` of the result.
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub fscore: f64,
    /// The F-score distance threshold, metres.
    pub threshold_m: f64,
    /// Samples per mesh.
    pub samples: usize,
}

/// Chamfer distance and F-score at `threshold_m`, from `samples` seeded uniform samples of each
/// mesh (both in the same frame).
pub fn mesh_metrics(
    est: &Mesh,
    gt: &Mesh,
    threshold_m: f64,
    samples: usize,
    seed: u64,
) -> Result<MeshMetrics, EvalError> {
    let a = sample_surface(est, samples, seed)?;
    let b = sample_surface(gt, samples, seed ^ 0x5EED_0F72_4700)?;
    Ok(chamfer_fscore(&a, &b, threshold_m))
}

/// Chamfer distance and F-score between two point sets (see the module doc).
pub fn chamfer_fscore(est: &[[f64; 3]], gt: &[[f64; 3]], threshold_m: f64) -> MeshMetrics {
    let d_ab = nearest_distances(est, gt);
    let d_ba = nearest_distances(gt, est);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let frac = |v: &[f64]| v.iter().filter(|&&d| d < threshold_m).count() as f64 / v.len().max(1) as f64;
    let (acc, comp) = (mean(&d_ab), mean(&d_ba));
    let (p, r) = (frac(&d_ab), frac(&d_ba));
    MeshMetrics {
        chamfer_m: 0.5 * (acc + comp),
        accuracy_m: acc,
        completeness_m: comp,
        precision: p,
        recall: r,
        fscore: if p + r > 0.0 { 2.0 * p * r / (p + r) } else { 0.0 },
        threshold_m,
        samples: est.len().min(gt.len()),
    }
}

/// Shadow-mask agreement for one light.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ShadowAgreement {
    /// Fraction of the counted pixels where both say lit or both say shadow.
    pub agreement: f64,
    /// Pixels counted.
    pub pixels: usize,
}

/// Agreement of two soft shadow masks (1 lit, 0 shadow; thresholded at 0.5), skipping pixels
/// within `edge_px` of a true shadow edge when `edge_px` is given.
pub fn shadow_agreement(est: &Map, gt: &Map, edge_px: Option<u32>) -> Result<ShadowAgreement, EvalError> {
    same_size("shadow mask", (est.width, est.height), (gt.width, gt.height))?;
    let (le, lg) = (est.to_mask(0.5), gt.to_mask(0.5));
    let skip = edge_px.map(|k| near_edge(&lg, gt.width, gt.height, k));
    let (mut same, mut n) = (0usize, 0usize);
    for i in 0..lg.len() {
        if skip.as_ref().is_some_and(|s| s[i]) {
            continue;
        }
        n += 1;
        same += usize::from(le[i] == lg[i]);
    }
    Ok(ShadowAgreement { agreement: if n > 0 { same as f64 / n as f64 } else { 0.0 }, pixels: n })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The published protocol has a depth at every pixel: one the estimate leaves without
    /// depth (0 in `depth.exr`) counts as the worst error, 1 (#17).
    #[test]
    fn nmze_counts_a_missing_pixel_as_one() {
        let gt = Map { width: 4, height: 1, data: vec![1.0, 2.0, 3.0, 4.0] };
        assert_eq!(nmze(&gt, &gt).unwrap(), 0.0);
        let est = Map { width: 4, height: 1, data: vec![1.0, 0.0, 3.0, 4.0] };
        // Pixels 0, 2, 3 normalise to the same values (range 1..4 in both); pixel 1 is missing.
        assert!((nmze(&est, &gt).unwrap() - 0.25).abs() < 1e-12);
    }

    /// A bump (sphere cap) in front of a plane: a surface ICP cannot slide along.
    fn bump_depth(w: u32, h: u32) -> Map {
        let mut m = Map::filled(w, h, 0.0);
        for v in 0..h {
            for u in 0..w {
                let (x, y) = (u as f64 / w as f64 - 0.5, v as f64 / h as f64 - 0.5);
                let r2 = x * x + y * y;
                let d = 1.0 - 0.3 * (0.16 - r2).max(0.0).sqrt() + 0.05 * x;
                m.data[(v * w + u) as usize] = d as f32;
            }
        }
        m
    }

    fn cam(w: u32, h: u32) -> CameraModel {
        CameraModel::pinhole(
            w,
            h,
            1.2 * w as f64,
            1.2 * w as f64,
            (w as f64 - 1.0) / 2.0,
            (h as f64 - 1.0) / 2.0,
        )
    }

    #[test]
    fn depth_offset_plain_and_icp() {
        let (w, h) = (64, 48);
        let gt = bump_depth(w, h);
        let offset = 0.02f32;
        let est = Map { data: gt.data.iter().map(|d| d + offset).collect(), ..gt.clone() };
        let mask: Vec<bool> = (0..gt.len()).map(|i| i % 7 != 0).collect();
        let plain = depth_l1(&est, &gt, Some(&mask)).unwrap();
        // f32 depths near 1 carry ~6e-8 of round-off.
        assert!((plain.l1_m.unwrap() - offset as f64).abs() < 1e-6, "{plain:?}");
        assert_eq!(plain.missing_fraction, 0.0);
        let icp = depth_l1_icp(&cam(w, h), &est, &gt, Some(&mask), &IcpOptions::default()).unwrap();
        // A depth offset scales the cloud laterally by (d + c) / d (2 % here), which no rigid
        // motion undoes exactly; measured residual 8.7e-4 m, 4.4 % of the offset.
        assert!(icp.l1_m.unwrap() < 0.08 * offset as f64, "{icp:?}");
        let t = icp.icp.unwrap().translation_m;
        assert!((t[2] + offset as f64).abs() < 2e-3, "{t:?}");
    }

    #[test]
    fn depth_missing_pixels_are_counted_not_averaged() {
        let gt = Map::filled(4, 1, 2.0);
        let est = Map { width: 4, height: 1, data: vec![2.5, 0.0, f32::NAN, 2.0] };
        let r = depth_l1(&est, &gt, None).unwrap();
        assert_eq!(r.pixels, 2);
        assert!((r.l1_m.unwrap() - 0.25).abs() < 1e-12);
        assert!((r.missing_fraction - 0.5).abs() < 1e-12);
    }

    #[test]
    fn nmze_known_values() {
        let gt = Map { width: 4, height: 1, data: vec![1.0, 2.0, 3.0, 0.0] };
        // Scaled and shifted: same min-max normalisation, so only the hole differs.
        let est = Map { width: 4, height: 1, data: vec![10.0, 30.0, 50.0, 0.0] };
        assert!(nmze(&est, &gt).unwrap().abs() < 1e-12);
        let est2 = Map { width: 4, height: 1, data: vec![1.0, 3.0, 3.0, 5.0] };
        // normalised: est2 [0, 0.5, 0.5, 1] vs gt [0, 0.5, 1, hole] -> errors 0, 0, 0.5, 1.
        assert!((nmze(&est2, &gt).unwrap() - 1.5 / 4.0).abs() < 1e-12);
    }

    #[test]
    fn normals_rotated_by_known_angle() {
        let (w, h) = (16u32, 16u32);
        let angle = 12.5f64.to_radians();
        let mut gt = NormalMap { width: w, height: h, data: vec![[0.0; 3]; 256] };
        let mut est = gt.clone();
        let rot = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), angle);
        for i in 0..256 {
            // Normals in the y-z plane, so a rotation about x turns each by exactly `angle`.
            let a = i as f64 / 256.0 * std::f64::consts::PI;
            let n = Vector3::new(0.0, a.cos(), -a.sin());
            let r = rot * n;
            gt.data[i] = [n.x as f32, n.y as f32, n.z as f32];
            est.data[i] = [r.x as f32, r.y as f32, r.z as f32];
        }
        let mask: Vec<bool> = (0..256).map(|i| i < 200).collect();
        est.data[250] = [0.0; 3];
        let r = normal_mae(&est, &gt, Some(&mask)).unwrap();
        assert_eq!(r.pixels, 200);
        // f32 normals: acos near 12 degrees is accurate to ~1e-5 degrees.
        assert!((r.mae_deg.unwrap() - 12.5).abs() < 1e-4, "{r:?}");
        assert!((r.median_deg.unwrap() - 12.5).abs() < 1e-4);
    }

    fn unit_cube() -> Mesh {
        let p = |x: f64, y: f64, z: f64| [x, y, z];
        Mesh {
            positions: vec![
                p(0., 0., 0.),
                p(1., 0., 0.),
                p(1., 1., 0.),
                p(0., 1., 0.),
                p(0., 0., 1.),
                p(1., 0., 1.),
                p(1., 1., 1.),
                p(0., 1., 1.),
            ],
            normals: vec![],
            triangles: vec![
                [0, 2, 1],
                [0, 3, 2],
                [4, 5, 6],
                [4, 6, 7],
                [0, 1, 5],
                [0, 5, 4],
                [1, 2, 6],
                [1, 6, 5],
                [2, 3, 7],
                [2, 7, 6],
                [3, 0, 4],
                [3, 4, 7],
            ],
        }
    }

    #[test]
    fn sampling_is_uniform_and_seeded() {
        let m = unit_cube();
        let s = sample_surface(&m, 60_000, 7).unwrap();
        assert_eq!(s, sample_surface(&m, 60_000, 7).unwrap());
        // Every sample lies on the surface; each of the 6 faces gets 1/6 of them.
        let mut faces = [0usize; 6];
        for p in &s {
            let k = (0..3).find(|&a| p[a] < 1e-9 || p[a] > 1.0 - 1e-9).expect("on a face");
            faces[2 * k + usize::from(p[k] > 0.5)] += 1;
        }
        for f in faces {
            // Binomial sd of a face count: sqrt(60000 * 1/6 * 5/6) = 91; allow 5 sd.
            assert!((f as f64 - 10_000.0).abs() < 460.0, "{faces:?}");
        }
    }

    #[test]
    fn chamfer_of_shifted_cube() {
        let gt = unit_cube();
        let same = mesh_metrics(&gt, &gt, 0.01, 20_000, 1).unwrap();
        // Two independent 20k sample sets of a 6 m^2 surface: mean spacing ~ sqrt(6/20000)
        // = 0.017, nearest-sample distances average ~0.5 of that; measured 0.0086.
        assert!(same.chamfer_m < 0.012, "{same:?}");
        let shift = 0.1;
        let mut moved = gt.clone();
        moved.positions.iter_mut().for_each(|p| p[2] += shift);
        let r = mesh_metrics(&moved, &gt, 0.05, 20_000, 1).unwrap();
        // A z shift by 0.1: the top and bottom faces (1/3 of the area) are 0.1 away, the side
        // faces mostly overlap (distance ~ sample spacing). Chamfer ~ 0.1/3 + spacing term;
        // measured 0.039.
        assert!(r.chamfer_m > 0.033 && r.chamfer_m < 0.045, "{r:?}");
        // Within 5 cm (3 sample spacings): the overlapping 90 % of the side faces plus a 5 %
        // band past their ends (2/3 * 0.95), plus the 5 cm rim of the shifted bottom face that
        // is near the true side faces ((1 - 0.9^2) / 6): 0.665 of the samples each way.
        assert!((r.precision - 0.665).abs() < 0.02 && (r.recall - 0.665).abs() < 0.02, "{r:?}");
        assert!((r.fscore - 0.665).abs() < 0.02);
        let same = mesh_metrics(&gt, &gt, 0.05, 20_000, 1).unwrap();
        assert!(same.fscore > 0.999, "{same:?}");
    }

    #[test]
    fn chamfer_exact_on_point_sets() {
        let a = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        let b = vec![[0.0, 0.0, 0.5]];
        let r = chamfer_fscore(&a, &b, 0.6);
        // a->b: 0.5, sqrt(1.25); b->a: 0.5.
        let acc = (0.5 + 1.25f64.sqrt()) / 2.0;
        assert!((r.accuracy_m - acc).abs() < 1e-12 && (r.completeness_m - 0.5).abs() < 1e-12);
        assert!((r.chamfer_m - 0.5 * (acc + 0.5)).abs() < 1e-12);
        assert!((r.precision - 0.5).abs() < 1e-12 && (r.recall - 1.0).abs() < 1e-12);
        assert!((r.fscore - 2.0 * 0.5 / 1.5).abs() < 1e-12);
    }

    #[test]
    fn shadow_agreement_and_edge_exclusion() {
        let (w, h) = (10u32, 10u32);
        // Truth: left half shadow. Estimate: the edge one column to the right.
        let gt =
            Map { width: w, height: h, data: (0..100).map(|i| if i % 10 < 5 { 0.0 } else { 1.0 }).collect() };
        let est =
            Map { width: w, height: h, data: (0..100).map(|i| if i % 10 < 6 { 0.0 } else { 1.0 }).collect() };
        let all = shadow_agreement(&est, &gt, None).unwrap();
        assert_eq!(all.pixels, 100);
        assert!((all.agreement - 0.9).abs() < 1e-12);
        // Edge pixels are columns 4 and 5; k = 1 widens to columns 3..=6.
        let ex = shadow_agreement(&est, &gt, Some(1)).unwrap();
        assert_eq!(ex.pixels, 60);
        assert!((ex.agreement - 1.0).abs() < 1e-12);
        assert_eq!(near_edge(&gt.to_mask(0.5), w, h, 0).iter().filter(|&&e| e).count(), 20);
    }
}
