//! Lights from the pins and the board's shading together: a light whose pins fail taken
//! from the shading, the cross-check of the two, and the weak-pin rule that merges them
//! (docs/calib.md, "A light whose pins fail is taken from the shading" and the weak-pin rule).

use nalgebra::{Matrix3, Vector3};

use crate::capture::config::{LightKind, LightMethod};
use crate::capture::Capture;
use crate::geom::{CameraModel, Pose};
use crate::rig::Light;

use super::ground::GroundPose;
use super::rig::{board_centre_of, note, CombineShading, LightCalibration, RigOptions};
use super::CalibError;

/// The pin lights of `solved`, with each light whose pins failed taken from the board's
/// shading alone, with a warning naming its photo: a point light over a board whose shading
/// fit the cross-check already makes (median 1.0-1.4 % of the light's distance on the
/// captures of docs/calib.md, against the pins' 0.3 %), where the failure would otherwise
/// stop the whole calibration. Its covariance carries the shading's shared scale
/// ([`SHADING_SCALE_SHARE`]). Without a board, for directional lights, or when the shading
/// fit fails too, the failures are the error, both reasons given.
pub(super) fn failed_pins_from_shading(
    shading: Option<&ShadingFits>,
    cap: &Capture,
    g: &GroundPose,
    solved: Vec<Result<LightCalibration, String>>,
    notes: &mut Vec<String>,
) -> Result<Vec<LightCalibration>, CalibError> {
    let (Some(shading), Some(board)) = (shading, cap.config.board.as_ref()) else {
        return super::rig_pins::all_pin_lights(solved);
    };
    if solved.iter().all(Result::is_ok) {
        return super::rig_pins::all_pin_lights(solved);
    }
    let fits = match shading {
        // One fit per light; were it not so, a zip below would drop lights.
        Ok((fits, _)) if fits.len() != solved.len() => return super::rig_pins::all_pin_lights(solved),
        Ok((fits, _)) => fits,
        Err(e) => {
            let cannot = |why: String| format!("{why}; the board's shading cannot stand in: {e}");
            return super::rig_pins::all_pin_lights(solved.into_iter().map(|s| s.map_err(cannot)).collect());
        }
    };
    let centre = board_centre_of(board);
    let mut lights = Vec::with_capacity(solved.len());
    for ((s, f), name) in solved.into_iter().zip(fits).zip(&cap.light_names) {
        let why = match s {
            Ok(lc) => {
                lights.push(Ok(lc));
                continue;
            }
            Err(why) => why,
        };
        let dist = (f.pos_board - centre).norm();
        let u = (f.pos_board - centre).try_normalize(1e-12).unwrap_or_else(Vector3::z);
        let cov = with_shared_scale(f, &u, dist);
        let sigma = cov.trace().max(0.0).sqrt();
        let share = sigma / dist.max(1e-9);
        // A NaN share (a degenerate fit) is refused too.
        if share.is_nan() || share > STAND_IN_MAX_SHARE {
            lights.push(Err(format!(
                "{why}; the board's shading cannot stand in: its fit's sigma is {:.1} % of the light's \
                 distance (at most {:.0} %)",
                100.0 * share,
                100.0 * STAND_IN_MAX_SHARE
            )));
            continue;
        }
        note(
            notes,
            format!(
                "{why}; this light is taken from the board's shading alone (sigma {:.1} mm, {:.1} % of \
                 its distance)",
                sigma * 1e3,
                100.0 * share
            ),
        );
        lights.push(Ok(LightCalibration {
            name: name.clone(),
            light: Light::Point { position: f.pos_board.into() }.transformed(&g.cam_from_board),
            board: Some(f.pos_board),
            sigma,
            method: LightMethod::Shading,
            residual: f.residual,
            shadows: Vec::new(),
            cov_board: Some(cov),
            with_shading: false,
        }));
    }
    super::rig_pins::all_pin_lights(lights)
}

