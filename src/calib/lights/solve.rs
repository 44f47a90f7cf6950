//! One light from its pins' shadow lines and tips: least squares with a covariance.
//!
//! **Point light** `L` (board frame): residuals, each over its sigma,
//! - angle: `phi_k - atan2(P_k,y - Ly, P_k,x - Lx)`;
//! - tip: `s_tip,k - (h_k - z_k) |P_k - F| / (Lz - h_k)` (the tip's shadow is on the ray
//!   from `L` through the pin tip, where it meets the ground at height `z_k`: 0 on the board
//!   plane, the known surface's height under the tip otherwise, [`PinShadow::ground_z_at`]).
//!
//! The lines alone fix `F`; the tips fix the height. Initial `F` from the linear
//! intersection of the lines, `Lz = h + h |P - F| / s_tip` averaged; then Gauss-Newton with
//! damping on the numerical Jacobian (three unknowns, a handful of residuals). Covariance
//! `(J^T J)^-1`, scaled by the reduced chi-square when it exceeds one. When the shadows are
//! inconsistent (reduced chi-square above [`INCONSISTENT_CHI2`], typically a tip cut short)
//! the linearisation says nothing about the error, and with two or three pins nothing says
//! which tip is wrong: the covariance gets `sum_k (L_-k - L)(L_-k - L)^T` added, `L_-k` the
//! fit without tip `k`, and the light carries a warning. (Far lights: the lines meet at a
//! small angle, so such a tip moves the light by metres; the sweep in docs/stability.md.)
//!
//! **Directional light** `d = (cos e cos a, cos e sin a, sin e)` toward the light: angle
//! residual `phi_k - atan2(-dy, -dx)`, tip residual `s_tip,k - (h_k - z_k) cot e`.

use nalgebra::{Matrix2, Vector2, Vector3};

use crate::capture::config::{LightKind, PinSpec};

use super::shadow::{PinShadow, TIP_HALF_CHORD};
use crate::calib::CalibError;

/// One light from pins.
#[derive(Clone, Debug)]
pub struct PinLight {
    /// Position (point) or unit direction toward the light (directional), board frame.
    pub board: Vector3<f64>,
    /// Covariance of `board` (for directional lights, of the unit vector).
    pub cov_board: nalgebra::Matrix3<f64>,
    /// RMS of the whitened residuals.
    pub residual: f64,
    /// The shadows used.
    pub shadows: Vec<PinShadow>,
    /// Why the result is less trustworthy than its residual suggests, when it is.
    pub warning: Option<String>,
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI
}

/// Whitened residuals of a point light `l` (board frame).
fn point_residuals(l: &Vector3<f64>, pins: &[PinSpec], sh: &[PinShadow]) -> Vec<f64> {
    let mut r = Vec::with_capacity(2 * sh.len());
    for s in sh {
        let pin = &pins[s.pin];
        let dp = Vector2::new(pin.at[0] - l.x, pin.at[1] - l.y);
        r.push(wrap(s.phi - dp.y.atan2(dp.x)) / s.sigma_phi);
        if let Some(st) = s.s_tip_m {
            let den = (l.z - pin.height).max(1e-6);
            r.push((st - (pin.height - s.ground_z_at(st)) * dp.norm() / den) / s.sigma_s_m);
        }
    }
    r
}

fn dir_from(az: f64, el: f64) -> Vector3<f64> {
    Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
}

fn dir_residuals(x: &[f64], pins: &[PinSpec], sh: &[PinShadow]) -> Vec<f64> {
    let d = dir_from(x[0], x[1]);
    let mut r = Vec::with_capacity(2 * sh.len());
    for s in sh {
        r.push(wrap(s.phi - (-d.y).atan2(-d.x)) / s.sigma_phi);
        if let Some(st) = s.s_tip_m {
            let cot = d.xy().norm() / d.z.max(1e-6);
            r.push((st - (pins[s.pin].height - s.ground_z_at(st)) * cot) / s.sigma_s_m);
        }
    }
    r
}

