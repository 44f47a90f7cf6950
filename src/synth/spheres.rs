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
        let mut sum = 0.0f32;
        for k in 0..SAMPLES * SAMPLES {
            let su = x + ((k % SAMPLES) as f64 + 0.5) / SAMPLES as f64 - 0.5;
            let sv = y + ((k / SAMPLES) as f64 + 0.5) / SAMPLES as f64 - 0.5;
            let Some(d) = camera.pixel_ray(su, sv) else { continue };
            sum += match nearest(balls, &d) {
                None => BACKGROUND,
                Some((t, b)) => match lamp {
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
                },
            };
        }
        *px = (sum / (SAMPLES * SAMPLES) as f32).min(1.0);
    }
    img
}
