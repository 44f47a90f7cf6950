//! A known non-planar ground (`[ground] kind = "mesh"` or `"depth"`, `docs/capture-format.md`).
//!
//! **One representation for both inputs**: the ground as the fixed camera sees it, per pixel
//! of the full-resolution view: its camera z-depth `depth_m` (the convention of `depth.exr`,
//! metres, 0 where no ground is seen) and its camera-frame unit normal `normal_cam`, turned
//! toward the camera. A depth map is this already; a mesh (board frame, metres) is ray cast
//! through every pixel centre with the calibrated camera and pose. Why this one: every
//! question the pipeline asks of the ground is a question along a line of sight of the fixed
//! camera or reduces to one:
//! - the ground point of a camera ray is a lookup (bilinear in depth) at the ray's pixel;
//! - a point is under the ground when it lies behind the ground seen along its own camera ray
//!   ([`GroundSurface::behind_m`]), which is what the hull needs;
//! - the ground shadow of a point from a light (carving) is the first point of the light ray,
//!   past the point, that lies behind the ground: a march over the short stretch of the ray
//!   between the heights `z_range_world` of the ground ([`GroundSurface::first_behind`]);
//! - the masks' expected ground irradiance needs the normal at a pixel;
//! - the light calibration needs the ground's height under a board point (a pin shadow's
//!   samples and tip), a fixed point along the camera ray through it
//!   ([`GroundSurface::height_at`]).
//!
//! What the camera does not see of the ground (under the object, in the depth map of an empty
//! scene nothing is hidden) is never asked. The map carries its own camera, so a downsampled
//! view of the images (the coarse recon levels) asks it in the full view's pixels.

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use thiserror::Error;

use crate::capture::config::GroundKind;

use crate::geom::{CameraModel, Pose};
use crate::mesh::Mesh;

/// Steps of [`GroundSurface::height_at`] before it gives up.
const HEIGHT_MAX_STEPS: usize = 32;
/// Change of the height between two steps of [`GroundSurface::height_at`] at which it has
/// settled, metres (a thousandth of a pixel's footprint at 12 MP on a tabletop).
pub const HEIGHT_TOL_M: f64 = 1e-7;

