//! The spheres' lights combined with the pins' when a `method = "spheres"` capture also
//! lists `[[lights.pins]]` (both in the same `lightcal/` photos), with the agreement test of
//! the weak-pin rule ([`crate::calib::rig::combine_weak_pin_lights`]).
//!
//! Per light, with `d` the difference of the two estimates and `Cp`, `Cs` their
//! covariances:
//! - **point**: they agree when `d^T (Cp + Cs)^-1 d <= 11.34` (3 degrees of freedom, 99 %);
//!   the light is then the information-weighted mean `C (Cp^-1 xp + Cs^-1 xs)`,
//!   `C = (Cp^-1 + Cs^-1)^-1`, with covariance `C`;
//! - **directional**: each is a unit vector with an angular sigma; they agree when the
//!   angle between them is within `sqrt(11.34 (sp^2 + ss^2))`, and the light is then the
//!   unit mean weighted by `1 / s^2`, sigma `(1/sp^2 + 1/ss^2)^-1/2`.
//!
//! When they disagree, the one with the smaller sigma is kept and a warning says so: a
//! light is never pulled toward an estimate that its own uncertainty does not allow.

use nalgebra::Vector3;

use crate::calib::rig::LightCalibration;
use crate::calib::rig_shading::{information_mean, mahalanobis2, COMBINE_CHI2};
use crate::geom::Pose;
use crate::rig::Light;

/// What [`combine_with_pins`] did to one light.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Combined {
    /// Both agreed: the weighted mean.
    Mean,
    /// They disagreed: the spheres' light kept.
    KeptSpheres,
    /// They disagreed: the pins' light taken.
    TookPins,
    /// Not comparable (a missing covariance or board position): the spheres' light kept.
    Skipped,
}

/// Combines each sphere light (`lights`, replaced in place) with the pin light of the same
/// photo; returns what was done per light.
pub fn combine_with_pins(
    lights: &mut [LightCalibration],
    pins: &[LightCalibration],
    cam_from_board: &Pose,
    notes: &mut Vec<String>,
) -> Vec<Combined> {
    let mut done = Vec::with_capacity(lights.len());
    for (ls, lp) in lights.iter_mut().zip(pins) {
        let c = match (ls.light, lp.light) {
            (Light::Point { .. }, Light::Point { .. }) => point(ls, lp, cam_from_board),
            (Light::Directional { direction: ds }, Light::Directional { direction: dp }) => {
                directional(ls, lp, ds.into(), dp.into(), cam_from_board)
            }
            _ => Combined::Skipped,
        };
        let what = match c {
            Combined::Mean => {
                format!("{}: spheres and pins agree; combined (sigma {})", ls.name, sigma_text(ls))
            }
            Combined::KeptSpheres => {
                format!(
                    "{}: spheres and pins disagree beyond their sigmas; kept the spheres' light, the surer",
                    ls.name
                )
            }
            Combined::TookPins => {
                format!(
                    "{}: spheres and pins disagree beyond their sigmas; took the pins' light, the surer",
                    ls.name
                )
            }
            Combined::Skipped => {
                format!("{}: spheres and pins not combined (no covariance to weigh them)", ls.name)
            }
        };
        if c != Combined::Mean {
            crate::calib::rig::note(notes, what);
        } else {
            tracing::debug!("{what}");
        }
        done.push(c);
    }
    done
}

fn sigma_text(l: &LightCalibration) -> String {
    match l.light {
        Light::Point { .. } => format!("{:.1} mm", l.sigma * 1e3),
        Light::Directional { .. } => format!("{:.2} deg", l.sigma.to_degrees()),
    }
}

fn point(ls: &mut LightCalibration, lp: &LightCalibration, cam_from_board: &Pose) -> Combined {
    let (Some(xs), Some(cs), Some(xp), Some(cp)) = (ls.board, ls.cov_board, lp.board, lp.cov_board) else {
        return Combined::Skipped;
    };
    let Some(m2) = mahalanobis2(&xp, &cp, &xs, &cs) else { return Combined::Skipped };
    if !m2.is_finite() || m2 > COMBINE_CHI2 {
        return keep_surer(ls, lp);
    }
    let (Some(is), Some(ip)) = (cs.try_inverse(), cp.try_inverse()) else { return Combined::Skipped };
    let Some((x, c)) = information_mean(&is, &xs, &ip, &xp) else { return Combined::Skipped };
    ls.board = Some(x);
    ls.cov_board = Some(c);
    ls.sigma = c.trace().max(0.0).sqrt();
    ls.light = Light::Point { position: x.into() }.transformed(cam_from_board);
    ls.shadows = lp.shadows.clone();
    Combined::Mean
}