/// Largest sigma of a shading fit standing in for a failed pin light, as a share of the
/// light's distance (the shared-scale term included). Lit `lightcal/` photos fit at 1.1-1.6 %
/// (fixtures/chair, a seed-3 render of it, rig-chair; fixtures/knot's eight lights 2.6-3.5 %),
/// a photo with no lamp in it (fixtures/chair's room light only) at 9.5 %.
pub(super) const STAND_IN_MAX_SHARE: f64 = 0.05;

/// Point pin lights cross-checked with their shading fit on a board, the weak ones combined
/// with it ([`combine_weak_pin_lights`]); directional lights and captures without a board
/// are left alone.
pub(super) fn pins_with_shading(
    shading: Option<ShadingFits>,
    cap: &Capture,
    g: &GroundPose,
    opts: &RigOptions,
    pins: &mut [LightCalibration],
    notes: &mut Vec<String>,
) {
    let l = &cap.config.lights;
    let (Some(shading), Some(board)) = (shading, cap.config.board.as_ref()) else { return };
    if let Some(fits) = shading_cross_check(shading, board, pins, notes) {
        combine_weak_pin_lights(opts.combine_shading, pins, &fits, &l.pins, &g.cam_from_board, board, notes);
    }
}

/// The board's shading fit of every `lightcal/` photo ([`super::shading::fit_capture`]), with
/// the images it used, or why it failed.
pub(super) type ShadingFits =
    Result<(Vec<super::shading::ShadingFit>, super::shading::ShadingSource), CalibError>;

/// The shading fit of a capture of point lights over a board; `None` for directional lights or
/// without a board, where the board's shading does not place a light.
pub(super) fn board_shading_fits(
    cap: &Capture,
    camera: &CameraModel,
    g: &GroundPose,
    opts: &RigOptions,
) -> Option<ShadingFits> {
    let (LightKind::Point, Some(board)) = (cap.config.lights.kind, cap.config.board.as_ref()) else {
        return None;
    };
    Some(super::shading::fit_capture(cap, camera, &g.cam_from_board, board, &opts.shading))
}

/// A shading fit's covariance with the shared scale's radial sigma ([`SHADING_SCALE_SHARE`]
/// of `dist`) along `u`, the unit direction from the board centre.
pub(super) fn with_shared_scale(
    f: &super::shading::ShadingFit,
    u: &Vector3<f64>,
    dist: f64,
) -> nalgebra::Matrix3<f64> {
    f.cov_board + u * u.transpose() * (SHADING_SCALE_SHARE * dist).powi(2)
}

/// Notes how far the shading fit of each light lies from its pin fit, as a share of the
/// light's distance to the board centre (the two methods share no input but the board pose).
pub(super) fn shading_cross_check(
    shading: ShadingFits,
    board: &crate::capture::config::BoardSpec,
    lights: &[LightCalibration],
    notes: &mut Vec<String>,
) -> Option<Vec<super::shading::ShadingFit>> {
    match shading {
        Ok((fits, source)) => {
            let centre = board_centre_of(board);
            let mut parts = Vec::new();
            let mut rel = Vec::new();
            for (lc, f) in lights.iter().zip(&fits) {
                let (Some(p), LightMethod::Pins) = (lc.board, lc.method) else { continue };
                let d = (f.pos_board - p).norm();
                let r = d / (p - centre).norm().max(1e-9);
                rel.push(r);
                parts.push(format!("{} {:.1} mm", lc.name, d * 1e3));
            }
            rel.sort_by(f64::total_cmp);
            if let (Some(med), Some(worst)) = (rel.get(rel.len() / 2), rel.last()) {
                note(
                    notes,
                    format!(
                        "cross-check: shading ({source:?} images) vs pins: median {:.1} %, worst {:.1} % of \
                         the light distance ({})",
                        med * 100.0,
                        worst * 100.0,
                        parts.join(", ")
                    ),
                );
            }
            Some(fits)
        }
        Err(e) => {
            note(notes, format!("cross-check: shading not possible: {e}"));
            None
        }
    }
}

