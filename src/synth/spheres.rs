//! Mirror spheres for exact-truth tests of `[lights] method = "spheres"`: photos of perfect
//! mirror balls reflecting one lamp of finite size (so the highlight has an extent), and the
//! balls under ambient light (`lightcal/spheres.<ext>`).
//!
//! Each pixel is the mean of `SAMPLES x SAMPLES` rays through it (camera frame, lens
//! distortion included through [`CameraModel::pixel_ray`]). A ray that meets a sphere is
//! mirrored, `r = d - 2 (d . n) n`; it sees the lamp when
//! - a directional lamp: `angle(r, l) <= angular_radius_rad`;
//! - a point lamp, a ball of radius `lamp_radius_m` at `pos_cam`: the mirror ray passes it
//!   within that radius in front of the surface.
//!
//! The lamp is [`LAMP_RADIANCE`] (clipped to 1 as a camera clips it), the rest of the room
//! reflected in a ball [`ROOM_RADIANCE`], the background [`BACKGROUND`]. Under ambient light
//! the balls are [`AMBIENT_BALL`] on the same background.

use nalgebra::Vector3;

use crate::geom::CameraModel;

use super::render::{LightSource, View};
use super::scenes::BoardLayout;
use super::{SynthError, SynthOptions};

/// Rays per pixel along each axis.
const SAMPLES: usize = 4;
/// The lamp's radiance: clipped, with every partly covered pixel brighter than the room.
pub const LAMP_RADIANCE: f32 = 1.5;
/// The room reflected in a ball.
pub const ROOM_RADIANCE: f32 = 0.03;
/// The background (table, wall).
pub const BACKGROUND: f32 = 0.05;
/// A ball under the ambient light.
pub const AMBIENT_BALL: f32 = 0.6;

/// A mirror ball, camera frame, metres.
#[derive(Clone, Copy, Debug)]
pub struct MirrorBall {
    /// Centre, camera frame.
    pub centre_cam: Vector3<f64>,
    /// Radius.
    pub radius_m: f64,
}

/// The lamp of one photo.
#[derive(Clone, Copy, Debug)]
pub enum Lamp {
    /// Far away: a disc of this angular radius around the unit direction toward it.
    Directional {
        /// Unit direction toward the lamp, camera frame.
        dir_cam: Vector3<f64>,
        /// Angular radius, radians.
        angular_radius_rad: f64,
    },
    /// A ball-shaped lamp.
    Point {
        /// Centre, camera frame, metres.
        pos_cam: Vector3<f64>,
        /// Radius, metres.
        lamp_radius_m: f64,
    },
}

