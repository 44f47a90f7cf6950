//! Lights from mirror spheres (`[lights] method = "spheres"`): one `lightcal/` photo per
//! light, each showing the same spheres, optionally `lightcal/spheres.<ext>` under ambient
//! light for the outlines.
//!
//! - [`outline`]: each sphere's outline (given `centre_px`/`radius_px`; projected from the
//!   sphere placed by `at` through the camera; else detected in the ambient photo, else in
//!   the per-pixel maximum of the photos), with its sigma;
//! - [`highlight`]: the lamp's highlight on each sphere in each photo, sub-pixel;
//! - [`solve`]: the sphere in 3D, the mirror direction, the point-light fit.
//!
//! This file joins them. Per light and sphere, the highlight taken is the strongest blob, or
//! with two or more spheres the candidate whose mirror direction is nearest the other
//! spheres' strongest (a window or the object reflected in one ball does not repeat in the
//! others at the same direction); a warning says which was taken and why whenever it is not
//! the only clear one. A directional light is the mean of the spheres' directions weighted
//! by `1 / sigma^2`; each sphere's sigma comes from moving its highlight and its outline by
//! their sigmas (in quadrature). A point light is the fit of [`solve::fit_point`]. Each
//! sphere's residual is the image distance, in px, between its highlight and the one the
//! solved light predicts.

pub mod combine;
pub mod highlight;
pub mod outline;
mod report;
pub mod solve;

pub use report::{SpheresReport, SpheresReportLight};

use std::path::PathBuf;

use nalgebra::{Point3, Vector3};

use crate::capture::config::{LightKind, SphereSpec};
use crate::geom::{CameraModel, Pose};

use crate::calib::CalibError;
use highlight::{find_highlights, Highlight, EQUAL_STRENGTH};
use outline::{detect_outlines, Outline};
use solve::{predict_directional, reflect, Sphere3, View};

/// Candidates per sphere considered for the consistency choice.
const MAX_CANDIDATES: usize = 3;

/// What [`calibrate_spheres`] reads.
pub struct SpheresInput<'a> {
    /// Point or directional.
    pub kind: LightKind,
    /// `[[lights.spheres]]`.
    pub specs: &'a [SphereSpec],
    /// The camera; `None`: orthographic (directional lights only).
    pub camera: Option<&'a CameraModel>,
    /// The board pose, for `at`.
    pub cam_from_board: Option<&'a Pose>,
    /// One linear grey photo per light, with its file.
    pub photos: &'a [(PathBuf, Vec<f32>)],
    /// `lightcal/spheres.<ext>`, linear grey.
    pub ambient: Option<(PathBuf, Vec<f32>)>,
    /// Image width and height.
    pub size: (usize, usize),
}

/// One sphere's part in one light.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SphereHit {
    /// Index of the sphere in `[[lights.spheres]]`.
    pub sphere: usize,
    /// The highlight taken.
    pub highlight: Highlight,
    /// Mirror direction toward the light from this sphere, camera frame.
    pub direction_cam: [f64; 3],
    /// Its sigma, degrees.
    pub sigma_deg: f64,
    /// Image distance between the highlight and the one the solved light predicts, px; NaN
    /// when the solved light predicts none on this sphere, written as `null` in JSON and read
    /// back as NaN.
    #[serde(deserialize_with = "nan_if_null")]
    pub residual_px: f64,
    /// The highlight the solved light predicts, px.
    pub predicted_px: Option<[f64; 2]>,
}

/// `null` (serde_json's rendering of a NaN) as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    use serde::Deserialize;
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// One light from the spheres.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SphereLight {
    /// The photo.
    pub photo: PathBuf,
    /// Unit direction toward the light (directional), camera frame.
    pub direction_cam: Option<[f64; 3]>,
    /// Position (point), camera frame, metres.
    pub position_cam: Option<[f64; 3]>,
    /// Covariance of the position (point), camera frame.
    pub cov_cam: Option<[[f64; 3]; 3]>,
    /// Sigma: radians (directional) or RMS metres (point).
    pub sigma: f64,
    /// Each sphere used.
    pub hits: Vec<SphereHit>,
    /// Point lights: the fit's covariance for the highlights' own sigmas, its sum of squared
    /// whitened residuals and degrees of freedom, for [`pool_point_sigmas`].
    #[serde(skip)]
    pub fit_unit: Option<(nalgebra::Matrix3<f64>, f64, usize)>,
}

