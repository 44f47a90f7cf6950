//! A dominant plane for scenes without a ground plane (`[ground] kind = "none"`).
//!
//! The start of such a scene is a plane facing the camera (`carve`). Where a pixel is lit in
//! every image, no shadow ray ever gives its surface a gradient, so it stays at the start depth
//! while the shadowed surface around it moves: on DeepShadow's cactus the floor became a step
//! of about 0.15 scene units between its never-shadowed part and the rest (`docs/recon.md`).
//!
//! Between levels, the plane that best explains the constrained pixels (shadowed in at least
//! one image) is found by RANSAC on their camera hits (inliers within `tol` of
//! `n . x = d`, refined by least squares on the inliers), and when it explains at least a given
//! share of the image (its inliers and the stale pixels, lit in every image with the surface
//! at or behind the start), the floor's columns are rebuilt as that plane's half-space cut by
//! the bound. A floor shadowed everywhere (a blob's, whose shadows at 10 deg sweep the whole
//! view) is a floor too: it is held only weakly by the shadows on it and comes out streaked
//! otherwise. A scene with no dominant plane (sine_surface: 29 % of its pixels within the
//! tolerance of the best one) is left as it is.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

use super::hits::hits;
use super::level::{dense_map, grid_from_dense};
use super::{ReconConfig, ReconInput, SdfGrid};
use crate::rng::SplitMix64;

/// A plane `n . x = d` (world frame, `n` unit, pointing toward the camera: the empty side).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Unit normal, toward the camera.
    pub n: Vector3<f64>,
    /// Offset, metres.
    pub d: f64,
}

impl Plane {
    /// Signed distance, positive on the camera's side.
    #[inline]
    pub fn sd(&self, x: &Vector3<f64>) -> f64 {
        self.n.dot(x) - self.d
    }
}

/// Least-squares plane through `pts` (weighted PCA: the normal is the eigenvector of the
/// scatter matrix with the smallest eigenvalue), oriented toward `cam`.
fn fit_lsq(pts: &[Vector3<f64>], cam: &Vector3<f64>) -> Option<Plane> {
    if pts.len() < 3 {
        return None;
    }
    let mean = pts.iter().fold(Vector3::zeros(), |a, p| a + p) / pts.len() as f64;
    let mut s = Matrix3::zeros();
    for p in pts {
        let q = p - mean;
        s += q * q.transpose();
    }
    let eig = SymmetricEigen::new(s);
    let (mut k, mut best) = (0, f64::INFINITY);
    for i in 0..3 {
        if eig.eigenvalues[i] < best {
            best = eig.eigenvalues[i];
            k = i;
        }
    }
    let mut n: Vector3<f64> = eig.eigenvectors.column(k).into_owned();
    if n.norm() < 1e-12 || !n.iter().all(|v| v.is_finite()) {
        return None;
    }
    n.normalize_mut();
    if n.dot(&(cam - mean)) < 0.0 {
        n = -n;
    }
    Some(Plane { n, d: n.dot(&mean) })
}

/// RANSAC plane of `pts` (deterministic for `seed`): the candidate through three points with
/// the most points within `tol`, refined twice by least squares on its inliers. Returns the
/// plane and its inlier count.
pub fn fit_plane(pts: &[Vector3<f64>], cam: &Vector3<f64>, tol: f64, seed: u64) -> Option<(Plane, usize)> {
    if pts.len() < 3 {
        return None;
    }
    let mut rng = SplitMix64::new(seed);
    let count = |pl: &Plane| pts.iter().filter(|p| pl.sd(p).abs() <= tol).count();
    let mut best: Option<(Plane, usize)> = None;
    for _ in 0..256 {
        let (a, b, c) = (pts[rng.below(pts.len())], pts[rng.below(pts.len())], pts[rng.below(pts.len())]);
        let n = (b - a).cross(&(c - a));
        if n.norm() < 1e-12 {
            continue;
        }
        let mut n = n.normalize();
        if n.dot(&(cam - a)) < 0.0 {
            n = -n;
        }
        let pl = Plane { n, d: n.dot(&a) };
        let k = count(&pl);
        if best.is_none_or(|(_, bk)| k > bk) {
            best = Some((pl, k));
        }
    }
    let (mut pl, mut k) = best?;
    for _ in 0..2 {
        let inl: Vec<Vector3<f64>> = pts.iter().filter(|p| pl.sd(p).abs() <= tol).copied().collect();
        let Some(r) = fit_lsq(&inl, cam) else { break };
        pl = r;
        k = count(&pl);
    }
    Some((pl, k))
}