/// The first ball a camera ray `d` meets: (distance, ball).
fn nearest<'a>(balls: &'a [MirrorBall], d: &Vector3<f64>) -> Option<(f64, &'a MirrorBall)> {
    balls
        .iter()
        .filter_map(|b| {
            let p = d.dot(&b.centre_cam);
            let disc = p * p - (b.centre_cam.norm_squared() - b.radius_m * b.radius_m);
            (disc >= 0.0 && p - disc.sqrt() > 0.0).then(|| (p - disc.sqrt(), b))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
}

fn sees_lamp(lamp: &Lamp, p: &Vector3<f64>, r: &Vector3<f64>) -> bool {
    match lamp {
        Lamp::Directional { dir_cam, angular_radius_rad } => r.angle(dir_cam) <= *angular_radius_rad,
        Lamp::Point { pos_cam, lamp_radius_m } => {
            let t = (pos_cam - p).dot(r);
            t > 0.0 && (p + r * t - pos_cam).norm() <= *lamp_radius_m
        }
    }
}

/// A linear grey photo (row-major, `camera.width x camera.height`): the balls mirroring
/// `lamp`, or under ambient light when `lamp` is `None`.
pub fn render_balls(camera: &CameraModel, balls: &[MirrorBall], lamp: Option<&Lamp>) -> Vec<f32> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut img = vec![BACKGROUND; w * h];
    render_balls_over(camera, balls, lamp, &mut img, 1.0);
    for v in &mut img {
        *v = v.min(1.0);
    }
    img
}

/// Draws the balls over `img` (row-major, `camera.width x camera.height`), whose values are
/// in units where `unit` is a photo's 1.0 (the inverse of its exposure): a sample that meets a
/// ball takes the ball's value times `unit`, one that misses keeps the pixel's own value, so
/// the balls' edges are antialiased against the scene under them. Nothing is clipped: the
/// photo's encoding clips. The balls are composited: they cast no shadow and nothing in the
/// scene hides them.
pub fn render_balls_over(
    camera: &CameraModel,
    balls: &[MirrorBall],
    lamp: Option<&Lamp>,
    img: &mut [f32],
    unit: f32,
) {
    let w = camera.width as usize;
    for (i, px) in img.iter_mut().enumerate() {
        let (x, y) = ((i % w) as f64, (i / w) as f64);
        // Only pixels near a ball need their samples.
        let Some(d0) = camera.pixel_ray(x, y) else { continue };
        let near = balls.iter().any(|b| {
            let c = b.centre_cam.normalize();
            let a = (b.radius_m / b.centre_cam.norm()).asin();
            d0.angle(&c) <= a + 3.0 / camera.fx.min(camera.fy)
        });
        if !near {
            continue;
        }
        let under = *px;
        let mut sum = 0.0f32;
        for k in 0..SAMPLES * SAMPLES {
            let su = x + ((k % SAMPLES) as f64 + 0.5) / SAMPLES as f64 - 0.5;
            let sv = y + ((k / SAMPLES) as f64 + 0.5) / SAMPLES as f64 - 0.5;
            let Some(d) = camera.pixel_ray(su, sv) else { continue };
            sum += match nearest(balls, &d) {
                None => under,
                Some((t, b)) => {
                    unit * match lamp {
                        None => AMBIENT_BALL,
                        Some(l) => {
                            let p = d * t;
                            let n = (p - b.centre_cam) / b.radius_m;
                            let r = d - 2.0 * d.dot(&n) * n;
                            if sees_lamp(l, &p, &r) {
                                LAMP_RADIANCE
                            } else {
                                ROOM_RADIANCE
                            }
                        }
                    }
                }
            };
        }
        *px = sum / (SAMPLES * SAMPLES) as f32;
    }
}

/// Least radius of the lamp a ball mirrors, metres: a hard light (`--light-radius 0`) still
/// shows a highlight with an extent, as a bulb of 2 cm does.
pub const MIN_LAMP_RADIUS_M: f64 = 0.01;
/// Least angular radius of a directional lamp a ball mirrors, radians (the sun's is 0.0047).
pub const MIN_LAMP_ANGLE_RAD: f64 = 0.005;
/// Gap between the paper's edge and a ball standing beside it, metres.
const BALL_GAP_M: f64 = 0.005;
/// Least distance, pixels, between a ball's outline and the image border.
const BALL_BORDER_PX: f64 = 3.0;

/// A ball on the table, placed by [`place_balls`].
#[derive(Clone, Copy, Debug)]
pub struct PlacedBall {
    /// Where it rests, board x y, metres.
    pub at: [f64; 2],
    /// The ball in the camera frame.
    pub ball: MirrorBall,
}

/// Places `count` balls of `radius_m` on the table around the paper (`paper`: x0 x1 y0 y1,
/// board frame), where they do not cover the board's corners and the pins' shadows on the
/// paper. Candidates lie every centimetre on a ring [`BALL_GAP_M`] outside the paper; a
/// candidate counts when its whole outline is in the image. The first ball is the one seen
/// largest, each next the candidate farthest from those already taken, so that two balls see
/// a point light from points far apart. `None` when fewer than `count` fit.
pub fn place_balls(
    camera: &CameraModel,
    cam_from_board: &crate::geom::Pose,
    paper: [f64; 4],
    count: usize,
    radius_m: f64,
) -> Option<Vec<PlacedBall>> {
    let [x0, x1, y0, y1] = paper;
    let off = radius_m + BALL_GAP_M;
    let (ax, bx, ay, by) = (x0 - off, x1 + off, y0 - off, y1 + off);
    let mut ring = Vec::new();
    let steps = |a: f64, b: f64| ((b - a) / 0.01).ceil().max(1.0) as usize;
    let (nx, ny) = (steps(ax, bx), steps(ay, by));
    for k in 0..=nx {
        let x = ax + (bx - ax) * k as f64 / nx as f64;
        ring.push([x, ay]);
        ring.push([x, by]);
    }
    for k in 1..ny {
        let y = ay + (by - ay) * k as f64 / ny as f64;
        ring.push([ax, y]);
        ring.push([bx, y]);
    }
    // Image radius of each candidate that fits, pixels.
    let fits: Vec<(PlacedBall, f64)> = ring
        .into_iter()
        .filter_map(|at| {
            let c = cam_from_board * nalgebra::Point3::new(at[0], at[1], radius_m);
            let ball = MirrorBall { centre_cam: c.coords, radius_m };
            let r_px = outline_inside(camera, &ball)?;
            Some((PlacedBall { at, ball }, r_px))
        })
        .collect();
    let first = fits.iter().max_by(|a, b| a.1.total_cmp(&b.1))?.0;
    let mut taken = vec![first];
    while taken.len() < count {
        let dist = |p: &PlacedBall| {
            taken
                .iter()
                .map(|t| ((p.at[0] - t.at[0]).powi(2) + (p.at[1] - t.at[1]).powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min)
        };
        let (next, d) = fits.iter().map(|(p, _)| (*p, dist(p))).max_by(|a, b| a.1.total_cmp(&b.1))?;
        if d < 2.0 * radius_m + BALL_GAP_M {
            return None;
        }
        taken.push(next);
    }
    Some(taken)
}

/// The ball's image radius, pixels, when its whole outline lies [`BALL_BORDER_PX`] inside
/// the image (16 points of the tangent circle, a little enlarged).
fn outline_inside(camera: &CameraModel, ball: &MirrorBall) -> Option<f64> {
    let c = ball.centre_cam;
    if c.z <= ball.radius_m {
        return None;
    }
    let centre_px = camera.project(&nalgebra::Point3::from(c))?;
    let axis = c.normalize();
    let e1 = axis.cross(&Vector3::y()).try_normalize(1e-12)?;
    let e2 = axis.cross(&e1);
    let (w, h) = (camera.width as f64, camera.height as f64);
    let mut r_px: f64 = 0.0;
    for k in 0..16 {
        let t = k as f64 / 16.0 * std::f64::consts::TAU;
        let p = c + (e1 * t.cos() + e2 * t.sin()) * ball.radius_m * 1.05;
        let q = camera.project(&nalgebra::Point3::from(p))?;
        let inside = q.x >= BALL_BORDER_PX
            && q.y >= BALL_BORDER_PX
            && q.x <= w - 1.0 - BALL_BORDER_PX
            && q.y <= h - 1.0 - BALL_BORDER_PX;
        if !inside {
            return None;
        }
        r_px = r_px.max((q - centre_px).norm());
    }
    Some(r_px)
}

/// Radius of the mirror balls by default, metres (a 50 mm ball).
pub const DEFAULT_SPHERE_RADIUS_M: f64 = 0.025;

/// The mirror balls of `--spheres`, on the table around the paper.
pub(super) fn place_spheres(
    o: &SynthOptions,
    board: &BoardLayout,
    view: &View,
) -> Result<Vec<PlacedBall>, SynthError> {
    if o.spheres == 0 {
        return Ok(Vec::new());
    }
    place_balls(&view.camera, &view.cam_from_board, board.paper_rect(), o.spheres, o.sphere_radius_m)
        .ok_or_else(|| {
            SynthError::Invalid(format!(
                "{} mirror balls of radius {} m do not fit beside the board in the {} x {} image",
                o.spheres, o.sphere_radius_m, o.width, o.height
            ))
        })
}

/// The lamp a mirror ball reflects for one of the rig's lights, camera frame, at least
/// [`MIN_LAMP_RADIUS_M`] (or [`MIN_LAMP_ANGLE_RAD`]) in size.
pub(super) fn mirrored_lamp(l: &LightSource, view: &View) -> Lamp {
    match l {
        LightSource::Point { pos, radius, .. } => Lamp::Point {
            pos_cam: (view.cam_from_board * nalgebra::Point3::from(*pos)).coords,
            lamp_radius_m: radius.max(MIN_LAMP_RADIUS_M),
        },
        LightSource::Directional { dir, angular_radius, .. } => Lamp::Directional {
            dir_cam: view.cam_from_board.rotation * dir,
            angular_radius_rad: angular_radius.max(MIN_LAMP_ANGLE_RAD),
        },
    }
}
