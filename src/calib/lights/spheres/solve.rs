//! Light directions and positions from highlights on mirror spheres (camera frame, OpenCV
//! axes: x right, y down, z forward).
//!
//! **The sphere in 3D.** The outline is the image of the cone of rays tangent to the sphere:
//! every ray `r_i` (unit, through an outline point, lens distortion undone) makes the same
//! angle `a` with the direction `c` of the centre. `r_i . v = 1` solved for `v` by least
//! squares gives `c = v / |v|` and `cos a = 1 / |v|`; the centre is `c R / sin a`. With `at`
//! the centre is instead `cam_from_board (at_x, at_y, R)`. A direction does not depend on the
//! sphere's scale (centre and surface scale together), so `R = 1` serves when `radius_m` is
//! not given.
//!
//! **Reflection.** The camera ray `d` through the highlight meets the sphere at `P` with normal
//! `n = (P - C) / R`; the direction toward the light is the mirror ray `l = d - 2 (d . n) n`.
//! Orthographic view (no camera model): `n = ((u - cu) / r, (v - cv) / r, -sqrt(1 - rho^2))`
//! from the outline (centre `cu cv`, radius `r`), `d = (0, 0, 1)`.
//!
//! **Prediction** (for the residuals in px and the point-light fit): the highlight of a light
//! is where the normal bisects the directions to the camera and to the light,
//! `n = normalize(l_hat - d)`, found by fixed-point iteration of `P = C + R n` (it contracts
//! by about `R / |C|` per step).
//!
//! **Point light** `L`: Levenberg-Marquardt ([`crate::calib::lm::minimise`]) on the
//! whitened image errors `(predicted - observed) / sigma_px` of every sphere's highlight,
//! from the least-squares meeting point of the mirror rays; covariance `(J^T J)^-1` scaled by
//! the reduced chi-square when it exceeds one.

use nalgebra::{Matrix3, SMatrix, SVector, Vector2, Vector3};

use super::outline::Outline;
use crate::geom::CameraModel;

/// How the camera sees the spheres.
#[derive(Clone, Copy, Debug)]
pub enum View<'a> {
    /// Through a calibrated camera.
    Perspective(&'a CameraModel),
    /// No camera model: parallel rays along the optical axis.
    Orthographic,
}

/// A sphere in the camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sphere3 {
    /// Centre, camera frame (metres when `radius` is `radius_m`).
    pub centre_cam: Vector3<f64>,
    /// Radius (same unit as the centre).
    pub radius: f64,
}

/// Points on an outline's circle, for the cone fit.
const OUTLINE_SAMPLES: usize = 72;
/// Fixed-point iterations of the highlight prediction (contracts by about `R / |C|` per
/// step, under 0.1 for a sphere ten radii away: 30 steps reach 1e-30).
const PREDICT_ITERS: usize = 30;

/// The sphere of an outline through the camera, with radius `radius`.
pub fn sphere_from_outline(cam: &CameraModel, o: &Outline, radius: f64) -> Option<Sphere3> {
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for k in 0..OUTLINE_SAMPLES {
        let a = std::f64::consts::TAU * k as f64 / OUTLINE_SAMPLES as f64;
        let r =
            cam.pixel_ray(o.centre_px[0] + o.radius_px * a.cos(), o.centre_px[1] + o.radius_px * a.sin())?;
        ata += r * r.transpose();
        atb += r;
    }
    let v = ata.lu().solve(&atb)?;
    let cos_a = 1.0 / v.norm();
    let sin_a = (1.0 - cos_a * cos_a).max(0.0).sqrt();
    (sin_a > 1e-9).then(|| Sphere3 { centre_cam: v.normalize() * (radius / sin_a), radius })
}

/// Where the camera ray `d` (unit) first meets the sphere; the point nearest the centre along
/// the ray when it misses (a highlight located just outside a slightly small outline).
fn hit(s: &Sphere3, d: &Vector3<f64>) -> Vector3<f64> {
    let b = d.dot(&s.centre_cam);
    let disc = b * b - (s.centre_cam.norm_squared() - s.radius * s.radius);
    d * (b - disc.max(0.0).sqrt())
}

/// The unit direction toward the light whose mirror highlight is at `px`.
pub fn reflect(view: View, o: &Outline, s: Option<&Sphere3>, px: [f64; 2]) -> Option<Vector3<f64>> {
    let (d, n) = match (view, s) {
        (View::Perspective(cam), Some(s)) => {
            let d = cam.pixel_ray(px[0], px[1])?;
            (d, (hit(s, &d) - s.centre_cam) / s.radius)
        }
        _ => {
            let x = (px[0] - o.centre_px[0]) / o.radius_px;
            let y = (px[1] - o.centre_px[1]) / o.radius_px;
            let rho2 = (x * x + y * y).min(1.0);
            (Vector3::z(), Vector3::new(x, y, -(1.0 - rho2).sqrt()).normalize())
        }
    };
    (d - 2.0 * d.dot(&n) * n).try_normalize(1e-12)
}

