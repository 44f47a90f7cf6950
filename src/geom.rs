//! Geometry shared by every stage: the OpenCV camera model, rigid transforms, rays.
//!
//! Conventions (see `docs/conventions.md`): camera frame is OpenCV's (x right, y down, z
//! forward); the centre of the top-left pixel is (0, 0); a transform named `a_from_b` maps
//! points of frame `b` into frame `a`: `X_a = a_from_b * X_b`. Lengths are metres.
//!
//! The lens model is OpenCV's five-term model (`k1 k2 p1 p2 k3`):
//!
//! ```text
//! r2 = x^2 + y^2
//! radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
//! xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
//! yd = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
//! u = fx xd + cx,  v = fy yd + cy
//! ```

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// A rigid transform; the name of a variable says which frames it maps (`cam_from_board`).
pub type Pose = Isometry3<f64>;

/// Builds a pose from a row-major rotation matrix and a translation (`X_a = R X_b + t`).
///
/// The rotation is re-orthonormalised, since values read from text files carry round-off.
pub fn pose_from_rt(r: &[[f64; 3]; 3], t: &[f64; 3]) -> Pose {
    let m = Matrix3::new(r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2]);
    // Nearest rotation (polar decomposition through the SVD): R = U V^T with det fixed to +1.
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.unwrap_or_else(Matrix3::identity), svd.v_t.unwrap_or_else(Matrix3::identity));
    let mut r_orth = u * vt;
    if r_orth.determinant() < 0.0 {
        let mut u2 = u;
        u2.column_mut(2).neg_mut();
        r_orth = u2 * vt;
    }
    let rot = Rotation3::from_matrix_unchecked(r_orth);
    Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_rotation_matrix(&rot))
}

/// The rotation (row-major) and translation of a pose, for writing JSON.
pub fn pose_to_rt(pose: &Pose) -> ([[f64; 3]; 3], [f64; 3]) {
    let m = pose.rotation.to_rotation_matrix().into_inner();
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = m[(i, j)];
        }
    }
    let t = pose.translation.vector;
    (r, [t.x, t.y, t.z])
}

/// A pinhole camera with OpenCV's five-term distortion (`model = "opencv5"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (top-left pixel centre at 0).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// `k1 k2 p1 p2 k3`, OpenCV order.
    pub dist: [f64; 5],
}

/// Undistortion stops when the distorted point moves less than this (normalised units);
/// 1e-12 normalised is far below 1e-6 px for any practical focal length.
const UNDISTORT_TOL: f64 = 1e-12;
const UNDISTORT_MAX_ITERS: usize = 50;

impl CameraModel {
    /// A camera without lens distortion.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self { width, height, fx, fy, cx, cy, dist: [0.0; 5] }
    }

    /// The 3x3 intrinsic matrix K.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// True when every distortion coefficient is zero.
    pub fn is_pinhole(&self) -> bool {
        self.dist.iter().all(|&d| d == 0.0)
    }

    /// Applies the lens distortion to an ideal normalised image point (x/z, y/z).
    pub fn distort_normalized(&self, p: Vector2<f64>) -> Vector2<f64> {
        let [k1, k2, p1, p2, k3] = self.dist;
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        Vector2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Jacobian of [`Self::distort_normalized`] with respect to the ideal point.
    fn d_distorted_d_ideal(&self, p: Vector2<f64>) -> nalgebra::Matrix2<f64> {
        let [k1, k2, p1, p2, k3] = self.dist;
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let d_radial_d_r2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        let dxx = radial + 2.0 * x * x * d_radial_d_r2 + 2.0 * p1 * y + 6.0 * p2 * x;
        let dxy = 2.0 * x * y * d_radial_d_r2 + 2.0 * p1 * x + 2.0 * p2 * y;
        let dyx = 2.0 * x * y * d_radial_d_r2 + 2.0 * p1 * x + 2.0 * p2 * y;
        let dyy = radial + 2.0 * y * y * d_radial_d_r2 + 6.0 * p1 * y + 2.0 * p2 * x;
        nalgebra::Matrix2::new(dxx, dxy, dyx, dyy)
    }

    /// Inverts the distortion by Newton's method; `None` where it does not converge (far
    /// outside the region where the polynomial is monotonic).
    pub fn undistort_normalized(&self, pd: Vector2<f64>) -> Option<Vector2<f64>> {
        if self.is_pinhole() {
            return Some(pd);
        }
        let mut p = pd;
        for _ in 0..UNDISTORT_MAX_ITERS {
            let r = self.distort_normalized(p) - pd;
            if r.norm() < UNDISTORT_TOL {
                return Some(p);
            }
            let j = self.d_distorted_d_ideal(p);
            let step = j.try_inverse()? * r;
            p -= step;
            if !p.x.is_finite() || !p.y.is_finite() {
                return None;
            }
        }
        let r = self.distort_normalized(p) - pd;
        (r.norm() < 1e-9).then_some(p)
    }

    /// Projects a camera-frame point to pixels; `None` behind or on the camera plane.
    pub fn project(&self, p_cam: &Point3<f64>) -> Option<Vector2<f64>> {
        if p_cam.z <= 0.0 {
            return None;
        }
        let d = self.distort_normalized(Vector2::new(p_cam.x / p_cam.z, p_cam.y / p_cam.z));
        Some(Vector2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy))
    }

    /// The normalised ideal point (x/z, y/z) seen at pixel (u, v).
    pub fn pixel_to_normalized(&self, u: f64, v: f64) -> Option<Vector2<f64>> {
        let pd = Vector2::new((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        self.undistort_normalized(pd)
    }

    /// The unit ray direction (camera frame) through pixel (u, v).
    pub fn pixel_ray(&self, u: f64, v: f64) -> Option<Vector3<f64>> {
        let n = self.pixel_to_normalized(u, v)?;
        Some(Vector3::new(n.x, n.y, 1.0).normalize())
    }
}

/// A ray `origin + t dir`, `dir` unit length.
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    /// Start point.
    pub origin: Vector3<f64>,
    /// Unit direction.
    pub dir: Vector3<f64>,
}