/// Sigma of a pin light's position, as a share of its distance to the board centre, above
/// which [`combine_weak_pin_lights`] combines it with its shading fit. rig-chair's pin lights
/// are at 0.4-2.6 % (none combined); a light high on the camera's side, whose pin shadows lie
/// under the pins' own images, reaches 4-17 % (synthetic 512^2, seeds 1 and 6).
pub const WEAK_PIN_SHARE: f64 = 0.015;
/// Radial sigma added to a shading fit's covariance, as a share of the light's distance: the
/// scale shared by all lights moves them all toward or away from the board together, which
/// the per-light covariance does not show (distance errors measured: rig-chair median 1.0 %,
/// the rig renderer's captures 0.2-1.4 %, docs/calib.md).
pub(super) const SHADING_SCALE_SHARE: f64 = 0.01;
/// Squared Mahalanobis distance between the pin and shading fits (3 degrees of freedom, 99 %)
/// above which they disagree and the pin fit is kept alone.
pub(crate) const COMBINE_CHI2: f64 = 11.34;
/// Halvings of `k` in [`one_tip_with_shading`]: 2^-30, far below what moves a light.
const BISECTIONS: usize = 30;

/// Squared Mahalanobis distance between two position fits under the sum of their
/// covariances; `None` when that sum is singular.
pub(crate) fn mahalanobis2(
    xa: &Vector3<f64>,
    ca: &Matrix3<f64>,
    xb: &Vector3<f64>,
    cb: &Matrix3<f64>,
) -> Option<f64> {
    let d = xb - xa;
    Some((d.transpose() * (ca + cb).try_inverse()? * d)[(0, 0)])
}

/// The information-weighted mean of two position fits given by their information matrices,
/// `x = C (Ia xa + Ib xb)` with covariance `C = (Ia + Ib)^-1`; `None` when singular or not
/// finite.
pub(crate) fn information_mean(
    ia: &Matrix3<f64>,
    xa: &Vector3<f64>,
    ib: &Matrix3<f64>,
    xb: &Vector3<f64>,
) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    let c = (ia + ib).try_inverse()?;
    let x = c * (ia * xa + ib * xb);
    x.iter().all(|v| v.is_finite()).then_some((x, c))
}

/// Combines each weak pin light with the shading fit of the same `lightcal/` image.
///
/// The two share no input but the board pose: the pins see shadow lines and tips, the
/// shading sees the falloff of the lamp's light over the white squares. A pin fit is weak
/// when a pin's shadow was not found (a light high on the camera's side puts a short shadow
/// under its pin's own image) or its sigma exceeds [`WEAK_PIN_SHARE`] of the light's distance;
/// then, when the two agree (squared Mahalanobis distance of their difference under the sum of
/// their covariances at most [`COMBINE_CHI2`]), the light becomes their information-weighted
/// mean `C (Cp^-1 xp + Cs^-1 xs)`, `C = (Cp^-1 + Cs^-1)^-1`, with covariance `C`. Lights whose
/// pin fit is strong are left alone: shading's shared scale carries a common error of about
/// 1 % (docs/calib.md) that its per-light covariance does not show.
pub fn combine_weak_pin_lights(
    mode: CombineShading,
    lights: &mut [LightCalibration],
    fits: &[super::shading::ShadingFit],
    pins: &[crate::capture::config::PinSpec],
    cam_from_board: &Pose,
    board: &crate::capture::config::BoardSpec,
    notes: &mut Vec<String>,
) {
    if mode == CombineShading::Off {
        return;
    }
    let centre = board_centre_of(board);
    for (lc, f) in lights.iter_mut().zip(fits) {
        if lc.method != LightMethod::Pins {
            continue;
        }
        let (Some(xp), Some(cp), Light::Point { .. }) = (lc.board, lc.cov_board, lc.light) else { continue };
        let dist = (xp - centre).norm();
        let tips = lc.shadows.iter().filter(|s| s.s_tip_m.is_some()).count();
        let weak = lc.shadows.len() < pins.len() || tips < pins.len() || lc.sigma > WEAK_PIN_SHARE * dist;
        if !weak && mode != CombineShading::All {
            continue;
        }
        let Some(u) = (f.pos_board - centre).try_normalize(1e-12) else { continue };
        let cs = with_shared_scale(f, &u, dist);
        let Some(m2) = mahalanobis2(&xp, &cp, &f.pos_board, &cs) else { continue };
        if !m2.is_finite() || m2 > COMBINE_CHI2 {
            if tips == 1 && lc.shadows.len() >= 2 {
                if let Some((x, c, k)) = one_tip_with_shading(&xp, &cp, &f.pos_board, &cs) {
                    note(
                        notes,
                        format!(
                            "{}: its one pin tip disagrees with the shading fit (Mahalanobis {:.1}): \
                             foot from the {} pin lines, height from the shading and {:.1} % of the \
                             tip's information; moved {:.1} mm",
                            lc.name,
                            m2.sqrt(),
                            lc.shadows.len(),
                            100.0 * k,
                            (x - xp).norm() * 1e3
                        ),
                    );
                    set_with_shading(lc, x, c, cam_from_board);
                    continue;
                }
            }
            note(
                notes,
                format!(
                    "{}: weak pin fit not combined with shading: they disagree (Mahalanobis {:.1})",
                    lc.name,
                    m2.sqrt()
                ),
            );
            continue;
        }
        let (Some(ip), Some(is)) = (cp.try_inverse(), cs.try_inverse()) else { continue };
        let Some((x, c)) = information_mean(&ip, &xp, &is, &f.pos_board).filter(|(x, _)| x.z > 0.0) else {
            continue;
        };
        note(
            notes,
            format!(
                "{}: weak pin fit (sigma {:.1} % of its distance, {} of {} pin shadows) combined with \
                 its shading fit; moved {:.1} mm",
                lc.name,
                100.0 * lc.sigma / dist.max(1e-9),
                lc.shadows.len(),
                pins.len(),
                (x - xp).norm() * 1e3
            ),
        );
        set_with_shading(lc, x, c, cam_from_board);
    }
}

