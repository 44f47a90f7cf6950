//! Rigid point-to-plane ICP (Chen & Medioni), used to align an estimated depth cloud to the
//! truth before comparing depths, as ShadowNeuS's evaluation does.
//!
//! Each iteration pairs every (sub-sampled) source point s_i with its nearest target point d_i
//! (kiddo k-d tree), whose normal n_i comes from a PCA of its 10 nearest target neighbours, and
//! solves the linearised point-to-plane problem for a small rotation w and translation t:
//!
//! ```text
//! min sum_i ((s_i - d_i) . n_i + w . (s_i x n_i) + t . n_i)^2     (R ~ I + [w]x)
//! ```
//!
//! a 6 x 6 linear least-squares system; the step is applied as the exact rotation exp([w]x).
//!
//! Point-to-plane rather than point-to-point: both clouds are samples of one surface on pixel
//! grids that do not coincide, and point-to-point ICP locks onto the target's sample positions
//! (a fixed point at an error of about the sample spacing), while point-to-plane lets the
//! points slide along the surface. [`kabsch`] (the closed-form point-to-point step) is kept
//! for the first iteration, when the pairs can be far from their planes.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, SymmetricEigen, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rayon::prelude::*;
use serde::Serialize;

/// ICP settings.
#[derive(Clone, Debug, PartialEq)]
pub struct IcpOptions {
    /// At most this many iterations.
    pub max_iters: usize,
    /// Stop when an iteration moves the cloud by less than this (translation in metres plus
    /// rotation in radians times the cloud's radius).
    pub step_tol_m: f64,
    /// Use at most this many source points (an even stride through them) to estimate the
    /// motion; the motion is then applied to all.
    pub max_points: usize,
}

impl Default for IcpOptions {
    fn default() -> Self {
        IcpOptions { max_iters: 200, step_tol_m: 1e-9, max_points: 20_000 }
    }
}

/// The alignment found by ICP.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IcpResult {
    /// Rotation taking estimate points to truth points, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Translation, metres.
    pub translation_m: [f64; 3],
    /// Rotation angle, degrees.
    pub rotation_deg: f64,
    /// RMS nearest-neighbour distance after alignment, metres.
    pub rms_m: f64,
    /// Iterations run.
    pub iterations: usize,
}

impl IcpResult {
    /// The motion as a pose: `X_gt = gt_from_est * X_est`.
    pub fn gt_from_est(&self) -> Isometry3<f64> {
        crate::geom::pose_from_rt(&self.rotation, &self.translation_m)
    }
}

/// The rigid motion minimising `sum |R s_i + t - d_i|^2` (Kabsch).
pub fn kabsch(src: &[Point3<f64>], dst: &[Point3<f64>]) -> Isometry3<f64> {
    let n = src.len().min(dst.len()).max(1) as f64;
    let sm = src.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let dm = dst.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let h = src
        .iter()
        .zip(dst)
        .fold(Matrix3::zeros(), |a, (s, d)| a + (s.coords - sm) * (d.coords - dm).transpose());
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Isometry3::translation(dm.x - sm.x, dm.y - sm.y, dm.z - sm.z);
    };
    let v = vt.transpose();
    let sign = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, sign)) * u.transpose();
    let rot = UnitQuaternion::from_matrix(&r);
    let t = dm - rot * sm;
    Isometry3::from_parts(Translation3::from(t), rot)
}

/// Unit normals of a cloud from the PCA of each point's `k` nearest neighbours (the
/// eigenvector of the smallest eigenvalue of their covariance). Sign is arbitrary: the
/// point-to-plane residual does not depend on it.
pub fn pca_normals(points: &[[f64; 3]], tree: &ImmutableKdTree<f64, 3>, k: usize) -> Vec<Vector3<f64>> {
    points
        .par_iter()
        .map(|p| {
            let nn = tree.nearest_n::<SquaredEuclidean>(
                p,
                std::num::NonZero::new(k.max(3)).unwrap_or(std::num::NonZero::<usize>::MIN),
            );
            let pts: Vec<Vector3<f64>> = nn.iter().map(|n| Vector3::from(points[n.item as usize])).collect();
            let m = pts.iter().fold(Vector3::zeros(), |a, q| a + q) / pts.len().max(1) as f64;
            let cov = pts.iter().fold(Matrix3::zeros(), |a, q| a + (q - m) * (q - m).transpose());
            let eig = SymmetricEigen::new(cov);
            let i = eig.eigenvalues.imin();
            let n = eig.eigenvectors.column(i).into_owned();
            if n.norm() > 0.0 {
                n.normalize()
            } else {
                Vector3::z()
            }
        })
        .collect()
}