/// Every light of a `spheres` capture.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SpheresCalibration {
    /// One outline per `[[lights.spheres]]`.
    pub outlines: Vec<Outline>,
    /// Sphere centres, camera frame (perspective only).
    pub centres_cam: Vec<Option<[f64; 3]>>,
    /// The view was taken as orthographic (no camera model).
    pub orthographic: bool,
    /// One per photo.
    pub lights: Vec<SphereLight>,
    /// Choices and problems, each naming its photo.
    pub warnings: Vec<String>,
}

fn file_err(path: &std::path::Path, msg: String) -> CalibError {
    CalibError::File { path: path.to_path_buf(), msg }
}

/// The sphere placed by `at` (a board point) and `radius_m`: its centre is `radius_m` above
/// the board point. Needs the camera and the board pose.
fn placed_sphere(inp: &SpheresInput, s: &SphereSpec) -> Option<Sphere3> {
    let (at, pose, radius, _) = (s.at?, inp.cam_from_board?, s.radius_m?, inp.camera?);
    let c = pose * Point3::new(at[0], at[1], radius);
    Some(Sphere3 { centre_cam: c.coords, radius })
}

/// Points of the tangent circle a camera ray grazes the sphere along, projected: 64 of them.
/// `None` when the camera is inside the sphere or a point does not project.
fn projected_outline(cam: &CameraModel, s: &Sphere3) -> Option<Outline> {
    let c = s.centre_cam;
    let d = c.norm();
    if d <= s.radius || c.z <= 0.0 {
        return None;
    }
    // The tangent circle: centre c (1 - r^2/d^2), radius r sqrt(1 - r^2/d^2), normal to c.
    let k = 1.0 - (s.radius / d).powi(2);
    let (centre, rho) = (c * k, s.radius * k.sqrt());
    let axis = c / d;
    let e1 = axis
        .cross(&Vector3::y())
        .try_normalize(1e-12)
        .or_else(|| axis.cross(&Vector3::x()).try_normalize(1e-12))?;
    let e2 = axis.cross(&e1);
    let pts: Option<Vec<_>> = (0..64)
        .map(|i| {
            let t = i as f64 / 64.0 * std::f64::consts::TAU;
            cam.project(&Point3::from(centre + (e1 * t.cos() + e2 * t.sin()) * rho))
        })
        .collect();
    // The circle through the projected tangent points: its sigmas are not the sphere's (the
    // 3D sphere is known), and its RMS says how far the perspective ellipse is from a circle.
    let mut o = outline::fit_circle(&pts?)?;
    o.detected = false;
    o.sigma_centre_px = 0.0;
    o.sigma_radius_px = 0.0;
    Some(o)
}

/// The outlines of every sphere: given (`centre_px`, `radius_px`), projected from its place
/// (`at`, with the camera and the board pose), or detected left to right.
fn outlines(inp: &SpheresInput) -> Result<Vec<Outline>, CalibError> {
    let (w, h) = inp.size;
    let placed: Vec<Option<Outline>> = inp
        .specs
        .iter()
        .map(|s| {
            if s.centre_px.is_some() {
                return None;
            }
            projected_outline(inp.camera?, &placed_sphere(inp, s)?)
        })
        .collect();
    let wanted = inp.specs.iter().zip(&placed).filter(|(s, p)| s.centre_px.is_none() && p.is_none()).count();
    let mut detected = if wanted == 0 {
        Vec::new()
    } else {
        let (path, img) = match &inp.ambient {
            Some((p, img)) => (p.clone(), img.clone()),
            None => {
                let mut mx = vec![0f32; w * h];
                for (_, im) in inp.photos {
                    for (m, v) in mx.iter_mut().zip(im) {
                        *m = m.max(*v);
                    }
                }
                let p = inp.photos.first().map_or_else(PathBuf::new, |(p, _)| p.with_file_name("*"));
                (p, mx)
            }
        };
        if img.len() != w * h {
            return Err(file_err(&path, format!("is not {w}x{h} as the other photos")));
        }
        detect_outlines(&img, w, h, wanted)
            .map_err(|e| file_err(&path, format!("sphere outlines: {e} (give centre_px and radius_px)")))?
    }
    .into_iter();
    let mut out = Vec::with_capacity(inp.specs.len());
    for (k, (s, p)) in inp.specs.iter().zip(placed).enumerate() {
        let o = match (s.centre_px, s.radius_px, p) {
            (Some(c), Some(r), _) => Outline::given(c, r),
            (_, _, Some(p)) => p,
            _ => {
                detected.next().ok_or_else(|| CalibError::Underdetermined("sphere outline missing".into()))?
            }
        };
        let [cx, cy] = o.centre_px;
        let r = o.radius_px;
        if cx - r < -0.5 || cy - r < -0.5 || cx + r > w as f64 - 0.5 || cy + r > h as f64 - 0.5 {
            return Err(CalibError::Underdetermined(format!(
                "[[lights.spheres]] #{}: the sphere is out of the frame: its outline (centre [{cx:.1}, {cy:.1}] \
                 px, radius {r:.1} px) is cut by the {w} x {h} image's border",
                k + 1
            )));
        }
        out.push(o);
    }
    Ok(out)
}

