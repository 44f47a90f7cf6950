//! Point and directional lights from the shadows of vertical pins on the board, and from
//! mirror spheres ([`spheres`], a method of its own).
//!
//! - [`shadow`]: the shadow ratio image and each pin's shadow line and tip in it;
//! - [`solve`]: the light (point or directional) from the lines and tips, with its covariance.
//!
//! This file joins them: [`calibrate_pin_light`] finds every pin's shadow, solves, drops an
//! outlying line and takes a second look for the pins it missed.
//!
//! **Second look.** A pin whose line was not found (a short or faint shadow loses to noise in
//! the all-direction search) is searched again within 8 degrees of the direction the other
//! pins' solution predicts; a line more than 8 sigma off the others' solution is dropped.
//! Two lines and one tip fix a point light (the lines meet at its foot, the tip gives the
//! height); fewer is an error naming the pins found.
//!
//! **Known non-planar ground.** The ratio to the reference carries the ground's own shading
//! under the lamp, and on a bump the lit level beside a line (on another slope) is not the
//! level under it: a slope turned from the lamp reads as a shallow shadow past the tip. So the
//! whole search runs twice, the second time with the first light's shading of the ground
//! divided out (`sampler::Shade`); a third pass changes the lights by under 0.01 % of their
//! distance on average (docs/recon.md, "Non-planar ground").

mod sampler;
mod shadow;
mod solve;
pub mod spheres;

pub(crate) use sampler::{pin_images, PinImage};
pub(crate) use shadow::ratio_image;
pub use shadow::PinShadow;
pub use solve::{solve_light, PinLight};

use crate::capture::config::{LightKind, PinSpec};
use crate::geom::{CameraModel, Pose};
use crate::ground::GroundSurface;

use super::corners::Plane;
use super::CalibError;
use sampler::Shade;
use shadow::find_pin_shadow;
use solve::{predicted_phi, worst_angle};

/// Whitened angle residual above which a pin's line is taken for a wrong detection (another
/// shadow, an edge) when the remaining pins still fix the light.
const OUTLIER_SIGMAS: f64 = 8.0;

/// Finds the pin shadows of one light in its ratio image `q` and solves for the light:
/// every pin is searched in all directions; a line that disagrees with the others by more
/// than [`OUTLIER_SIGMAS`] is dropped; then each pin without a line is searched again
/// around the direction the others predict (a short or faint shadow loses to noise in the
/// all-direction search, not in a narrow one). `ground`: the known surface the shadows fall
/// on (`[ground] kind = "mesh"` or `"depth"`); `None`, the board plane.
pub(crate) fn calibrate_pin_light(
    kind: LightKind,
    cam: &CameraModel,
    cam_from_board: &Pose,
    q: &Plane,
    pins: &[PinSpec],
    ground: Option<&GroundSurface>,
) -> Result<PinLight, CalibError> {
    // The shadow finder of one pass, the ratio read through `shade` when given.
    let finder = |shade: Option<Shade>| {
        move |k: usize, hint: Option<f64>| {
            find_pin_shadow(cam, cam_from_board, q, pins, k, hint, ground, shade)
        }
    };
    let first = pin_light_pass(kind, pins, finder(None))?;
    if ground.is_none() {
        return Ok(first);
    }
    // On a known non-planar ground, look again with the first light's shading of that ground
    // divided out (`sampler::Shade`).
    let shade = Shade { kind, board: first.board };
    Ok(pin_light_pass(kind, pins, finder(Some(shade))).unwrap_or(first))
}

/// One pass of [`calibrate_pin_light`]: `find(k, hint)` is pin `k`'s shadow, searched in all
/// directions or around the direction `hint`.
fn pin_light_pass(
    kind: LightKind,
    pins: &[PinSpec],
    find: impl Fn(usize, Option<f64>) -> Option<PinShadow>,
) -> Result<PinLight, CalibError> {
    let shadows: Vec<PinShadow> = (0..pins.len()).filter_map(|k| find(k, None)).collect();
    let found: Vec<usize> = shadows.iter().map(|s| s.pin).collect();
    let mut pl = solve_light(kind, pins, shadows).map_err(|e| {
        CalibError::Underdetermined(format!("pin shadows found for pins {found:?} of {}: {e}", pins.len()))
    })?;
    if pl.shadows.len() > 2 {
        if let Some((k, r)) = worst_angle(kind, &pl, pins) {
            if r > OUTLIER_SIGMAS {
                let rest: Vec<PinShadow> = pl.shadows.iter().filter(|s| s.pin != k).cloned().collect();
                if let Ok(p2) = solve_light(kind, pins, rest) {
                    pl = p2;
                }
            }
        }
    }
    let missing: Vec<usize> = (0..pins.len()).filter(|k| !pl.shadows.iter().any(|s| s.pin == *k)).collect();
    if missing.is_empty() {
        return Ok(pl);
    }
    let mut shadows = pl.shadows.clone();
    for k in missing {
        let hint = predicted_phi(kind, &pl.board, &pins[k]);
        if let Some(s) = find(k, Some(hint)) {
            shadows.push(s);
        }
    }
    if shadows.len() == pl.shadows.len() {
        return Ok(pl);
    }
    shadows.sort_by_key(|s| s.pin);
    match solve_light(kind, pins, shadows) {
        Ok(p2) if worst_angle(kind, &p2, pins).is_none_or(|(_, r)| r <= OUTLIER_SIGMAS) => Ok(p2),
        _ => Ok(pl),
    }
}
