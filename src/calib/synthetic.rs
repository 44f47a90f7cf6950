//! Synthetic board views with known truth, for tests and benchmarks: the corners of a board
//! projected through a known camera at random poses, plus Gaussian pixel noise.
//!
//! Poses: the board faces the camera (`R0 = diag(1, -1, -1)`, board z toward the camera), is
//! tilted by `tilt` about a random axis in the board plane and rolled about its normal, and
//! its centre is placed at a distance where it spans about half the image width, shifted
//! sideways at random. Views where a corner falls outside the image are drawn again.

use nalgebra::{Matrix3, Point3, Rotation3, Unit, Vector2, Vector3};

use crate::capture::config::BoardSpec;
use crate::geom::{CameraModel, Pose};

use super::intrinsics::{board_points, ViewCorners};

/// A small deterministic generator (xorshift64*), so fixtures need no `rand` dependency.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// Seeded generator (seed 0 is replaced by a constant).
    pub fn new(seed: u64) -> Self {
        Self(if seed == 0 { 0x9E37_79B9_7F4A_7C15 } else { seed })
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// `n_views` views of `board` through `cam`, tilts uniform in `tilt_deg`, noise `noise_px`
/// (standard deviation per coordinate). Returns the views and their true poses.
pub fn synthetic_views(
    cam: &CameraModel,
    board: &BoardSpec,
    n_views: usize,
    tilt_deg: (f64, f64),
    noise_px: f64,
    seed: u64,
) -> (Vec<ViewCorners>, Vec<Pose>) {
    let mut rng = Rng::new(seed);
    let pts = board_points(board);
    let (n0, n1) = (board.inner_corners[0] as f64, board.inner_corners[1] as f64);
    let centre = Vector3::new((n0 - 1.0) * board.square / 2.0, (n1 - 1.0) * board.square / 2.0, 0.0);
    let board_w = (n0 + 1.0) * board.square;
    let r0 = Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0));
    let mut views = Vec::with_capacity(n_views);
    let mut poses = Vec::with_capacity(n_views);
    let mut attempts = 0;
    while views.len() < n_views && attempts < 100 * n_views {
        attempts += 1;
        let tilt = (tilt_deg.0 + rng.uniform() * (tilt_deg.1 - tilt_deg.0)).to_radians();
        let phi = rng.uniform() * 2.0 * std::f64::consts::PI;
        let roll = (rng.uniform() - 0.5) * 2.0 * std::f64::consts::PI;
        let axis = Unit::new_normalize(Vector3::new(phi.cos(), phi.sin(), 0.0));
        let rot = r0
            * Rotation3::from_axis_angle(&axis, tilt)
            * Rotation3::from_axis_angle(&Vector3::z_axis(), roll);
        let dist = cam.fx * board_w / ((0.45 + 0.25 * rng.uniform()) * cam.width as f64);
        let off = Vector3::new((rng.uniform() - 0.5) * 0.5 * dist, (rng.uniform() - 0.5) * 0.4 * dist, dist);
        let t = off - rot * centre;
        let pose = Pose::from_parts(t.into(), rot.into());
        let mut px = Vec::with_capacity(pts.len());
        let mut inside = true;
        for p in &pts {
            match cam.project(&(pose * Point3::from(*p))) {
                Some(q)
                    if q.x > 2.0
                        && q.y > 2.0
                        && q.x < cam.width as f64 - 3.0
                        && q.y < cam.height as f64 - 3.0 =>
                {
                    px.push(q + Vector2::new(rng.normal(), rng.normal()) * noise_px)
                }
                _ => inside = false,
            }
        }
        if inside {
            views.push(ViewCorners {
                file: format!("synthetic{:02}", views.len()),
                board_pts: pts.clone(),
                pixels: px,
            });
            poses.push(pose);
        }
    }
    (views, poses)
}