/// The 3D sphere of each outline (perspective only).
fn spheres_3d(inp: &SpheresInput, outlines: &[Outline]) -> Result<Vec<Option<Sphere3>>, CalibError> {
    let Some(cam) = inp.camera else { return Ok(vec![None; outlines.len()]) };
    inp.specs
        .iter()
        .zip(outlines)
        .enumerate()
        .map(|(k, (s, o))| {
            if let Some(placed) = placed_sphere(inp, s) {
                return Ok(Some(placed));
            }
            let radius = s.radius_m.unwrap_or(1.0);
            solve::sphere_from_outline(cam, o, radius).map(Some).ok_or_else(|| {
                CalibError::Solve(format!("[[lights.spheres]] #{}: its outline gives no sphere", k + 1))
            })
        })
        .collect()
}

/// Angle sigma, radians, of a sphere's direction: the highlight and the outline each moved
/// by their sigmas along x and y (and the radius by its own), changes added in quadrature.
fn direction_sigma(view: View, o: &Outline, s: Option<&Sphere3>, h: &Highlight, l: &Vector3<f64>) -> f64 {
    let mut var = 0.0;
    let mut add = |o2: &Outline, px: [f64; 2]| {
        if let Some(l2) = reflect(view, o2, s, px) {
            var += l2.angle(l).powi(2);
        }
    };
    for (du, dv) in [(1.0, 0.0), (0.0, 1.0)] {
        add(o, [h.pos_px[0] + du * h.sigma_px, h.pos_px[1] + dv * h.sigma_px]);
        let mut o2 = o.clone();
        o2.centre_px = [o.centre_px[0] + du * o.sigma_centre_px, o.centre_px[1] + dv * o.sigma_centre_px];
        add(&o2, h.pos_px);
    }
    let mut o2 = o.clone();
    o2.radius_px += o.sigma_radius_px;
    add(&o2, h.pos_px);
    var.sqrt()
}