/// One linearised point-to-plane step for the pairs `(s_i, d_i, n_i)`; `None` when the system
/// is singular (e.g. a plane, along which the problem does not fix the motion).
fn point_to_plane_step(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    normals: &[Vector3<f64>],
) -> Option<Isometry3<f64>> {
    let (a, b) = src.iter().zip(dst).zip(normals).fold(
        (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros()),
        |(a, b), ((s, d), n)| {
            let c = s.coords.cross(n);
            let j = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
            let r = (s - d).dot(n);
            (a + j * j.transpose(), b - j * r)
        },
    );
    let x = a.cholesky()?.solve(&b);
    let w = Vector3::new(x[0], x[1], x[2]);
    let rot = UnitQuaternion::from_scaled_axis(w);
    Some(Isometry3::from_parts(Translation3::new(x[3], x[4], x[5]), rot))
}

/// Aligns `src` to `dst`; returns the motion `dst_from_src`.
pub fn icp_point_to_plane(src: &[Point3<f64>], dst: &[Point3<f64>], opts: &IcpOptions) -> IcpResult {
    let dst_arr: Vec<[f64; 3]> = dst.iter().map(|p| [p.x, p.y, p.z]).collect();
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&dst_arr);
    let normals = pca_normals(&dst_arr, &tree, 10);
    let stride = src.len().div_ceil(opts.max_points.max(1)).max(1);
    let sub: Vec<Point3<f64>> = src.iter().step_by(stride).copied().collect();
    let mut pose = Isometry3::identity();
    let mut rms = f64::INFINITY;
    let n = sub.len().max(1) as f64;
    let mean = sub.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let radius = sub.iter().map(|p| (p.coords - mean).norm()).fold(0.0, f64::max);
    let mut iterations = 0;
    for it in 0..opts.max_iters {
        let moved: Vec<Point3<f64>> = sub.par_iter().map(|p| pose * p).collect();
        let nn: Vec<(usize, f64)> = moved
            .par_iter()
            .map(|p| {
                let r = tree.nearest_one::<SquaredEuclidean>(&[p.x, p.y, p.z]);
                (r.item as usize, r.distance)
            })
            .collect();
        rms = (nn.iter().map(|x| x.1).sum::<f64>() / nn.len().max(1) as f64).sqrt();
        iterations = it + 1;
        let targets: Vec<Point3<f64>> = nn.iter().map(|&(i, _)| dst[i]).collect();
        let step = if it == 0 {
            kabsch(&moved, &targets)
        } else {
            let tn: Vec<Vector3<f64>> = nn.iter().map(|&(i, _)| normals[i]).collect();
            match point_to_plane_step(&moved, &targets, &tn) {
                Some(s) => s,
                None => kabsch(&moved, &targets),
            }
        };
        pose = step * pose;
        if step.translation.vector.norm() + step.rotation.angle() * radius < opts.step_tol_m {
            break;
        }
    }
    let (rotation, translation_m) = crate::geom::pose_to_rt(&pose);
    IcpResult {
        rotation,
        translation_m,
        rotation_deg: pose.rotation.angle().to_degrees(),
        rms_m: rms,
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_known_motion() {
        // A saddle patch: no direction along which it can slide onto itself.
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let (x, y) = (i as f64 / 40.0 - 0.5, j as f64 / 40.0 - 0.5);
                pts.push(Point3::new(x, y, 1.0 + 0.4 * x * y + 0.2 * x * x));
            }
        }
        let truth = Isometry3::from_parts(
            Translation3::new(0.01, -0.02, 0.015),
            UnitQuaternion::from_euler_angles(0.02, -0.015, 0.03),
        );
        let moved: Vec<Point3<f64>> = pts.iter().map(|p| truth.inverse() * p).collect();
        let r = icp_point_to_plane(&moved, &pts, &IcpOptions::default());
        let err = r.gt_from_est() * truth.inverse();
        // Grid spacing 0.025; a 0.03 rad start converges to the exact motion (measured < 1e-6).
        assert!(err.translation.vector.norm() < 1e-4 && err.rotation.angle() < 1e-4, "{r:?}");
        assert!(r.rms_m < 1e-4);
    }
}