/// The floor found between two levels: its plane and the pixels that see it.
#[derive(Clone, Debug)]
pub struct Floor {
    /// The plane.
    pub plane: Plane,
    /// Per pixel of the full-resolution image: true where the pixel sees the floor (stale,
    /// or a hit within the inlier distance of the plane or behind it): its column holds
    /// nothing but the plane.
    pub columns: Vec<bool>,
}

impl Plane {
    /// Ray parameter where `c + t d` meets the plane from its empty side; `None` when the ray
    /// runs parallel, leaves the plane, or meets it behind the origin.
    pub fn hit_t(&self, c: &Vector3<f64>, d: &Vector3<f64>) -> Option<f64> {
        let nd = self.n.dot(d);
        if nd > -1e-12 {
            return None;
        }
        let t = (self.d - self.n.dot(c)) / nd;
        (t > 0.0).then_some(t)
    }
}

/// The floor plane as learned parameters `(a, b, delta)`: `n = normalize(n0 + a e1 + b e2)`
/// (`e1`, `e2` orthonormal to the initial normal `n0`), plane `n . x = delta`.
///
/// A camera ray `x = c + t d` meets it at `t = (delta - n . c) / (n . d)`, so with
/// `g = dL/dx` at the hit:
/// `dL/d delta = (g . d) / (n . d)`, `dL/dn = -(g . d) x / (n . d)` (holding delta), and
/// through the normalisation `dL/dv = (I - n n^T) dL/dn / |v|`, `dL/da = dL/dv . e1`,
/// `dL/db = dL/dv . e2`.
#[derive(Clone, Debug)]
pub struct PlaneParams {
    n0: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    /// `(a, b, delta)`.
    pub p: [f64; 3],
    m: [f64; 3],
    v: [f64; 3],
    t: i32,
}

impl PlaneParams {
    /// Parameters at `pl` (a = b = 0).
    pub fn new(pl: Plane) -> Self {
        let n0 = pl.n;
        let helper = if n0.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let e1 = n0.cross(&helper).normalize();
        let e2 = n0.cross(&e1);
        Self { n0, e1, e2, p: [0.0, 0.0, pl.d], m: [0.0; 3], v: [0.0; 3], t: 0 }
    }

    fn v(&self) -> Vector3<f64> {
        self.n0 + self.e1 * self.p[0] + self.e2 * self.p[1]
    }

    /// The current plane.
    pub fn plane(&self) -> Plane {
        Plane { n: self.v().normalize(), d: self.p[2] }
    }

    /// `dL/d(a, b, delta)` from `g = dL/dx` at the hit of the camera ray `c + t d`.
    pub fn hit_grad(&self, c: &Vector3<f64>, d: &Vector3<f64>, g: &Vector3<f64>) -> [f64; 3] {
        let pl = self.plane();
        let Some(t) = pl.hit_t(c, d) else { return [0.0; 3] };
        let x = c + d * t;
        let nd = pl.n.dot(d);
        let gd = g.dot(d);
        let dl_dn = -x * (gd / nd);
        let vn = self.v().norm();
        let dl_dv = (dl_dn - pl.n * pl.n.dot(&dl_dn)) / vn;
        [dl_dv.dot(&self.e1), dl_dv.dot(&self.e2), gd / nd]
    }

    /// Adds [`Self::hit_grad`] of `dl_dx` (f32, as the renderers give it) to `acc`.
    pub fn add_hit_grad(&self, c: &Vector3<f64>, d: &Vector3<f64>, dl_dx: [f32; 3], acc: &mut [f64; 3]) {
        let g = Vector3::new(dl_dx[0] as f64, dl_dx[1] as f64, dl_dx[2] as f64);
        acc.iter_mut().zip(self.hit_grad(c, d, &g)).for_each(|(a, b)| *a += b);
    }

    /// One Adam step (the grid's betas) with learning rates `lr_tilt` for `(a, b)` and
    /// `lr_offset` (metres) for delta.
    pub fn adam_step(&mut self, g: [f64; 3], lr_tilt: f64, lr_offset: f64) {
        const B1: f64 = 0.9;
        const B2: f64 = 0.99;
        self.t += 1;
        let (c1, c2) = (1.0 - B1.powi(self.t), 1.0 - B2.powi(self.t));
        for k in 0..3 {
            self.m[k] = B1 * self.m[k] + (1.0 - B1) * g[k];
            self.v[k] = B2 * self.v[k] + (1.0 - B2) * g[k] * g[k];
            let lr = if k == 2 { lr_offset } else { lr_tilt };
            self.p[k] -= lr * (self.m[k] / c1) / ((self.v[k] / c2).sqrt() + 1e-30);
        }
    }
}