/// Calibrates every light from its photo's highlights (see the module doc).
pub fn calibrate_spheres(inp: &SpheresInput) -> Result<SpheresCalibration, CalibError> {
    let (w, h) = inp.size;
    if inp.kind == LightKind::Point && inp.camera.is_none() {
        return Err(CalibError::Underdetermined(
            "point lights from spheres need a camera model ([camera] or calib/)".into(),
        ));
    }
    let mut warnings = Vec::new();
    let orthographic = inp.camera.is_none();
    if orthographic {
        warnings.push(
            "no camera model: the spheres are seen as through an orthographic camera (a far camera with a long lens)"
                .to_string(),
        );
    }
    let view = inp.camera.map_or(View::Orthographic, View::Perspective);
    let outlines = outlines(inp)?;
    let spheres = spheres_3d(inp, &outlines)?;
    let mut lights = Vec::with_capacity(inp.photos.len());
    for (path, img) in inp.photos {
        if img.len() != w * h {
            return Err(file_err(path, format!("is not {w}x{h}")));
        }
        // Candidates per sphere with their mirror directions.
        let mut cands: Vec<Vec<(Highlight, Vector3<f64>)>> = Vec::with_capacity(outlines.len());
        for (k, (o, s)) in outlines.iter().zip(&spheres).enumerate() {
            let hs = match find_highlights(img, w, h, o) {
                Ok(hs) => hs,
                Err(e) => {
                    warnings.push(format!("{}: sphere #{}: {e}", path.display(), k + 1));
                    Vec::new()
                }
            };
            cands.push(
                hs.into_iter()
                    .take(MAX_CANDIDATES)
                    .filter_map(|hl| reflect(view, o, s.as_ref(), hl.pos_px).map(|l| (hl, l)))
                    .collect(),
            );
        }
        let used = cands.iter().filter(|c| !c.is_empty()).count();
        let need = if inp.kind == LightKind::Point { 2 } else { 1 };
        if used < need {
            return Err(file_err(
                path,
                format!(
                    "a highlight on {used} of {} sphere(s), {need} needed: no light found",
                    outlines.len()
                ),
            ));
        }
        let mut hits = Vec::new();
        for (k, c) in cands.iter().enumerate() {
            if c.is_empty() {
                continue;
            }
            let others: Vec<Vector3<f64>> = cands
                .iter()
                .enumerate()
                .filter(|(j, cj)| *j != k && !cj.is_empty())
                .map(|(_, cj)| cj[0].1)
                .collect();
            let pick = if others.is_empty() {
                0
            } else {
                let spread = |l: &Vector3<f64>| others.iter().map(|m| l.angle(m)).sum::<f64>();
                (0..c.len()).min_by(|&a, &b| spread(&c[a].1).total_cmp(&spread(&c[b].1))).unwrap_or(0)
            };
            let (hl, l) = &c[pick];
            let at = |hl: &Highlight| format!("[{:.1}, {:.1}] px", hl.pos_px[0], hl.pos_px[1]);
            if pick != 0 {
                warnings.push(format!(
                    "{}: sphere #{}: took the highlight at {} (strength {:.0} % of the strongest, at {}): its \
                     direction agrees best with the other spheres'",
                    path.display(),
                    k + 1,
                    at(hl),
                    100.0 * hl.strength / c[0].0.strength,
                    at(&c[0].0)
                ));
            } else if c.len() > 1 && c[1].0.strength >= EQUAL_STRENGTH * c[0].0.strength {
                warnings.push(format!(
                    "{}: sphere #{}: two equally strong highlights, at {} and {} (strength {:.0} %): took the \
                     first, the stronger{}",
                    path.display(),
                    k + 1,
                    at(&c[0].0),
                    at(&c[1].0),
                    100.0 * c[1].0.strength / c[0].0.strength,
                    if others.is_empty() { "; no other sphere to tell them apart" } else { "" }
                ));
            }
            let sigma = direction_sigma(view, &outlines[k], spheres[k].as_ref(), hl, l);
            hits.push(SphereHit {
                sphere: k,
                highlight: hl.clone(),
                direction_cam: (*l).into(),
                sigma_deg: sigma.to_degrees(),
                residual_px: 0.0,
                predicted_px: None,
            });
        }
        lights.push(solve_light(inp, view, &outlines, &spheres, path, hits)?);
    }
    if let Some(s2) = pool_point_sigmas(&mut lights) {
        tracing::info!(
            "spheres: highlight errors {:.2} times their own sigmas, pooled over the lights",
            s2.sqrt()
        );
    }
    let centres_cam = spheres.iter().map(|s| s.map(|s| s.centre_cam.into())).collect();
    Ok(SpheresCalibration { outlines, centres_cam, orthographic, lights, warnings })
}

/// Fewest degrees of freedom, summed over the lights, for [`pool_point_sigmas`].
const MIN_POOLED_DOF: usize = 4;
/// Least pooled variance factor: highlights located to better than a twentieth of their
/// own sigma are not believed.
const MIN_POOLED_VARIANCE: f64 = 0.05 * 0.05;

