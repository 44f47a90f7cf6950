//! Board-frame sampling of a pin light's ratio image ([`Sampler`]): ground points given by
//! their board `(x, y)`, on the board plane or on a known ground surface at its height there,
//! with the pins' own images masked out; and the pins' images in the fixed view.

use nalgebra::{Point3, Vector2, Vector3};

use super::shadow::{PIN_MASK_M, PIN_MASK_PX, SIDE_M};
use crate::calib::corners::Plane;
use crate::capture::config::{LightKind, PinSpec};
use crate::geom::{CameraModel, Pose};
use crate::ground::GroundSurface;

/// Samples the ratio image at ground points given by their board-frame `(x, y)`: on the
/// board plane, or on the known surface at its height there.
pub(super) struct Sampler<'a> {
    cam: &'a CameraModel,
    q: &'a Plane,
    /// Board x, y and z axes and origin in the camera frame: `X_cam = x rx + y ry + z rz + t`.
    rx: Vector3<f64>,
    ry: Vector3<f64>,
    rz: Vector3<f64>,
    t: Vector3<f64>,
    /// The known ground and the board pose it is seen at (`None`: the board plane).
    ground: Option<(&'a GroundSurface, Pose)>,
    /// The pins' images, which hide the board.
    pins_px: Vec<PinImage>,
    /// A first estimate of the light, by which the known ground's own shading is divided out.
    shade: Option<Shade>,
}

/// A light estimate (board frame) whose shading of a known non-planar ground is divided out
/// of the ratio image: on a bump the photo's ratio to the reference carries the slope's
/// cosine toward the lamp, which the lit level beside the line (9 mm away, on another slope)
/// does not share, so a slope turned from the lamp reads as shadow.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Shade {
    pub(crate) kind: LightKind,
    /// Position (point) or unit direction toward the light (directional), board frame.
    pub(crate) board: Vector3<f64>,
}

/// Cosine toward the light below which a ground point is taken as not seen: it is turned from
/// the lamp (attached shadow), and its ratio says nothing of the pin's shadow.
const MIN_SHADE_COS: f64 = 0.1;

impl Shade {
    /// The irradiance at ground point `x` (normal `n`, board frame) over that at the board
    /// plane's point `x0` below or above it; `None` where `x` is turned from the light.
    fn relative(&self, x: &Vector3<f64>, n: &Vector3<f64>, x0: &Vector3<f64>) -> Option<f64> {
        let (to, to0) = match self.kind {
            LightKind::Point => (self.board - x, self.board - x0),
            LightKind::Directional => (self.board, self.board),
        };
        let (r, r0) = (to.norm(), to0.norm());
        let cos = n.dot(&to) / r;
        let cos0 = to0.z / r0;
        if !(cos > MIN_SHADE_COS && cos0 > MIN_SHADE_COS) {
            return None;
        }
        let falloff = match self.kind {
            LightKind::Point => (r0 / r).powi(2),
            LightKind::Directional => 1.0,
        };
        Some(cos / cos0 * falloff)
    }
}

/// A pin's image: the segment from its foot to its tip, widened to either side.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PinImage {
    foot: Vector2<f64>,
    tip: Vector2<f64>,
    half_px: f64,
}

