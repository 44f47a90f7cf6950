//! Point and directional lights from the pins' shadows in `lightcal/` (`method = "pins"`,
//! and the pin half of `method = "spheres"` with `[[lights.pins]]`): one light per photo,
//! each from the ratio of its photo to the reference (the ground image, else the per-pixel
//! maximum of `lightcal/`), every light tried and the failures named together.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::capture::config::{LightKind, LightMethod};
use crate::capture::Capture;
use crate::geom::CameraModel;
use crate::ground::GroundSurface;
use crate::rig::Light;

use super::ground::GroundPose;
use super::lights::{calibrate_pin_light, ratio_image, PinLight};
use super::rig::{board_centre_of, cap_err, note, LightCalibration};
use super::CalibError;

/// The pin light of every `lightcal/` photo (decoded in `lightcal`), board pose `g`, the
/// shadows on the known ground `surface` when there is one (else on the board plane). One
/// entry per light, in order: its calibration, or why its pins could not give one (the
/// photo named). A configuration that no light can use is the outer error.
pub(super) fn pin_lights(
    cap: &Capture,
    camera: &CameraModel,
    g: &GroundPose,
    surface: Option<&GroundSurface>,
    lightcal: &[Vec<f32>],
    ground_img: Option<&crate::capture::ImageF32>,
    notes: &mut Vec<String>,
) -> Result<Vec<Result<LightCalibration, String>>, CalibError> {
    let cfg = &cap.config;
    let l = &cfg.lights;
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut lights = Vec::with_capacity(cap.light_count());
    if l.pins.is_empty() {
        return Err(CalibError::BadBoard("[lights] method = \"pins\" but no [[lights.pins]]".into()));
    }
    if lightcal.len() != cap.light_count() {
        return Err(CalibError::Underdetermined("[lights] method = \"pins\" needs lightcal/".into()));
    }
    let dark = cap.dark.as_ref().map(|p| cap.load_grey(p).map(|g| g.data).map_err(cap_err)).transpose()?;
    let reference: Vec<f32> = match ground_img {
        Some(gi) => gi.data.clone(),
        None => {
            let mut mx = vec![0f32; w * h];
            for im in lightcal {
                for (m, v) in mx.iter_mut().zip(im) {
                    *m = m.max(*v);
                }
            }
            mx
        }
    };
    let board_centre = cfg.board.as_ref().map_or(Vector3::zeros(), board_centre_of);
    let solved: Vec<Result<(LightCalibration, Vec<String>), String>> = cap
        .light_names
        .par_iter()
        .zip(lightcal.par_iter())
        .zip(cap.lightcal.par_iter())
        .map(|((name, lc), lc_im)| {
            let q = ratio_image(lc, &reference, dark.as_deref(), w, h);
            let pl = calibrate_pin_light(l.kind, camera, &g.cam_from_board, &q, &l.pins, surface)
                .map_err(|e| format!("{}: {e}", lc_im.path.display()))?;
            let (light, sigma) = match l.kind {
                LightKind::Point => (
                    Light::Point { position: pl.board.into() }.transformed(&g.cam_from_board),
                    pl.cov_board.trace().max(0.0).sqrt(),
                ),
                LightKind::Directional => (
                    Light::Directional { direction: pl.board.into() }.transformed(&g.cam_from_board),
                    pl.cov_board.trace().max(0.0).sqrt(),
                ),
            };
            let range_note = range_unobservable(l.kind, &pl, board_centre);
            let warnings: Vec<String> = pl.warning.iter().cloned().chain(range_note).collect();
            let lc = LightCalibration {
                name: name.clone(),
                light,
                board: Some(pl.board),
                sigma,
                method: LightMethod::Pins,
                residual: pl.residual,
                shadows: pl.shadows,
                cov_board: Some(pl.cov_board),
                with_shading: false,
            };
            Ok((lc, warnings))
        })
        .collect();
    for (s, lc_im) in solved.into_iter().zip(&cap.lightcal) {
        lights.push(s.map(|(lc, warnings)| {
            for w in warnings {
                note(notes, format!("{}: {w}", lc_im.path.display()));
            }
            if lc.shadows.len() < l.pins.len() {
                let seen: Vec<usize> = lc.shadows.iter().map(|s| s.pin).collect();
                note(
                    notes,
                    format!(
                        "{}: {} of {} pin shadows used (pins {seen:?})",
                        lc_im.path.display(),
                        lc.shadows.len(),
                        l.pins.len()
                    ),
                );
            }
            lc
        }));
    }
    Ok(lights)
}

/// Every light of [`pin_lights`], or the error that names all that failed, with their reasons.
pub(super) fn all_pin_lights(
    solved: Vec<Result<LightCalibration, String>>,
) -> Result<Vec<LightCalibration>, CalibError> {
    let total = solved.len();
    let (ok, failed): (Vec<_>, Vec<_>) = solved.into_iter().partition(Result::is_ok);
    if !failed.is_empty() {
        let reasons: Vec<String> = failed.into_iter().filter_map(Result::err).collect();
        return Err(CalibError::Solve(format!(
            "{} of {total} pin lights could not be calibrated: {}",
            reasons.len(),
            reasons.join("; ")
        )));
    }
    Ok(ok.into_iter().filter_map(Result::ok).collect())
}

/// Sigma of a pin light's distance from the board centre, as a share of that distance, above
/// which the distance counts as not observed: far lights cast nearly parallel shadows, whose
/// meeting point (the light's foot) then runs off along them.
const RANGE_UNOBSERVED: f64 = 0.25;

/// A warning when a point light's distance is not observed by its pin shadows.
fn range_unobservable(kind: LightKind, pl: &PinLight, centre: Vector3<f64>) -> Option<String> {
    if kind != LightKind::Point {
        return None;
    }
    let ray = pl.board - centre;
    let dist = ray.norm();
    let u = ray.try_normalize(1e-12)?;
    let sigma = (u.transpose() * pl.cov_board * u)[(0, 0)].max(0.0).sqrt();
    (sigma > RANGE_UNOBSERVED * dist).then(|| {
        format!(
            "light distance not observed by the pins (sigma {:.0} % of its {dist:.2} m): nearly \
             parallel shadows; use the light as a direction, or calibrate it closer",
            100.0 * sigma / dist
        )
    })
}