/// Parameter `t` where `origin + t dir` meets the plane `n . X + d = 0`; `None` when parallel.
pub fn ray_plane(ray: &Ray, n: &Vector3<f64>, d: f64) -> Option<f64> {
    let denom = n.dot(&ray.dir);
    if denom.abs() < 1e-15 {
        return None;
    }
    Some(-(n.dot(&ray.origin) + d) / denom)
}

/// Entry and exit parameters of a ray through a sphere; `None` when it misses.
pub fn ray_sphere(ray: &Ray, center: &Vector3<f64>, radius: f64) -> Option<(f64, f64)> {
    let oc = ray.origin - center;
    let b = oc.dot(&ray.dir);
    let c = oc.norm_squared() - radius * radius;
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    Some((-b - s, -b + s))
}

/// Entry and exit parameters of the line `origin + t dir` through the axis-aligned box
/// `[lo, hi]` (slab method, unclamped: `t0` may be negative); `None` when it misses.
pub fn ray_box(o: [f64; 3], d: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for a in 0..3 {
        if d[a].abs() < 1e-300 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return None;
            }
            continue;
        }
        let (ta, tb) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
        t0 = t0.max(ta.min(tb));
        t1 = t1.min(ta.max(tb));
    }
    (t0 <= t1).then_some((t0, t1))
}

/// Natural order of file names: digit runs compare by value (`2.png` before `10.png`).
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    use std::cmp::Ordering;
    let (mut ai, mut bi) = (a.chars().peekable(), b.chars().peekable());
    loop {
        match (ai.peek().copied(), bi.peek().copied()) {
            (None, None) => return a.cmp(b),
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(x), Some(y)) if x.is_ascii_digit() && y.is_ascii_digit() => {
                let mut na = String::new();
                while let Some(c) = ai.peek().copied().filter(char::is_ascii_digit) {
                    na.push(c);
                    ai.next();
                }
                let mut nb = String::new();
                while let Some(c) = bi.peek().copied().filter(char::is_ascii_digit) {
                    nb.push(c);
                    bi.next();
                }
                let ta = na.trim_start_matches('0');
                let tb = nb.trim_start_matches('0');
                let ord = ta.len().cmp(&tb.len()).then_with(|| ta.cmp(tb));
                if ord != Ordering::Equal {
                    return ord;
                }
            }
            (Some(x), Some(y)) => {
                if x != y {
                    return x.cmp(&y);
                }
                ai.next();
                bi.next();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> CameraModel {
        CameraModel {
            width: 640,
            height: 480,
            fx: 530.0,
            fy: 531.0,
            cx: 320.5,
            cy: 239.0,
            dist: [-0.28, 0.09, 0.001, -0.0005, 0.02],
        }
    }

    #[test]
    fn distortion_round_trip() {
        let c = cam();
        for v in (0..480).step_by(40) {
            for u in (0..640).step_by(40) {
                let ray = c.pixel_ray(u as f64, v as f64).expect("undistort converges");
                let p = c.project(&Point3::from(ray)).unwrap();
                assert!((p.x - u as f64).abs() < 1e-6 && (p.y - v as f64).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn natural_sort() {
        let mut v = vec!["10.png", "2.png", "1.png", "a10", "a9", "003.png"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(v, ["1.png", "2.png", "003.png", "10.png", "a9", "a10"]);
    }

    #[test]
    fn pose_rt_round_trip() {
        let r = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        let p = pose_from_rt(&r, &[1.0, 2.0, 3.0]);
        let (r2, t2) = pose_to_rt(&p);
        for i in 0..3 {
            for j in 0..3 {
                assert!((r[i][j] - r2[i][j]).abs() < 1e-12);
            }
        }
        assert_eq!(t2, [1.0, 2.0, 3.0]);
    }
}