impl PinImage {
    /// Whether pixel `p` lies on the pin's image.
    pub(crate) fn covers(&self, p: &Vector2<f64>) -> bool {
        let ab = self.tip - self.foot;
        let t = ((p - self.foot).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
        (p - (self.foot + ab * t)).norm() < self.half_px
    }
}

/// The images of `pins` in the fixed view, `half_width_m` (metres on the board at the pin's
/// foot) plus `margin_px` to either side of each axis; a pin that does not project is left out.
pub(crate) fn pin_images(
    cam: &CameraModel,
    pose: &Pose,
    pins: &[PinSpec],
    half_width_m: f64,
    margin_px: f64,
) -> Vec<PinImage> {
    pins.iter()
        .filter_map(|pp| {
            let foot = cam.project(&(pose * Point3::new(pp.at[0], pp.at[1], 0.0)))?;
            let tip = cam.project(&(pose * Point3::new(pp.at[0], pp.at[1], pp.height)))?;
            let m = metres_per_px(cam, pose, Vector2::new(pp.at[0], pp.at[1]))?;
            Some(PinImage { foot, tip, half_px: half_width_m / m + margin_px })
        })
        .collect()
}

/// What the camera sees at a board point.
pub(super) enum Look {
    /// Outside the image (or behind the camera).
    Outside,
    /// Hidden by a pin's own image.
    Hidden,
    /// The shadow ratio there.
    Seen(f64),
}

impl Sampler<'_> {
    pub(super) fn new<'a>(
        cam: &'a CameraModel,
        pose: &Pose,
        q: &'a Plane,
        all_pins: &[PinSpec],
        ground: Option<&'a GroundSurface>,
        shade: Option<Shade>,
    ) -> Sampler<'a> {
        let r = pose.rotation.to_rotation_matrix();
        let pins_px = pin_images(cam, pose, all_pins, PIN_MASK_M, PIN_MASK_PX);
        Sampler {
            cam,
            q,
            rx: r.matrix().column(0).into_owned(),
            ry: r.matrix().column(1).into_owned(),
            rz: r.matrix().column(2).into_owned(),
            t: pose.translation.vector,
            ground: ground.map(|g| (g, *pose)),
            pins_px,
            shade,
        }
    }
    /// The ground point over board point `b`, camera frame; `None` where the known surface
    /// has no height there.
    pub(super) fn point(&self, b: Vector2<f64>) -> Option<Vector3<f64>> {
        match self.ground {
            None => Some(self.rx * b.x + self.ry * b.y + self.t),
            Some((g, pose)) => {
                let z = g.height_at(&pose, b.x, b.y)?;
                Some(self.rx * b.x + self.ry * b.y + self.rz * z + self.t)
            }
        }
    }
    /// The ground's board-frame height over `b` (0 on the board plane).
    pub(super) fn height(&self, b: Vector2<f64>) -> Option<f64> {
        match self.ground {
            None => Some(0.0),
            Some((g, pose)) => g.height_at(&pose, b.x, b.y),
        }
    }
    pub(super) fn look(&self, b: Vector2<f64>) -> Look {
        let Some(pc) = self.point(b) else { return Look::Outside };
        let Some(p) = self.cam.project(&Point3::from(pc)) else { return Look::Outside };
        let inside = p.x >= 1.0 && p.y >= 1.0 && p.x <= self.q.w as f64 - 2.0 && p.y <= self.q.h as f64 - 2.0;
        if !inside {
            return Look::Outside;
        }
        if self.pins_px.iter().any(|im| im.covers(&p)) {
            return Look::Hidden;
        }
        let v = self.q.sample(p.x, p.y) as f64;
        let (Some(shade), Some((g, pose))) = (self.shade, self.ground) else { return Look::Seen(v) };
        let Some(n_cam) = g.normal_at(p.x, p.y) else { return Look::Seen(v) };
        let x = pose.inverse_transform_point(&Point3::from(pc)).coords;
        let n = pose.inverse_transform_vector(&n_cam);
        match shade.relative(&x, &n, &Vector3::new(b.x, b.y, 0.0)) {
            Some(s) => Look::Seen(v / s),
            None => Look::Hidden,
        }
    }
    pub(super) fn seen(&self, b: Vector2<f64>) -> Option<f64> {
        match self.look(b) {
            Look::Seen(v) => Some(v),
            _ => None,
        }
    }
    /// Lit level beside the line at `c` (unit normal `v`): the mean of the side samples seen.
    pub(super) fn lit(&self, c: Vector2<f64>, v: Vector2<f64>) -> Option<f64> {
        let l = match (self.seen(c + v * SIDE_M), self.seen(c - v * SIDE_M)) {
            (Some(a), Some(b)) => 0.5 * (a + b),
            (Some(a), None) | (None, Some(a)) => a,
            (None, None) => return None,
        };
        (l > 1e-6).then_some(l)
    }
}

/// Metres per pixel on the board near board point `p`.
pub(super) fn metres_per_px(cam: &CameraModel, pose: &Pose, p: Vector2<f64>) -> Option<f64> {
    let step = 0.005;
    let a = cam.project(&(pose * Point3::new(p.x, p.y, 0.0)))?;
    let b = cam.project(&(pose * Point3::new(p.x + step, p.y, 0.0)))?;
    let c = cam.project(&(pose * Point3::new(p.x, p.y + step, 0.0)))?;
    let px = (b - a).norm().max((c - a).norm());
    (px > 1e-9).then(|| step / px)
}