/// Finds the floor from the camera hits `hits` (pixel, world point) of the current field.
/// `start_depth` is the start plane's camera depth; a hit counts as stale when its pixel is
/// lit (mask above 1/2) in every image and its depth is at least `start_depth - stale_tol`.
/// Pixels whose hit lies at most `column_tol` in front of the plane see the floor too.
/// `None` when too few pixels are stale (< 1 %) or the plane explains less than `min_share`
/// of the image.
pub fn find_floor(
    input: &ReconInput,
    hits: &[(usize, Vector3<f64>)],
    start_depth: f64,
    stale_tol: f64,
    tol: f64,
    column_tol: f64,
    min_share: f64,
    min_stale: f64,
    seed: u64,
) -> Option<Floor> {
    let npix = (input.width * input.height) as usize;
    let rig = &input.rig;
    let cam = (rig.cam_from_world.inverse() * Point3::origin()).coords;
    let lit_everywhere = |p: usize| input.masks.iter().all(|m| m[p] > 0.5);
    let mut columns = vec![false; npix];
    let mut constrained = Vec::new();
    for (p, x) in hits {
        if lit_everywhere(*p) {
            let z = (rig.cam_from_world * Point3::from(*x)).z;
            columns[*p] = z >= start_depth - stale_tol;
        } else {
            constrained.push(*x);
        }
    }
    let n_stale = columns.iter().filter(|&&s| s).count();
    if (n_stale as f64) < min_stale * npix as f64 {
        tracing::debug!(
            "no floor plane: {:.2} % of the pixels are stale",
            100.0 * n_stale as f64 / npix as f64
        );
        return None;
    }
    let (plane, inliers) = fit_plane(&constrained, &cam, tol, seed)?;
    if ((inliers + n_stale) as f64) < min_share * npix as f64 {
        tracing::debug!(
            "no floor plane: inliers {:.1} % and stale pixels {:.1} % of the image",
            100.0 * inliers as f64 / npix as f64,
            100.0 * n_stale as f64 / npix as f64
        );
        return None;
    }
    for (p, x) in hits {
        if plane.sd(x) <= column_tol {
            columns[*p] = true;
        }
    }
    Some(Floor { plane, columns })
}

/// Largest angle between a fitted floor's normal and the optical axis at which
/// `floor_view_normal` sets it on the axis (the default of `ReconConfig::floor_snap_deg`).
/// Cactus's fitted floor is 0.82 deg off (nMZE 0.043 with that normal kept, 0.0148 on the
/// axis); the validation set's blob, whose floor is shadowed everywhere and streaked at the
/// first fit, 3.1 deg (nMZE 0.123 kept, 0.073 on the axis); the other floors 0.4 to 1.8 deg.
/// A floor seen obliquely, as a board is in a tabletop rig, is tens of degrees off and keeps
/// its fitted normal instead of being forced to face the camera.
pub const SNAP_TO_AXIS_DEG: f64 = 5.0;

/// The plane facing the camera (normal on the optical axis, toward the camera) through the
/// median camera depth of `fl`'s plane over the pixel rays `rays` (world frame, from the
/// camera centre `cam`).
pub fn facing_camera(
    fl: &Floor,
    input: &ReconInput,
    cam: &Vector3<f64>,
    rays: &[Option<Vector3<f64>>],
) -> Plane {
    let cam_from_world = &input.rig.cam_from_world;
    let mut z: Vec<f64> = rays
        .iter()
        .filter_map(|d| {
            let d = (*d)?;
            let t = fl.plane.hit_t(cam, &d)?;
            Some((cam_from_world * Point3::from(cam + d * t)).z)
        })
        .collect();
    if z.is_empty() {
        return fl.plane;
    }
    let world_from_cam = cam_from_world.inverse();
    let n = world_from_cam.rotation * -Vector3::z();
    z.sort_by(f64::total_cmp);
    let zm = z[z.len() / 2];
    let on = world_from_cam * Point3::new(0.0, 0.0, zm);
    Plane { n, d: n.dot(&on.coords) }
}