fn directional(
    ls: &mut LightCalibration,
    lp: &LightCalibration,
    ds_cam: Vector3<f64>,
    dp_cam: Vector3<f64>,
    cam_from_board: &Pose,
) -> Combined {
    let (ss, sp) = (ls.sigma, lp.sigma);
    if !(ss > 0.0 && sp > 0.0 && ss.is_finite() && sp.is_finite()) {
        return Combined::Skipped;
    }
    let angle = ds_cam.angle(&dp_cam);
    if angle * angle > COMBINE_CHI2 * (ss * ss + sp * sp) {
        return keep_surer(ls, lp);
    }
    let Some(d) = (ds_cam / (ss * ss) + dp_cam / (sp * sp)).try_normalize(1e-12) else {
        return Combined::Skipped;
    };
    ls.light = Light::Directional { direction: d.into() };
    ls.board = Some(cam_from_board.inverse_transform_vector(&d));
    ls.sigma = 1.0 / (1.0 / (ss * ss) + 1.0 / (sp * sp)).sqrt();
    ls.cov_board = None;
    ls.shadows = lp.shadows.clone();
    Combined::Mean
}

/// The surer of two disagreeing estimates: the pins' replaces the spheres' when its sigma is
/// smaller.
fn keep_surer(ls: &mut LightCalibration, lp: &LightCalibration) -> Combined {
    if lp.sigma < ls.sigma {
        let name = ls.name.clone();
        *ls = lp.clone();
        ls.name = name;
        Combined::TookPins
    } else {
        Combined::KeptSpheres
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::config::LightMethod;
    use nalgebra::Matrix3;

    /// A point light at `x` (board frame = camera frame here) with an isotropic sigma.
    fn point_light(x: Vector3<f64>, sigma_m: f64, method: LightMethod) -> LightCalibration {
        let cov = Matrix3::identity() * (sigma_m * sigma_m / 3.0);
        LightCalibration {
            name: "003".into(),
            light: Light::Point { position: x.into() },
            board: Some(x),
            sigma: sigma_m,
            method,
            residual: 1.0,
            shadows: Vec::new(),
            cov_board: Some(cov),
            with_shading: false,
        }
    }

    #[test]
    fn agreeing_point_lights_are_weighed_by_their_covariances() {
        let pose = Pose::identity();
        let mut sph = vec![point_light(Vector3::new(0.1, 0.2, 0.4), 0.004, LightMethod::Spheres)];
        let pins = vec![point_light(Vector3::new(0.1, 0.2, 0.408), 0.004, LightMethod::Pins)];
        let mut notes = Vec::new();
        assert_eq!(combine_with_pins(&mut sph, &pins, &pose, &mut notes), vec![Combined::Mean]);
        // Equal covariances: the midpoint, the sigma shrunk by sqrt(2).
        let x = sph[0].board.unwrap();
        assert!((x - Vector3::new(0.1, 0.2, 0.404)).norm() < 1e-12, "{x:?}");
        assert!((sph[0].sigma - 0.004 / 2f64.sqrt()).abs() < 1e-12);
        assert!(notes.is_empty(), "{notes:?}");
    }

    #[test]
    fn disagreeing_lights_keep_the_surer_and_say_so() {
        let pose = Pose::identity();
        // 30 mm apart with sigmas of 2 and 4 mm: far beyond the 99 % test.
        let mut sph = vec![point_light(Vector3::new(0.1, 0.2, 0.4), 0.004, LightMethod::Spheres)];
        let pins = vec![point_light(Vector3::new(0.1, 0.2, 0.43), 0.002, LightMethod::Pins)];
        let mut notes = Vec::new();
        assert_eq!(combine_with_pins(&mut sph, &pins, &pose, &mut notes), vec![Combined::TookPins]);
        assert_eq!(sph[0].board, Some(Vector3::new(0.1, 0.2, 0.43)));
        assert_eq!(sph[0].name, "003");
        assert!(notes[0].contains("disagree") && notes[0].contains("pins"), "{notes:?}");
    }

    #[test]
    fn directional_lights_combine_on_the_sphere() {
        let pose = Pose::identity();
        let a = Vector3::new(0.0, 0.0, 1.0);
        let b = Vector3::new(0.01, 0.0, 1.0).normalize();
        let light = |d: Vector3<f64>, s: f64, m: LightMethod| LightCalibration {
            light: Light::Directional { direction: d.into() },
            board: Some(d),
            sigma: s,
            cov_board: None,
            ..point_light(Vector3::zeros(), s, m)
        };
        let mut sph = vec![light(a, 0.01, LightMethod::Spheres)];
        let pins = vec![light(b, 0.01, LightMethod::Pins)];
        let mut notes = Vec::new();
        assert_eq!(combine_with_pins(&mut sph, &pins, &pose, &mut notes), vec![Combined::Mean]);
        let Light::Directional { direction } = sph[0].light else { panic!("not directional") };
        let d = Vector3::from(direction);
        // Equal sigmas: halfway between, to the precision of the unit mean.
        assert!((d.angle(&a) - d.angle(&b)).abs() < 1e-9, "{d:?}");
    }
}