/// The pixel of the highlight of a light seen from the sphere along `toward(P)` (unit
/// direction toward the light from the surface point `P`).
fn predict(
    view: View,
    o: &Outline,
    s: Option<&Sphere3>,
    toward: impl Fn(&Vector3<f64>) -> Vector3<f64>,
) -> Option<[f64; 2]> {
    match (view, s) {
        (View::Perspective(cam), Some(s)) => {
            let mut n = (-s.centre_cam).normalize();
            for _ in 0..PREDICT_ITERS {
                let p = s.centre_cam + n * s.radius;
                n = (toward(&p) - p.normalize()).try_normalize(1e-12)?;
            }
            let p = nalgebra::Point3::from(s.centre_cam + n * s.radius);
            cam.project(&p).map(|q| [q.x, q.y])
        }
        _ => {
            let n = (toward(&Vector3::zeros()) - Vector3::z()).try_normalize(1e-12)?;
            Some([o.centre_px[0] + o.radius_px * n.x, o.centre_px[1] + o.radius_px * n.y])
        }
    }
}

/// The highlight pixel of a directional light `l` (unit, toward the light).
pub fn predict_directional(
    view: View,
    o: &Outline,
    s: Option<&Sphere3>,
    l: &Vector3<f64>,
) -> Option<[f64; 2]> {
    predict(view, o, s, |_| *l)
}

/// The highlight pixel of a point light at `light_pos_cam`.
pub fn predict_point(
    cam: &CameraModel,
    o: &Outline,
    s: &Sphere3,
    light_pos_cam: &Vector3<f64>,
) -> Option<[f64; 2]> {
    predict(View::Perspective(cam), o, Some(s), |p| (light_pos_cam - p).normalize())
}

/// One sphere's view of a point light: its outline, sphere, highlight and that highlight's sigma.
pub struct PointObservation<'a> {
    /// The outline.
    pub outline: &'a Outline,
    /// The sphere (metres).
    pub sphere: Sphere3,
    /// The highlight, pixels.
    pub highlight_px: [f64; 2],
    /// Its sigma per axis, pixels.
    pub sigma_px: f64,
}

/// A point light fitted to two or more spheres' highlights.
#[derive(Clone, Debug)]
pub struct PointFit {
    /// Position, camera frame, metres.
    pub light_pos_cam: Vector3<f64>,
    /// Its covariance.
    pub cov_cam: Matrix3<f64>,
    /// Image error of each sphere's highlight at the solution, pixels.
    pub residuals_px: Vec<f64>,
    /// Covariance for the highlights' sigmas as given, before any scaling by the residuals.
    pub cov_unit_cam: Matrix3<f64>,
    /// Sum of the squared whitened residuals.
    pub chi2: f64,
    /// Degrees of freedom: two per highlight less three.
    pub dof: usize,
}

/// Least-squares meeting point of the mirror rays `p_i + t l_i`.
fn rays_meet(rays: &[(Vector3<f64>, Vector3<f64>)]) -> Option<Vector3<f64>> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for (p, l) in rays {
        let m = Matrix3::identity() - l * l.transpose();
        a += m;
        b += m * p;
    }
    a.lu().solve(&b)
}