/// The floor of a scene without ground ([`find_floor`]) from the camera hits of `g`
/// at full resolution.
pub(crate) fn find_floor_of(
    g: &SdfGrid,
    input: &ReconInput,
    (cam, rays): (&Vector3<f64>, &[Option<Vector3<f64>>]),
    bound: &crate::rig::Bound,
    cfg: &ReconConfig,
) -> Option<Floor> {
    let list: Vec<(usize, Vector3<f64>)> = hits(g, input, cam, rays, None)
        .into_iter()
        .filter(|h| h.on_object)
        .map(|h| (h.pixel as usize, Vector3::from(h.x)))
        .collect();
    let start_depth = (input.rig.cam_from_world * Point3::from(Vector3::from(bound.center))).z
        + cfg.start_offset * bound.radius;
    find_floor(
        input,
        &list,
        start_depth,
        0.05 * bound.radius,
        cfg.floor_tol * bound.radius,
        g.voxel,
        cfg.floor_min_share,
        cfg.floor_min_stale,
        cfg.seed ^ 0x5EED_F100,
    )
}

/// Separates a floor of `g` into its learned plane: the rest is cut one voxel behind the
/// plane, and the floor's columns hold only the (Euclidean, voxel-exact) distance to that
/// rest, so the scene is `min(grid, plane)` with the plane alone where the floor is seen.
/// Not a constant there: a jump to the truncation at the object's outline made the
/// smoothness and eikonal terms erode the object's base (cactus: 5 % of the image lost to
/// the floor within one level).
pub(crate) fn extract_floor(g: &SdfGrid, input: &ReconInput, fl: &Floor) -> SdfGrid {
    let (w, h) = (input.width as f64, input.height as f64);
    let band = g.truncation;
    let column = |p: [f64; 3]| {
        let pc = input.rig.cam_from_world * Point3::from(Vector3::from(p));
        (pc.z > 0.0)
            .then(|| input.rig.camera.project(&pc))
            .flatten()
            .map(|uv| (uv.x.round(), uv.y.round()))
            .filter(|&(u, v)| u >= 0.0 && v >= 0.0 && u < w && v < h)
            .is_some_and(|(u, v)| fl.columns[v as usize * input.width as usize + u as usize])
    };
    let cut: Vec<(f32, bool)> = dense_map(g, |p, f| {
        let c = column(p);
        (if c { band } else { f.max((-fl.plane.sd(&Vector3::from(p)) - g.voxel) as f32) }, c)
    });
    let occupied: Vec<bool> = cut.iter().map(|&(f, _)| f < 0.0).collect();
    let d2 = crate::raster::squared_distance(&occupied, g.dims);
    let voxel = g.voxel as f32;
    let dense: Vec<f32> = cut
        .iter()
        .zip(&d2)
        .map(|(&(f, c), &d)| if c { ((d.sqrt() - 0.5) * voxel).clamp(0.5 * voxel, band) } else { f })
        .collect();
    grid_from_dense(g.origin, g.voxel, g.dims, &dense, band, &g.frame)
}