/// Levenberg-Marquardt ([`crate::calib::lm::damped`]) on a numerical Jacobian; returns the solution,
/// `(J^T J)^-1` and the final residuals.
fn gauss_newton<const N: usize>(
    x0: [f64; N],
    f: impl Fn(&[f64; N]) -> Vec<f64>,
) -> Option<([f64; N], nalgebra::DMatrix<f64>, Vec<f64>)> {
    let r0 = f(&x0);
    let cost: f64 = r0.iter().map(|v| v * v).sum();
    let jac = |x: &[f64; N]| -> nalgebra::DMatrix<f64> {
        let m = f(x).len();
        let mut j = nalgebra::DMatrix::zeros(m, N);
        for k in 0..N {
            let h = 1e-7 * x[k].abs().max(1e-2);
            let (mut a, mut b) = (*x, *x);
            a[k] += h;
            b[k] -= h;
            let (ra, rb) = (f(&a), f(&b));
            for i in 0..m {
                j[(i, k)] = (ra[i] - rb[i]) / (2.0 * h);
            }
        }
        j
    };
    // The state carries its residuals, so each trial point is evaluated once.
    let ((x, r), _, _) = crate::calib::lm::damped(
        (x0, r0),
        cost,
        60,
        &crate::calib::lm::Damping { start: 1e-4, tries: 12, min: 1e-12, min_step: 0.0 },
        |(x, r): &([f64; N], Vec<f64>)| {
            let j = jac(x);
            let jtj = j.transpose() * &j;
            let jtr = j.transpose() * nalgebra::DVector::from_column_slice(r);
            Some((jtj, jtr))
        },
        |(jtj, jtr), lambda| {
            let mut a = jtj.clone();
            for k in 0..N {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            a.lu().solve(&(-jtr))
        },
        |(x, _), step| {
            let mut xn = *x;
            for k in 0..N {
                xn[k] += step[k];
            }
            ((xn, f(&xn)), step.norm())
        },
        |(_, r)| Some(r.iter().map(|v| v * v).sum::<f64>()).filter(|c| c.is_finite()),
    )?;
    let j = jac(&x);
    let inv = (j.transpose() * &j).try_inverse()?;
    Some((x, inv, r))
}

/// Scales `(J^T J)^-1` by the reduced chi-square when it exceeds one.
fn scaled_cov(inv: &nalgebra::DMatrix<f64>, r: &[f64], n_par: usize) -> (nalgebra::DMatrix<f64>, f64) {
    let chi2: f64 = r.iter().map(|v| v * v).sum();
    let rms = (chi2 / r.len().max(1) as f64).sqrt();
    let dof = r.len().saturating_sub(n_par);
    let scale = if dof > 0 { (chi2 / dof as f64).max(1.0) } else { 1.0 };
    (inv * scale, rms)
}

/// Whitened chi-square per degree of freedom above which the shadows of one light are taken
/// as inconsistent (a 3-sigma misfit per degree of freedom; rig-chair's lights stay below
/// 0.25, whitened residual at most 0.47).
const INCONSISTENT_CHI2: f64 = 9.0;

/// Largest stretch of the top disc's shadow along a sloped ground ([`slope_stretch`]).
const MAX_SLOPE_STRETCH: f64 = 4.0;

/// How much a ground of slope `dz_ds` along the shadow line (rising away from the pin when
/// positive) stretches the top disc's shadow along the line, for a point light at `x` (board
/// frame). The light ray through the pin's top descends with slope `t = (Lz - h) / D`, `D`
/// the light foot's distance from the pin. A ray moved by `delta` across the disc meets the
/// ground `t / (t + dz/ds)` times as far along as it would meet a level ground there: rising
/// ground shortens the disc's shadow, falling ground lengthens it, without bound as the
/// ground falls as steeply as the ray (capped at [`MAX_SLOPE_STRETCH`]). 1 on the board plane.
fn slope_stretch(x: &[f64; 3], pin: &PinSpec, dz_ds: f64) -> f64 {
    if dz_ds == 0.0 {
        return 1.0;
    }
    let dist = Vector2::new(pin.at[0] - x[0], pin.at[1] - x[1]).norm().max(1e-6);
    let t = (x[2] - pin.height).max(1e-6) / dist;
    let den = t + dz_ds;
    if den * MAX_SLOPE_STRETCH <= t {
        MAX_SLOPE_STRETCH
    } else {
        t / den
    }
}

/// Point light from two or more lines and at least one tip: the solution, its chi-square
/// and degrees of freedom.
fn solve_point(pins: &[PinSpec], shadows: Vec<PinShadow>) -> Result<(PinLight, f64, usize), CalibError> {
    // Light foot: least-squares intersection of the shadow lines n_k . (F - P_k) = 0.
    let (mut a, mut b) = (Matrix2::zeros(), Vector2::zeros());
    for s in &shadows {
        let pin = &pins[s.pin];
        let n = Vector2::new(-s.phi.sin(), s.phi.cos());
        let w = 1.0 / s.sigma_phi.powi(2);
        a += n * n.transpose() * w;
        b += n * n.dot(&Vector2::new(pin.at[0], pin.at[1])) * w;
    }
    let f = a.try_inverse().map(|ai| ai * b).ok_or_else(|| {
        CalibError::Underdetermined("pin shadow lines are parallel: a directional light?".into())
    })?;
    let mut hs = Vec::new();
    for s in &shadows {
        if let Some(st) = s.s_tip_m {
            let pin = &pins[s.pin];
            let dist = (Vector2::new(pin.at[0], pin.at[1]) - f).norm();
            hs.push(pin.height + (pin.height - s.ground_z_at(st)) * dist / st.max(1e-4));
        }
    }
    hs.sort_by(f64::total_cmp);
    let z0 = *hs.get(hs.len() / 2).ok_or_else(|| CalibError::Underdetermined("no pin tip".into()))?;
    let mut shadows = shadows;
    let mut x = [f.x, f.y, z0];
    let mut out = None;
    // Two passes: the disc-end correction depends on the light's height.
    for _ in 0..2 {
        for s in shadows.iter_mut() {
            if s.s_tip_m.is_some() {
                // The top disc's shadow, on the ground at the end's height, is magnified by
                // (Lz - z) / (Lz - h), and along the line by t / (t + dz/ds) on a slope.
                let pin = &pins[s.pin];
                let m =
                    (x[2] - s.end_z_m) / (x[2] - pin.height).max(1e-3) * slope_stretch(&x, pin, s.end_dz_ds);
                s.s_tip_m = Some(s.s_end_m - TIP_HALF_CHORD * s.radius_m * m);
            }
        }
        let (sol, inv, r) =
            gauss_newton(x, |p| point_residuals(&Vector3::new(p[0], p[1], p[2]), pins, &shadows))
                .ok_or_else(|| CalibError::Solve("pin light: singular normal matrix".into()))?;
        x = sol;
        out = Some((inv, r));
    }
    let (inv, r) = out.ok_or_else(|| CalibError::Solve("pin light: no solution".into()))?;
    let (cov, rms) = scaled_cov(&inv, &r, 3);
    let chi2: f64 = r.iter().map(|v| v * v).sum();
    let dof = r.len().saturating_sub(3);
    let cov_board = nalgebra::Matrix3::from_fn(|i, j| cov[(i, j)]);
    let pl =
        PinLight { board: Vector3::new(x[0], x[1], x[2]), cov_board, residual: rms, shadows, warning: None };
    Ok((pl, chi2, dof))
}

/// One light from its pin shadows.
pub fn solve_light(
    kind: LightKind,
    pins: &[PinSpec],
    shadows: Vec<PinShadow>,
) -> Result<PinLight, CalibError> {
    let n_tips = shadows.iter().filter(|s| s.s_tip_m.is_some()).count();
    if shadows.len() < 2 || n_tips < 1 {
        return Err(CalibError::Underdetermined(format!(
            "{} pin shadows ({} with a visible tip): need two lines and one tip",
            shadows.len(),
            n_tips
        )));
    }
    match kind {
        LightKind::Point => {
            let (mut pl, chi2, dof) = solve_point(pins, shadows)?;
            if dof > 0 && chi2 / dof as f64 > INCONSISTENT_CHI2 {
                // The shadows disagree beyond their noise: a wrong tip (a shadow end cut by
                // the paper's edge or hidden in the image) is the usual cause, and with two
                // or three pins nothing tells which. The linearised covariance of such a fit
                // says nothing about its error, so the spread of the fits that leave one tip
                // out is added to it (each of them is as plausible as the full fit).
                let mut extra = nalgebra::Matrix3::zeros();
                for k in 0..pl.shadows.len() {
                    if pl.shadows[k].s_tip_m.is_none() {
                        continue;
                    }
                    let mut rest = pl.shadows.clone();
                    rest[k].s_tip_m = None;
                    if rest.iter().all(|s| s.s_tip_m.is_none()) {
                        continue;
                    }
                    if let Ok((other, _, _)) = solve_point(pins, rest) {
                        let d = other.board - pl.board;
                        extra += d * d.transpose();
                    }
                }
                pl.cov_board += extra;
                pl.warning = Some(format!(
                    "pin shadows disagree (whitened residual {:.1}, chi-square {chi2:.0} for {dof} \
                     degrees of freedom): sigma widened by the spread of the fits without each tip",
                    pl.residual
                ));
            }
            Ok(pl)
        }
        LightKind::Directional => {
            let mut shadows = shadows;
            // Shadows point away from the light: average the opposite of their directions.
            let mut m = Vector2::zeros();
            for s in &shadows {
                m -= Vector2::new(s.phi.cos(), s.phi.sin()) / s.sigma_phi;
            }
            let az = m.y.atan2(m.x);
            let mut cots = Vec::new();
            for s in shadows.iter_mut() {
                if s.s_tip_m.is_some() {
                    s.s_tip_m = Some(s.s_end_m - TIP_HALF_CHORD * s.radius_m);
                    let st = s.s_tip_m.unwrap_or(0.0);
                    cots.push(st / (pins[s.pin].height - s.ground_z_at(st)));
                }
            }
            cots.sort_by(f64::total_cmp);
            let el = (1.0 / cots[cots.len() / 2].max(1e-3)).atan();
            let (sol, inv, r) = gauss_newton([az, el], |p| dir_residuals(p, pins, &shadows))
                .ok_or_else(|| CalibError::Solve("pin light: singular normal matrix".into()))?;
            let (cov, rms) = scaled_cov(&inv, &r, 2);
            let d = dir_from(sol[0], sol[1]);
            // Covariance of the unit vector through d(d)/d(az, el).
            let j = nalgebra::Matrix3x2::new(
                -sol[1].cos() * sol[0].sin(),
                -sol[1].sin() * sol[0].cos(),
                sol[1].cos() * sol[0].cos(),
                -sol[1].sin() * sol[0].sin(),
                0.0,
                sol[1].cos(),
            );
            let c2 = Matrix2::new(cov[(0, 0)], cov[(0, 1)], cov[(1, 0)], cov[(1, 1)]);
            Ok(PinLight {
                board: d,
                cov_board: j * c2 * j.transpose(),
                residual: rms,
                shadows,
                warning: None,
            })
        }
    }
}

/// Board-plane direction of pin `pin`'s shadow under light `board` (position or direction).
pub(super) fn predicted_phi(kind: LightKind, board: &Vector3<f64>, pin: &PinSpec) -> f64 {
    match kind {
        LightKind::Point => (pin.at[1] - board.y).atan2(pin.at[0] - board.x),
        LightKind::Directional => (-board.y).atan2(-board.x),
    }
}

/// Largest whitened angle residual of a solved light, and its pin.
pub(super) fn worst_angle(kind: LightKind, pl: &PinLight, pins: &[PinSpec]) -> Option<(usize, f64)> {
    pl.shadows
        .iter()
        .map(|s| (s.pin, (wrap(s.phi - predicted_phi(kind, &pl.board, &pins[s.pin])) / s.sigma_phi).abs()))
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shadows_of(l: &Vector3<f64>, pins: &[PinSpec]) -> Vec<PinShadow> {
        pins.iter()
            .enumerate()
            .map(|(k, p)| {
                let dp = Vector2::new(p.at[0] - l.x, p.at[1] - l.y);
                let s = p.height * dp.norm() / (l.z - p.height);
                PinShadow {
                    pin: k,
                    phi: dp.y.atan2(dp.x),
                    sigma_phi: 1e-3,
                    s_tip_m: Some(s),
                    sigma_s_m: 1e-4,
                    s_end_m: s,
                    radius_m: 0.0,
                    darkness: 1.0,
                    end_z_m: 0.0,
                    end_dz_ds: 0.0,
                }
            })
            .collect()
    }

    /// The disc's shadow length on a slope, against rays traced to the ground exactly: in the
    /// vertical plane through the light and the pin (`s` from the pin's foot, away from the
    /// light), rays from the light through the top at `+-delta` along the line meet the
    /// ground `z = z_e + m (s - s_e)`; their spread over `2 delta` is the magnification
    /// `(Lz - z) / (Lz - h)` times the stretch.
    #[test]
    fn slope_stretch_matches_traced_rays() {
        let pin = PinSpec { at: [0.1, 0.05], height: 0.04 };
        for (light, m) in [
            (Vector3::new(-0.2, 0.05, 0.25), 0.3),
            (Vector3::new(-0.2, 0.05, 0.25), -0.3),
            (Vector3::new(0.1, -0.35, 0.15), 0.15),
            (Vector3::new(0.4, 0.3, 0.5), -0.6),
        ] {
            let d = Vector2::new(pin.at[0] - light.x, pin.at[1] - light.y).norm();
            let (h, lz) = (pin.height, light.z);
            // Level-ground tip, then the ground's height there: the slope passes through it.
            let s_e = h * d / (lz - h);
            let z_e = 0.004;
            let hit = |delta: f64| {
                // Ray z(s) = lz - (lz - h) (s + d) / (d + delta); ground z_e + m (s - s_e).
                let k = (lz - h) / (d + delta);
                (lz - k * d - z_e + m * s_e) / (k + m)
            };
            let delta = 1e-6;
            let traced = (hit(delta) - hit(-delta)) / (2.0 * delta);
            let tip_z = z_e + m * (hit(0.0) - s_e);
            let predicted = (lz - tip_z) / (lz - h) * slope_stretch(&[light.x, light.y, lz], &pin, m);
            assert!(
                (traced - predicted).abs() < 1e-6 * traced.abs(),
                "light {light:?} slope {m}: traced {traced}, predicted {predicted}"
            );
        }
        // Level ground: no stretch, exactly.
        assert_eq!(slope_stretch(&[0.0, 0.0, 0.3], &pin, 0.0), 1.0);
    }

    fn pins() -> Vec<PinSpec> {
        vec![
            PinSpec { at: [0.0, 0.0], height: 0.04 },
            PinSpec { at: [0.16, 0.0], height: 0.04 },
            PinSpec { at: [0.16, 0.1], height: 0.04 },
        ]
    }

    #[test]
    fn exact_shadows_give_the_light() {
        let pins = pins();
        let l = Vector3::new(0.35, 0.11, 0.16);
        let got = solve_light(LightKind::Point, &pins, shadows_of(&l, &pins)).unwrap();
        assert!((got.board - l).norm() < 1e-7, "{:?}", got.board);
    }

    #[test]
    fn two_pins_give_the_light() {
        // The lines of two feet meet at the light's foot; the tips give the height.
        let pins = pins();
        let l = Vector3::new(-0.04, -0.13, 0.6);
        let sh: Vec<PinShadow> = shadows_of(&l, &pins).into_iter().skip(1).collect();
        let got = solve_light(LightKind::Point, &pins, sh).unwrap();
        assert!((got.board - l).norm() < 1e-7, "{:?}", got.board);
        assert!(got.cov_board.trace().is_finite());
    }

    #[test]
    fn a_wrong_tip_of_two_pins_widens_sigma_to_cover_the_error() {
        // The stability sweep's far light (10 m, 30 deg up): pin 2's shadow end was found at
        // 18 mm instead of 68 mm; with two pins the fit then pulls the light next to the board.
        let pins = pins();
        let l = Vector3::new(8.53, 1.97, 5.04);
        let mut sh: Vec<PinShadow> = shadows_of(&l, &pins).into_iter().filter(|s| s.pin != 1).collect();
        for s in &mut sh {
            s.sigma_phi = 2e-3;
            s.sigma_s_m = 6e-4;
        }
        sh[1].s_tip_m = Some(0.018);
        sh[1].s_end_m = 0.018;
        let got = solve_light(LightKind::Point, &pins, sh).unwrap();
        let err = (got.board - l).norm();
        let sigma = got.cov_board.trace().sqrt();
        assert!(got.warning.as_deref().is_some_and(|w| w.contains("disagree")), "{:?}", got.warning);
        assert!(err < 3.0 * sigma, "error {err} m, sigma {sigma} m");
    }

    #[test]
    fn consistent_shadows_carry_no_warning() {
        let pins = pins();
        let l = Vector3::new(0.35, 0.11, 0.16);
        let got = solve_light(LightKind::Point, &pins, shadows_of(&l, &pins)).unwrap();
        assert!(got.warning.is_none(), "{:?}", got.warning);
    }

    #[test]
    fn one_pin_is_an_error() {
        let pins = pins();
        let l = Vector3::new(0.35, 0.11, 0.16);
        let sh: Vec<PinShadow> = shadows_of(&l, &pins).into_iter().take(1).collect();
        assert!(solve_light(LightKind::Point, &pins, sh).is_err());
    }

    #[test]
    fn exact_shadows_give_the_direction() {
        let pins = pins();
        let d = dir_from(0.7, 0.6);
        let sh: Vec<PinShadow> = pins
            .iter()
            .enumerate()
            .map(|(k, p)| PinShadow {
                pin: k,
                phi: (-d.y).atan2(-d.x),
                sigma_phi: 1e-3,
                s_tip_m: Some(p.height * d.xy().norm() / d.z),
                sigma_s_m: 1e-4,
                s_end_m: p.height * d.xy().norm() / d.z,
                radius_m: 0.0,
                darkness: 1.0,
                end_z_m: 0.0,
                end_dz_ds: 0.0,
            })
            .collect();
        let got = solve_light(LightKind::Directional, &pins, sh).unwrap();
        assert!((got.board - d).norm() < 1e-7);
    }

    #[test]
    fn tips_on_a_raised_ground_give_the_light() {
        // Each tip's shadow falls on ground 4, 7 and 10 mm above the board plane (a bumpy
        // table past the board), where the ray from the light through the pin top meets it.
        let pins = pins();
        let l = Vector3::new(0.05, -0.3, 0.35);
        let zs = [0.004, 0.007, 0.010];
        let sh: Vec<PinShadow> = shadows_of(&l, &pins)
            .into_iter()
            .zip(zs)
            .map(|(mut s, z)| {
                let p = &pins[s.pin];
                let dist = Vector2::new(p.at[0] - l.x, p.at[1] - l.y).norm();
                let st = (p.height - z) * dist / (l.z - p.height);
                s.s_tip_m = Some(st);
                s.s_end_m = st;
                s.end_z_m = z;
                s
            })
            .collect();
        let got = solve_light(LightKind::Point, &pins, sh.clone()).unwrap();
        assert!((got.board - l).norm() < 1e-7, "{:?}", got.board);
        // The same tips read as on the board plane put the light tens of mm too high.
        let flat: Vec<PinShadow> = sh.into_iter().map(|s| PinShadow { end_z_m: 0.0, ..s }).collect();
        let off = solve_light(LightKind::Point, &pins, flat).unwrap();
        assert!((off.board - l).norm() > 0.02, "{:?}", off.board);
    }
}