/// A point light from the highlights of two or more spheres (see the module doc).
pub fn fit_point(cam: &CameraModel, obs: &[PointObservation]) -> Option<PointFit> {
    let view = View::Perspective(cam);
    let rays: Vec<(Vector3<f64>, Vector3<f64>)> = obs
        .iter()
        .filter_map(|o| {
            let d = cam.pixel_ray(o.highlight_px[0], o.highlight_px[1])?;
            let l = reflect(view, o.outline, Some(&o.sphere), o.highlight_px)?;
            Some((hit(&o.sphere, &d), l))
        })
        .collect();
    if rays.len() < 2 {
        return None;
    }
    let x0 = rays_meet(&rays)?;
    let residuals = |x: &SVector<f64, 3>| -> Option<Vec<f64>> {
        let mut r = Vec::with_capacity(2 * obs.len());
        for o in obs {
            let q = predict_point(cam, o.outline, &o.sphere, &Vector3::new(x[0], x[1], x[2]))?;
            r.push((q[0] - o.highlight_px[0]) / o.sigma_px);
            r.push((q[1] - o.highlight_px[1]) / o.sigma_px);
        }
        Some(r)
    };
    let cost = |x: &SVector<f64, 3>| residuals(x).map(|r| r.iter().map(|v| v * v).sum::<f64>());
    let normal = |x: &SVector<f64, 3>| -> Option<(SMatrix<f64, 3, 3>, SVector<f64, 3>)> {
        let r0 = residuals(x)?;
        let h = 1e-6 * x.norm().max(1e-3);
        let mut jac = nalgebra::DMatrix::zeros(r0.len(), 3);
        for k in 0..3 {
            let mut xp = *x;
            xp[k] += h;
            let rp = residuals(&xp)?;
            for (i, (a, b)) in rp.iter().zip(&r0).enumerate() {
                jac[(i, k)] = (a - b) / h;
            }
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * nalgebra::DVector::from_vec(r0);
        Some((SMatrix::from_fn(|i, j| jtj[(i, j)]), SVector::from_fn(|i, _| jtr[i])))
    };
    let x0 = SVector::<f64, 3>::new(x0.x, x0.y, x0.z);
    let res = crate::calib::lm::minimise(x0, cost(&x0)?, 100, cost, normal)?;
    let (jtj, _) = normal(&res.x)?;
    let dof = (2 * obs.len()).saturating_sub(3);
    let scale = (res.cost / dof.max(1) as f64).max(1.0);
    let cov_unit = jtj.try_inverse()?;
    let cov = cov_unit * scale;
    let l = Vector3::new(res.x[0], res.x[1], res.x[2]);
    let residuals_px = obs
        .iter()
        .map(|o| {
            predict_point(cam, o.outline, &o.sphere, &l)
                .map_or(f64::NAN, |q| Vector2::new(q[0] - o.highlight_px[0], q[1] - o.highlight_px[1]).norm())
        })
        .collect();
    Some(PointFit {
        light_pos_cam: l,
        cov_cam: cov,
        residuals_px,
        cov_unit_cam: cov_unit,
        chi2: res.cost,
        dof,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outline_of(cam: &CameraModel, s: &Sphere3) -> Outline {
        // The image of the tangent cone, sampled densely and fitted as a circle.
        let c = s.centre_cam;
        let dist = c.norm();
        let a = (s.radius / dist).asin();
        let axis = c / dist;
        let e1 = axis.cross(&Vector3::y()).normalize();
        let e2 = axis.cross(&e1);
        let pts: Vec<Vector2<f64>> = (0..360)
            .filter_map(|k| {
                let t = (k as f64).to_radians();
                let r = axis * a.cos() + (e1 * t.cos() + e2 * t.sin()) * a.sin();
                cam.project(&nalgebra::Point3::from(r)).map(|q| Vector2::new(q.x, q.y))
            })
            .collect();
        super::super::outline::fit_circle(&pts).unwrap()
    }

    #[test]
    fn predicted_highlights_reflect_back_to_their_light() {
        let cam = CameraModel::pinhole(640, 480, 800.0, 800.0, 319.5, 239.5);
        let s = Sphere3 { centre_cam: Vector3::new(0.05, -0.02, 0.5), radius: 0.025 };
        let o = outline_of(&cam, &s);
        let s_fit = sphere_from_outline(&cam, &o, 0.025).unwrap();
        // The outline's circle fit of a sphere this near the axis puts the centre within
        // 0.2 mm (measured 0.06 mm).
        assert!((s_fit.centre_cam - s.centre_cam).norm() < 2e-4, "{s_fit:?}");
        let l = Vector3::new(0.3, -0.8, -0.5).normalize();
        let px = predict_directional(View::Perspective(&cam), &o, Some(&s), &l).unwrap();
        let back = reflect(View::Perspective(&cam), &o, Some(&s), px).unwrap();
        assert!(back.angle(&l).to_degrees() < 1e-6, "{back:?}");
        // Orthographic: the same round trip on the outline alone.
        let px = predict_directional(View::Orthographic, &o, None, &l).unwrap();
        let back = reflect(View::Orthographic, &o, None, px).unwrap();
        assert!(back.angle(&l).to_degrees() < 1e-6, "{back:?}");
    }

    #[test]
    fn a_point_light_from_two_exact_highlights() {
        let cam = CameraModel::pinhole(640, 480, 800.0, 800.0, 319.5, 239.5);
        let spheres = [
            Sphere3 { centre_cam: Vector3::new(-0.08, 0.03, 0.5), radius: 0.025 },
            Sphere3 { centre_cam: Vector3::new(0.08, 0.03, 0.52), radius: 0.025 },
        ];
        let outlines: Vec<Outline> = spheres.iter().map(|s| outline_of(&cam, s)).collect();
        let light = Vector3::new(0.1, -0.35, 0.1);
        let obs: Vec<PointObservation> = spheres
            .iter()
            .zip(&outlines)
            .map(|(s, o)| PointObservation {
                outline: o,
                sphere: *s,
                highlight_px: predict_point(&cam, o, s, &light).unwrap(),
                sigma_px: 0.1,
            })
            .collect();
        let fit = fit_point(&cam, &obs).unwrap();
        assert!((fit.light_pos_cam - light).norm() < 1e-6, "{:?}", fit.light_pos_cam);
        assert!(fit.residuals_px.iter().all(|r| *r < 1e-6));
    }
}