/// What is wrong with a ground file.
#[derive(Debug, Error)]
pub enum GroundError {
    /// The mesh cannot be read.
    #[error("[ground] file: cannot read the ground mesh")]
    Mesh(#[source] crate::mesh::MeshError),
    /// The depth map cannot be read.
    #[error("[ground] file: cannot read the ground depth map")]
    Depth(#[source] crate::capture::CaptureError),
    /// The file is readable but not usable.
    #[error("{}: {msg}", path.display())]
    Invalid {
        /// The ground file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
}

/// Where a [`GroundSurface`] was read from: what rebuilds it (`rig.json` holds this, not the
/// map).
#[derive(Clone, Debug, PartialEq)]
pub struct SurfaceSource {
    /// `mesh` or `depth`.
    pub kind: GroundKind,
    /// The file, relative to `capture` (`[ground] file`).
    pub file: PathBuf,
    /// The capture folder, absolute where the working directory is known.
    pub capture: PathBuf,
}

impl SurfaceSource {
    /// The ground file.
    pub fn path(&self) -> PathBuf {
        self.capture.join(&self.file)
    }
}

/// The known ground, per pixel of the fixed view (module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct GroundSurface {
    /// The file it was read from.
    pub source: SurfaceSource,
    /// The full-resolution camera the map is in.
    pub camera: CameraModel,
    /// Camera z-depth of the ground per pixel (row-major), metres; 0 where none is seen.
    pub depth_m: Vec<f32>,
    /// Camera-frame unit normal per pixel, toward the camera; zero where no ground is seen.
    pub normal_cam: Vec<[f32; 3]>,
    /// Lowest and highest ground point seen, world (board) frame z, metres.
    pub z_range_world: [f64; 2],
}

impl GroundSurface {
    /// Rasterises a board-frame mesh (metres) through every pixel centre of `camera` placed at
    /// `cam_from_board`. `source` names the file in errors.
    pub fn from_mesh(
        mesh: &Mesh,
        camera: &CameraModel,
        cam_from_board: &Pose,
        source: SurfaceSource,
    ) -> Result<Self, GroundError> {
        use crate::bvh::{Bvh, Triangle};
        let path = &source.path();
        let bad = |msg: String| GroundError::Invalid { path: path.to_path_buf(), msg };
        if mesh.triangles.is_empty() {
            return Err(bad("the ground mesh has no triangles".into()));
        }
        if mesh.positions.iter().flatten().any(|v| !v.is_finite()) {
            return Err(bad("the ground mesh has a vertex that is not finite".into()));
        }
        let cam_pts: Vec<Vector3<f64>> =
            mesh.positions.iter().map(|p| (cam_from_board * Point3::from(*p)).coords).collect();
        let tris: Vec<Triangle> = mesh
            .triangles
            .iter()
            .filter_map(|t| {
                let [a, b, c] = t.map(|i| cam_pts.get(i as usize).copied());
                Triangle::new(a?, b?, c?, 1.0, 0)
            })
            .collect();
        let bvh = Bvh::new(tris);
        let (w, h) = (camera.width as usize, camera.height as usize);
        let px: Vec<(f32, [f32; 3])> = (0..w * h)
            .into_par_iter()
            .map(|p| {
                let Some(d) = camera.pixel_ray((p % w) as f64, (p / w) as f64) else {
                    return (0.0, [0.0; 3]);
                };
                match bvh.closest(&Vector3::zeros(), &d, 0.0, f64::INFINITY) {
                    Some((t, tri)) => {
                        let n = if tri.normal.dot(&d) > 0.0 { -tri.normal } else { tri.normal };
                        ((t * d.z) as f32, [n.x as f32, n.y as f32, n.z as f32])
                    }
                    None => (0.0, [0.0; 3]),
                }
            })
            .collect();
        let (depth_m, normal_cam): (Vec<f32>, Vec<[f32; 3]>) = px.into_iter().unzip();
        if depth_m.iter().all(|&z| z <= 0.0) {
            let behind = cam_pts.iter().all(|p| p.z <= 0.0);
            return Err(bad(format!(
                "the ground mesh is not in front of the camera: no pixel of the {w}x{h} view sees it{} \
                 (it must be in the board frame, metres)",
                if behind { ", every vertex is behind the camera" } else { "" }
            )));
        }
        Self::finish(camera, cam_from_board, depth_m, normal_cam, source)
    }

    /// A camera z-depth map of the empty scene (`depth.exr` convention: metres, 0 where no
    /// ground is seen), `width x height` of `camera`. Normals come from the back-projected
    /// neighbours (central differences, one-sided at holes and borders). `source` names the
    /// file in errors.
    pub fn from_depth(
        depth_m: Vec<f32>,
        (width, height): (u32, u32),
        camera: &CameraModel,
        cam_from_board: &Pose,
        source: SurfaceSource,
    ) -> Result<Self, GroundError> {
        let path = &source.path();
        let bad = |msg: String| GroundError::Invalid { path: path.to_path_buf(), msg };
        if (width, height) != (camera.width, camera.height) {
            return Err(bad(format!(
                "the ground depth map is {width}x{height} but the fixed view is {}x{}",
                camera.width, camera.height
            )));
        }
        let (w, h) = (width as usize, height as usize);
        let bad_px: Vec<usize> =
            (0..w * h).filter(|&p| !(depth_m[p].is_finite() && depth_m[p] >= 0.0)).collect();
        if let Some(&p) = bad_px.first() {
            return Err(bad(format!(
                "{} pixels of the ground depth map are NaN, infinite or negative (first at x {}, y {}: {}); \
                 depths are camera z in metres, 0 where no ground is seen",
                bad_px.len(),
                p % w,
                p / w,
                depth_m[p]
            )));
        }
        if depth_m.iter().all(|&z| z == 0.0) {
            return Err(bad("the ground depth map is 0 everywhere: no ground is seen".into()));
        }
        let point = |x: usize, y: usize| -> Option<Vector3<f64>> {
            let z = depth_m[y * w + x];
            if z <= 0.0 {
                return None;
            }
            let d = camera.pixel_ray(x as f64, y as f64)?;
            Some(d * (z as f64 / d.z))
        };
        let normal_cam: Vec<[f32; 3]> = (0..w * h)
            .into_par_iter()
            .map(|p| {
                let (x, y) = (p % w, p / w);
                let Some(c) = point(x, y) else { return [0.0; 3] };
                // The difference across the pixel, or to one side where the other is missing.
                let diff = |a: Option<Vector3<f64>>, b: Option<Vector3<f64>>| match (a, b) {
                    (Some(a), Some(b)) => Some(b - a),
                    (Some(a), None) => Some(c - a),
                    (None, Some(b)) => Some(b - c),
                    (None, None) => None,
                };
                let left = (x > 0).then(|| point(x - 1, y)).flatten();
                let right = (x + 1 < w).then(|| point(x + 1, y)).flatten();
                let up = (y > 0).then(|| point(x, y - 1)).flatten();
                let down = (y + 1 < h).then(|| point(x, y + 1)).flatten();
                let (Some(du), Some(dv)) = (diff(left, right), diff(up, down)) else { return [0.0; 3] };
                let n = du.cross(&dv);
                let len = n.norm();
                if !(len > 0.0 && len.is_finite()) {
                    return [0.0; 3];
                }
                let n = if n.dot(&c) > 0.0 { -n / len } else { n / len };
                [n.x as f32, n.y as f32, n.z as f32]
            })
            .collect();
        Self::finish(camera, cam_from_board, depth_m, normal_cam, source)
    }

    fn finish(
        camera: &CameraModel,
        cam_from_board: &Pose,
        depth_m: Vec<f32>,
        normal_cam: Vec<[f32; 3]>,
        source: SurfaceSource,
    ) -> Result<Self, GroundError> {
        let w = camera.width as usize;
        let board_from_cam = cam_from_board.inverse();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (p, &z) in depth_m.iter().enumerate() {
            if z <= 0.0 {
                continue;
            }
            let Some(d) = camera.pixel_ray((p % w) as f64, (p / w) as f64) else { continue };
            let x = board_from_cam * Point3::from(d * (z as f64 / d.z));
            lo = lo.min(x.z);
            hi = hi.max(x.z);
        }
        if !(lo.is_finite() && hi.is_finite()) {
            return Err(GroundError::Invalid {
                path: source.path(),
                msg: "no pixel of the view sees the ground".into(),
            });
        }
        Ok(GroundSurface { source, camera: camera.clone(), depth_m, normal_cam, z_range_world: [lo, hi] })
    }

    /// Ground depth at pixel position `(u, v)` of the full view: bilinear where the four
    /// neighbours see ground, else the nearest pixel's; `None` outside or where none is seen.
    pub fn depth_at(&self, u: f64, v: f64) -> Option<f64> {
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        if !(u > -0.5 && v > -0.5 && u < w as f64 - 0.5 && v < h as f64 - 0.5) {
            return None;
        }
        let (x0, y0) = (u.floor().max(0.0) as usize, v.floor().max(0.0) as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = ((u - x0 as f64).clamp(0.0, 1.0), (v - y0 as f64).clamp(0.0, 1.0));
        let at = |x: usize, y: usize| self.depth_m[y * w + x] as f64;
        let q = [at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1)];
        if q.iter().all(|&z| z > 0.0) {
            return Some((1.0 - fy) * ((1.0 - fx) * q[0] + fx * q[1]) + fy * ((1.0 - fx) * q[2] + fx * q[3]));
        }
        let z = at(u.round() as usize, v.round() as usize);
        (z > 0.0).then_some(z)
    }

    /// The ground normal (camera frame, unit, toward the camera) at the nearest pixel.
    pub fn normal_at(&self, u: f64, v: f64) -> Option<Vector3<f64>> {
        let (w, h) = (self.camera.width as f64, self.camera.height as f64);
        let (x, y) = (u.round(), v.round());
        if !(x >= 0.0 && y >= 0.0 && x < w && y < h) {
            return None;
        }
        let n = self.normal_cam[y as usize * self.camera.width as usize + x as usize];
        let n = Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
        (n.norm() > 0.5).then_some(n)
    }

    /// The ground point (camera frame) on the camera ray of direction `dir_cam`, with the
    /// normal there.
    pub fn along_ray(&self, dir_cam: &Vector3<f64>) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let uv = self.camera.project(&Point3::from(*dir_cam))?;
        let z = self.depth_at(uv.x, uv.y)?;
        Some((dir_cam * (z / dir_cam.z), self.normal_at(uv.x, uv.y)?))
    }

    /// The ground point (camera frame) on the camera ray of direction `dir_cam`.
    pub fn point_along(&self, dir_cam: &Vector3<f64>) -> Option<Vector3<f64>> {
        let uv = self.camera.project(&Point3::from(*dir_cam))?;
        Some(dir_cam * (self.depth_at(uv.x, uv.y)? / dir_cam.z))
    }

    /// The board-frame height `z` of the ground under board point `(x, y)`: the fixed point
    /// of `z -> ` the board z of the ground seen along the camera ray through `(x, y, z)`,
    /// started on the board plane. Linearised, each step shrinks the error by
    /// `|g . d_xy| / |d_z - g . d_xy|` (`g` the ground's slope, `d` the view direction, board
    /// frame): about 0.2 for a 10-degree slope seen at 45 degrees, so a few steps reach
    /// [`HEIGHT_TOL_M`]. `None` where no ground is seen or the steps do not settle (a slope
    /// steeper than the view, where the height is not one value along the camera's rays).
    pub fn height_at(&self, cam_from_board: &Pose, x: f64, y: f64) -> Option<f64> {
        let mut z = 0.0;
        for _ in 0..HEIGHT_MAX_STEPS {
            let p_cam = cam_from_board * Point3::new(x, y, z);
            let g_cam = self.point_along(&p_cam.coords)?;
            let zn = cam_from_board.inverse_transform_point(&Point3::from(g_cam)).z;
            if (zn - z).abs() < HEIGHT_TOL_M {
                return Some(zn);
            }
            z = zn;
        }
        None
    }

    /// How far `p_cam` lies behind the ground seen along its camera ray, as camera z
    /// (positive: under the ground); `None` outside the view or where no ground is seen.
    pub fn behind_m(&self, p_cam: &Vector3<f64>) -> Option<f64> {
        let uv = self.camera.project(&Point3::from(*p_cam))?;
        Some(p_cam.z - self.depth_at(uv.x, uv.y)?)
    }

    /// The first point of the segment `a_cam -> b_cam` (camera frame) that lies behind the
    /// ground: `steps` uniform samples, then bisection to 1/256 of a step.
    pub fn first_behind(
        &self,
        a_cam: &Vector3<f64>,
        b_cam: &Vector3<f64>,
        steps: usize,
    ) -> Option<Vector3<f64>> {
        let at = |s: f64| a_cam + (b_cam - a_cam) * s;
        let under = |s: f64| self.behind_m(&at(s)).is_some_and(|b| b >= 0.0);
        if under(0.0) {
            return Some(*a_cam);
        }
        let steps = steps.max(1);
        let mut prev = 0.0;
        for k in 1..=steps {
            let s = k as f64 / steps as f64;
            if under(s) {
                let (mut lo, mut hi) = (prev, s);
                for _ in 0..8 {
                    let mid = 0.5 * (lo + hi);
                    if under(mid) {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                return Some(at(hi));
            }
            prev = s;
        }
        None
    }
}

/// Loads the ground file at `path` (kind `mesh` or `depth`), in the camera `camera` at
/// `cam_from_board`; it is recorded as the file `path`'s name in its folder.
pub fn load(
    kind: GroundKind,
    path: &Path,
    camera: &CameraModel,
    cam_from_board: &Pose,
) -> Result<GroundSurface, GroundError> {
    match (path.parent(), path.file_name()) {
        (Some(dir), Some(name)) => load_in(kind, dir, Path::new(name), camera, cam_from_board),
        _ => load_in(kind, Path::new(""), path, camera, cam_from_board),
    }
}

/// Loads `[ground] file` (`file`, relative to the capture folder `capture`) for a ground of
/// kind `mesh` or `depth`, in the camera `camera` at `cam_from_board`.
pub fn load_in(
    kind: GroundKind,
    capture: &Path,
    file: &Path,
    camera: &CameraModel,
    cam_from_board: &Pose,
) -> Result<GroundSurface, GroundError> {
    // Absolute, so that a rig.json naming it is read the same from any working directory.
    let capture = std::path::absolute(capture).unwrap_or_else(|_| capture.to_path_buf());
    let source = SurfaceSource { kind, file: file.to_path_buf(), capture };
    let path = &source.path();
    match kind {
        GroundKind::Mesh => {
            let mesh = Mesh::read_obj(path).map_err(GroundError::Mesh)?;
            GroundSurface::from_mesh(&mesh, camera, cam_from_board, source)
        }
        _ => {
            let img = crate::capture::image_io::load_exr(path).map_err(GroundError::Depth)?;
            let depth: Vec<f32> = if img.channels == 1 {
                img.data
            } else {
                return Err(GroundError::Invalid {
                    path: path.to_path_buf(),
                    msg: format!("the ground depth map has {} channels; it needs one (Y or Z)", img.channels),
                });
            };
            GroundSurface::from_depth(depth, (img.width, img.height), camera, cam_from_board, source)
        }
    }
}