/// `min(g, plane)`, the plane cut by the bound like the start: the scene as one grid.
pub(crate) fn bake_floor(g: &SdfGrid, plane: &Plane, bound: &crate::rig::Bound) -> SdfGrid {
    let center = Vector3::from(bound.center);
    let dense = dense_map(g, |p, f| {
        let pw = Vector3::from(p);
        f.min(plane.sd(&pw).max((pw - center).norm() - bound.radius) as f32)
    });
    grid_from_dense(g.origin, g.voxel, g.dims, &dense, g.truncation, &g.frame)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_hit_gradient_matches_finite_differences() {
        let pl = Plane { n: Vector3::new(0.1, -0.2, -1.0).normalize(), d: -8.0 };
        let mut pp = PlaneParams::new(pl);
        pp.p[0] = 0.03;
        pp.p[1] = -0.05;
        let c = Vector3::new(0.1, 0.2, 0.0);
        let d = Vector3::new(0.2, -0.1, 1.0).normalize();
        let g = Vector3::new(0.7, -0.3, 0.5);
        let loss = |q: &PlaneParams| {
            let pl = q.plane();
            g.dot(&(c + d * pl.hit_t(&c, &d).expect("hit")))
        };
        let an = pp.hit_grad(&c, &d, &g);
        for k in 0..3 {
            let h = 1e-6;
            let (mut a, mut b) = (pp.clone(), pp.clone());
            a.p[k] += h;
            b.p[k] -= h;
            let fd = (loss(&a) - loss(&b)) / (2.0 * h);
            // Central differences at h = 1e-6 in f64 agree to about 1e-8 here.
            assert!((fd - an[k]).abs() < 1e-6 * (1.0 + fd.abs()), "param {k}: fd {fd} analytic {}", an[k]);
        }
    }

    #[test]
    fn ransac_finds_the_dominant_plane() {
        // 60 % of the points on z = 0.3 x - 0.1 y + 5 with +-0.01 noise, 40 % scattered in front.
        let mut rng = SplitMix64::new(7);
        let mut pts = Vec::new();
        for i in 0..1000 {
            let (x, y) = (rng.next_f64() * 4.0 - 2.0, rng.next_f64() * 4.0 - 2.0);
            let z = if i % 5 < 3 {
                0.3 * x - 0.1 * y + 5.0 + 0.02 * (rng.next_f64() - 0.5)
            } else {
                2.0 + 2.5 * rng.next_f64()
            };
            pts.push(Vector3::new(x, y, z));
        }
        let cam = Vector3::zeros();
        let (pl, k) = fit_plane(&pts, &cam, 0.05, 1).expect("a plane");
        let truth = Vector3::new(-0.3, 0.1, 1.0).normalize();
        // The normal points toward the camera (the origin), i.e. -z.
        assert!((pl.n + truth).norm() < 0.01, "normal {:?}", pl.n);
        assert!((pl.sd(&Vector3::new(0.0, 0.0, 5.0))).abs() < 0.01);
        // Scattered points near the plane count too (its z spans 4.2 to 5.8, theirs 2 to 4.5).
        assert!((600..=650).contains(&k), "inliers {k}");
        assert!(pl.sd(&cam) > 0.0);
    }

    /// A floor that fills the view, every pixel of it shadowed in one of two images (no pixel
    /// is lit in every image, as on a blob's floor), with a raised box: the floor is found
    /// with `min_stale` 0, and not when stale pixels are required.
    #[test]
    fn a_floor_shadowed_everywhere_is_found() {
        use crate::geom::{CameraModel, Pose};
        use crate::rig::{Ground, Rig};
        use nalgebra::{Isometry3, Translation3, UnitQuaternion};
        let (w, h) = (48u32, 48u32);
        let camera = CameraModel::pinhole(w, h, 48.0, 48.0, 23.5, 23.5);
        // Camera 4 units above the world origin looking down -z.
        let cam_from_world: Pose = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 4.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let rig = Rig {
            camera,
            cam_from_world,
            lights: vec![],
            has_board: false,
            ground: Ground::None,
            bound: None,
        };
        let npix = (w * h) as usize;
        // Image 0 shadows the left half, image 1 the right half.
        let masks: Vec<Vec<f32>> = (0..2)
            .map(|k| {
                (0..npix)
                    .map(|p| if ((p % w as usize) < w as usize / 2) == (k == 0) { 0.0 } else { 1.0 })
                    .collect()
            })
            .collect();
        let input =
            ReconInput { rig, width: w, height: h, masks, confidence: None, silhouette: None, shading: None };
        let (cam, rays) = super::super::hits::camera_rays(&input);
        // Hits: the floor z = 0, and a box top at z = 0.5 over the central quarter.
        let list: Vec<(usize, Vector3<f64>)> = rays
            .iter()
            .enumerate()
            .filter_map(|(p, d)| {
                let d = (*d)?;
                let (u, v) = (p % w as usize, p / w as usize);
                let z = if (18..30).contains(&u) && (18..30).contains(&v) { 0.5 } else { 0.0 };
                Some((p, cam + d * ((z - cam.z) / d.z)))
            })
            .collect();
        // Start depth 4 (the floor's own depth): nothing is stale, since nothing is lit
        // everywhere.
        let found = find_floor(&input, &list, 4.0, 0.1, 0.01, 0.05, 0.4, 0.0, 3).expect("a floor");
        assert!((found.plane.n - Vector3::z()).norm() < 1e-6, "normal {:?}", found.plane.n);
        assert!(found.plane.d.abs() < 1e-6, "offset {}", found.plane.d);
        // The floor's columns are the floor pixels, not the box top.
        let cols = found.columns.iter().filter(|&&c| c).count();
        assert_eq!(cols, npix - 144);
        assert!(find_floor(&input, &list, 4.0, 0.1, 0.01, 0.05, 0.4, 0.01, 3).is_none());
    }
}