/// Makes `lc` the point light at `x` (board frame) with covariance `c`, from pins and shading.
pub(super) fn set_with_shading(
    lc: &mut LightCalibration,
    x: Vector3<f64>,
    c: Matrix3<f64>,
    cam_from_board: &Pose,
) {
    lc.board = Some(x);
    lc.cov_board = Some(c);
    lc.sigma = c.trace().max(0.0).sqrt();
    lc.light = Light::Point { position: x.into() }.transformed(cam_from_board);
    lc.with_shading = true;
}

/// A point light from a pin fit whose height rests on one tip, and the shading fit it
/// disagrees with. Nothing checks that one tip (a shadow's end found short or long, as over a
/// bump that casts its own shadow), while the two or more lines fix the foot and agree with
/// each other. So the pin fit's information about board x y (its marginal covariance there)
/// is kept whole, and what it holds beyond that (the tip's height) is scaled by the largest
/// `k` in [0, 1] at which the two fits pass the combine test (squared Mahalanobis distance
/// [`COMBINE_CHI2`]); the light is the information-weighted mean of the shading fit and that
/// scaled pin fit, and `k` is returned with it. The result is continuous in the data: a tip
/// just over the test is nearly combined in full, a gross one hardly at all (in one dimension
/// the height moves from the shading's toward the tip's by `sigma_s^2 COMBINE_CHI2 / delta`
/// for a disagreement `delta`). Measured (`umbra synth chair|knot --size 256x192 --lights 16
/// --seed N --ground-bumps 10`, the three lights of the twelve bumpy renders that take this
/// path, error in % of the distance, `k` = 0 against this): chair seed 4 light 000 1.25 ->
/// 0.35, knot seed 2 light 000 1.47 -> 1.21, knot seed 5 light 000 0.62 -> 0.31.
pub(super) fn one_tip_with_shading(
    xp: &Vector3<f64>,
    cp: &Matrix3<f64>,
    xs: &Vector3<f64>,
    cs: &Matrix3<f64>,
) -> Option<(Vector3<f64>, Matrix3<f64>, f64)> {
    let ixy = cp.fixed_view::<2, 2>(0, 0).into_owned().try_inverse()?;
    let mut foot = Matrix3::zeros();
    foot.fixed_view_mut::<2, 2>(0, 0).copy_from(&ixy);
    let is = cs.try_inverse()?;
    let full = cp.try_inverse()?;
    let diff = xs - xp;
    // Squared Mahalanobis distance of the two fits with the pin fit's information beyond its
    // foot scaled by `k` (Woodbury: the scaled information may be singular).
    let m2 = |k: f64| -> Option<f64> {
        let inner = (foot + (full - foot) * k + is).try_inverse()?;
        Some((diff.transpose() * (is - is * inner * is) * diff)[(0, 0)])
    };
    // m2 falls as k does; the largest k at which the fits agree, by bisection.
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    if m2(0.0)? < COMBINE_CHI2 {
        for _ in 0..BISECTIONS {
            let mid = 0.5 * (lo + hi);
            if m2(mid)? > COMBINE_CHI2 {
                hi = mid;
            } else {
                lo = mid;
            }
        }
    }
    let (x, c) = information_mean(&(foot + (full - foot) * lo), xp, &is, xs)?;
    (x.z > 0.0).then_some((x, c, lo))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The squared Mahalanobis distance of the pin fit (information beyond the foot scaled
    /// by `k`) and the shading fit, computed with plain covariances (`k` > 0).
    fn m2_plain(xp: &Vector3<f64>, cp: &Matrix3<f64>, xs: &Vector3<f64>, cs: &Matrix3<f64>, k: f64) -> f64 {
        let full = cp.try_inverse().unwrap();
        let mut foot = Matrix3::zeros();
        foot.fixed_view_mut::<2, 2>(0, 0)
            .copy_from(&cp.fixed_view::<2, 2>(0, 0).into_owned().try_inverse().unwrap());
        let ck = (foot + (full - foot) * k).try_inverse().unwrap();
        let d = xs - xp;
        (d.transpose() * (ck + cs).try_inverse().unwrap() * d)[(0, 0)]
    }

    #[test]
    fn one_tip_keeps_the_share_of_its_height_that_agrees() {
        // A pin fit with correlated x z (a line's tip moves the light along the line) and a
        // shading fit of 3 mm sigma, 0.5 m up.
        let xs = Vector3::new(0.10, 0.05, 0.50);
        let cs = Matrix3::identity() * 0.003f64.powi(2);
        let cp = Matrix3::new(4e-6, 0.0, 3e-6, 0.0, 4e-6, 0.0, 3e-6, 0.0, 9e-6);
        // Height a little over the test (m2 13.0 against 11.34 at k = 1): nearly all of the
        // tip's information is kept, and the fits then sit exactly at the test.
        let near = xs + Vector3::new(0.0, 0.0, -0.015);
        let (x, _, k) = one_tip_with_shading(&near, &cp, &xs, &cs).unwrap();
        assert!(m2_plain(&near, &cp, &xs, &cs, 1.0) > COMBINE_CHI2);
        assert!(k > 0.5 && k < 1.0, "k {k}");
        assert!((m2_plain(&near, &cp, &xs, &cs, k) - COMBINE_CHI2).abs() < 1e-6);
        assert!(x.z < xs.z - 0.004, "{x:?}");
        // A tip 10 cm off: hardly any of it is kept, and the height is the shading's but for
        // sigma_s^2 chi2 / delta (1 mm here) toward the tip.
        let far = xs + Vector3::new(0.0, 0.0, -0.1);
        let (x, c, k) = one_tip_with_shading(&far, &cp, &xs, &cs).unwrap();
        assert!(k < 0.01, "k {k}");
        let shift = cs[(2, 2)] * COMBINE_CHI2 / 0.1;
        assert!((xs.z - x.z - shift).abs() < 0.2 * shift, "{x:?} shift {shift}");
        // The foot stays the pins' (here it agrees with the shading's) but for what the pin
        // fit's x z correlation carries over from the height (0.24 mm), and the sigma is
        // below the shading's alone.
        assert!((x.xy() - xs.xy()).norm() < 5e-4, "{x:?}");
        assert!(c.trace() < cs.trace());
    }
}