/// The point lights' covariances from the residuals of every light together: each light's
/// fit leaves one degree of freedom with two spheres, too few to scale its own covariance,
/// while the highlights of one rig share their quality. The factor is
/// `s^2 = sum chi2 / sum dof` over the lights; each covariance becomes the fit's own, for
/// the highlights' sigmas, times `s^2`. Returns `s^2`, or `None` (nothing changed) with
/// fewer than [`MIN_POOLED_DOF`] degrees of freedom.
fn pool_point_sigmas(lights: &mut [SphereLight]) -> Option<f64> {
    let (chi2, dof) =
        lights.iter().filter_map(|l| l.fit_unit).fold((0.0, 0usize), |(c, d), (_, c2, d2)| (c + c2, d + d2));
    if dof < MIN_POOLED_DOF || !chi2.is_finite() {
        return None;
    }
    let s2 = (chi2 / dof as f64).max(MIN_POOLED_VARIANCE);
    for l in lights.iter_mut() {
        if let Some((cov_unit, _, _)) = l.fit_unit {
            let cov = cov_unit * s2;
            l.cov_cam = Some(cov.transpose().into());
            l.sigma = cov.trace().max(0.0).sqrt();
        }
    }
    Some(s2)
}

/// Smallest direction sigma used as a weight, radians (a given outline has sigma 0 and a
/// floored highlight sigma 0.05 px: about 0.03 deg on a 100 px sphere).
const MIN_SIGMA_RAD: f64 = 1e-5;

fn solve_light(
    inp: &SpheresInput,
    view: View,
    outlines: &[Outline],
    spheres: &[Option<Sphere3>],
    path: &std::path::Path,
    mut hits: Vec<SphereHit>,
) -> Result<SphereLight, CalibError> {
    let residual = |hl: &Highlight, q: Option<[f64; 2]>| {
        q.map_or(f64::NAN, |q| (q[0] - hl.pos_px[0]).hypot(q[1] - hl.pos_px[1]))
    };
    match (inp.kind, inp.camera) {
        (LightKind::Point, Some(cam)) => {
            let obs: Vec<solve::PointObservation> = hits
                .iter()
                .filter_map(|hit| {
                    Some(solve::PointObservation {
                        outline: &outlines[hit.sphere],
                        sphere: spheres[hit.sphere]?,
                        highlight_px: hit.highlight.pos_px,
                        sigma_px: hit.highlight.sigma_px.max(outlines[hit.sphere].sigma_centre_px),
                    })
                })
                .collect();
            let fit = solve::fit_point(cam, &obs).ok_or_else(|| {
                file_err(path, "the point-light fit to the spheres' highlights failed".into())
            })?;
            for (hit, r) in hits.iter_mut().zip(&fit.residuals_px) {
                hit.residual_px = *r;
                if let Some(s) = &spheres[hit.sphere] {
                    hit.predicted_px =
                        solve::predict_point(cam, &outlines[hit.sphere], s, &fit.light_pos_cam);
                }
            }
            Ok(SphereLight {
                photo: path.to_path_buf(),
                direction_cam: None,
                position_cam: Some(fit.light_pos_cam.into()),
                cov_cam: Some(fit.cov_cam.transpose().into()),
                sigma: fit.cov_cam.trace().max(0.0).sqrt(),
                hits,
                fit_unit: Some((fit.cov_unit_cam, fit.chi2, fit.dof)),
            })
        }
        _ => {
            let mut sum = Vector3::zeros();
            let mut info = 0.0;
            for hit in &hits {
                let wgt = 1.0 / hit.sigma_deg.to_radians().max(MIN_SIGMA_RAD).powi(2);
                sum += Vector3::from(hit.direction_cam) * wgt;
                info += wgt;
            }
            let l = sum
                .try_normalize(1e-12)
                .ok_or_else(|| file_err(path, "the spheres' directions cancel".into()))?;
            let mut chi2 = 0.0;
            for hit in hits.iter_mut() {
                let k = hit.sphere;
                let q = predict_directional(view, &outlines[k], spheres[k].as_ref(), &l);
                hit.residual_px = residual(&hit.highlight, q);
                hit.predicted_px = q;
                chi2 += (Vector3::from(hit.direction_cam).angle(&l)
                    / hit.sigma_deg.to_radians().max(MIN_SIGMA_RAD))
                .powi(2);
            }
            // Two angles per sphere, two unknowns: the spread says more than the sigmas
            // when the spheres disagree beyond them.
            let dof = (2 * hits.len()).saturating_sub(2).max(1) as f64;
            let scale = if hits.len() > 1 { (chi2 / dof).max(1.0) } else { 1.0 };
            Ok(SphereLight {
                photo: path.to_path_buf(),
                direction_cam: Some(l.into()),
                position_cam: None,
                cov_cam: None,
                sigma: (scale / info).sqrt(),
                hits,
                fit_unit: None,
            })
        }
    }
}

/// [`calibrate_spheres`] on a capture's `lightcal/` photos (and `lightcal/spheres.<ext>`).
pub fn calibrate_capture(
    cap: &crate::capture::Capture,
    camera: Option<&CameraModel>,
    cam_from_board: Option<&Pose>,
) -> Result<SpheresCalibration, CalibError> {
    calibrate_capture_decoded(cap, camera, cam_from_board, &[])
}

/// [`calibrate_capture`] with `lightcal/` already decoded (linear grey, in its order), as the
/// rig calibration has it when pins are solved from the same photos; empty: decoded here.
pub fn calibrate_capture_decoded(
    cap: &crate::capture::Capture,
    camera: Option<&CameraModel>,
    cam_from_board: Option<&Pose>,
    lightcal: &[Vec<f32>],
) -> Result<SpheresCalibration, CalibError> {
    use rayon::prelude::*;
    let l = &cap.config.lights;
    if cap.lightcal.len() != cap.light_count() {
        return Err(CalibError::Underdetermined(format!(
            "[lights] method = \"spheres\" needs lightcal/ with one photo of the spheres per light ({} found, {} lights)",
            cap.lightcal.len(),
            cap.light_count()
        )));
    }
    let photos: Vec<(PathBuf, Vec<f32>)> = if lightcal.len() == cap.lightcal.len() {
        cap.lightcal.iter().zip(lightcal).map(|(im, g)| (im.path.clone(), g.clone())).collect()
    } else {
        cap.lightcal
            .par_iter()
            .map(|im| cap.load_grey(&im.path).map(|g| (im.path.clone(), g.data)))
            .collect::<Result<_, _>>()?
    };
    let ambient = cap.spheres_image().map(|p| cap.load_grey(&p).map(|g| (p, g.data))).transpose()?;
    let (w, h) = cap.image_size;
    calibrate_spheres(&SpheresInput {
        kind: l.kind,
        specs: &l.spheres,
        camera,
        cam_from_board,
        photos: &photos,
        ambient,
        size: (w as usize, h as usize),
    })
}

/// The rig's [`crate::calib::rig::LightCalibration`] of a sphere light (board frame too when
/// there is a board pose).
pub fn light_calibration(
    name: &str,
    sl: &SphereLight,
    cam_from_board: Option<&Pose>,
) -> crate::calib::rig::LightCalibration {
    use crate::rig::Light;
    let (light, board) = match (sl.position_cam, sl.direction_cam) {
        (Some(p), _) => (
            Light::Point { position: p },
            cam_from_board.map(|g| g.inverse_transform_point(&Point3::from(p)).coords),
        ),
        (None, d) => {
            let d = d.unwrap_or([0.0, 0.0, -1.0]);
            (
                Light::Directional { direction: d },
                cam_from_board.map(|g| g.inverse_transform_vector(&d.into())),
            )
        }
    };
    let cov_board = match (sl.cov_cam, cam_from_board) {
        (Some(c), Some(g)) => {
            let r = g.rotation.to_rotation_matrix().into_inner();
            let c = nalgebra::Matrix3::from(c).transpose();
            Some(r.transpose() * c * r)
        }
        _ => None,
    };
    // A sphere without a predicted highlight has no residual and is left out of the RMS.
    let whitened: Vec<f64> =
        sl.hits.iter().map(|h| h.residual_px / h.highlight.sigma_px).filter(|r| r.is_finite()).collect();
    let rms = whitened.iter().map(|r| r * r).sum::<f64>() / whitened.len().max(1) as f64;
    crate::calib::rig::LightCalibration {
        name: name.to_string(),
        light,
        board,
        sigma: sl.sigma,
        method: crate::capture::config::LightMethod::Spheres,
        residual: rms.sqrt(),
        shadows: Vec::new(),
        cov_board,
        with_shading: false,
    }
}
