//! The board poses of the `calib/` photos: tilts, rolls and distances that keep the paper in view.

use nalgebra::Rotation3;

use super::*;

/// One `calib/` photo's pose and how it was chosen.
#[derive(Clone, Debug)]
pub(super) struct CalibView {
    pub(super) pose: Pose,
    pub(super) distance: f64,
    pub(super) tilt_deg: f64,
    pub(super) roll_deg: f64,
}

/// Tilts of the board against the optical axis (rig-chair's spread, 15-50 degrees).
const CALIB_TILTS_DEG: [f64; 11] = [20.0, 35.0, 50.0, 45.0, 25.0, 40.0, 30.0, 15.0, 45.0, 35.0, 50.0];

/// Board poses for `calib/`: the first looks straight down; the others tilt 15-50 degrees in
/// golden-angle steps of direction, roll up to 30 degrees (every fourth upside down), aim near
/// the board centre, and stand as close as the paper allows, then up to 30 per cent farther.
pub(super) fn calib_views(o: &SynthOptions, board: &BoardLayout, camera: &CameraModel) -> Vec<CalibView> {
    (0..o.calib_views)
        .map(|k| {
            let mut rng = render::Rng::new(o.seed, STREAM_CALIB_POSES, k as u64);
            let (tilt, roll) = if k == 0 {
                (0.0, 0.0)
            } else {
                let tilt = CALIB_TILTS_DEG[(k - 1) % CALIB_TILTS_DEG.len()] + 4.0 * rng.uniform() - 2.0;
                let roll = 60.0 * rng.uniform() - 30.0 + if k % 4 == 2 { 180.0 } else { 0.0 };
                (tilt, roll)
            };
            let phi = (k as f64 * 137.507_764).to_radians();
            let target = board.centre()
                + if k == 0 {
                    V3::zeros()
                } else {
                    V3::new(0.03 * (rng.uniform() - 0.5), 0.02 * (rng.uniform() - 0.5), 0.0)
                };
            let dir = V3::new(
                tilt.to_radians().sin() * phi.cos(),
                tilt.to_radians().sin() * phi.sin(),
                tilt.to_radians().cos(),
            );
            let up = Rotation3::from_axis_angle(&V3::z_axis(), roll.to_radians()) * V3::y();
            let pose_at = |d: f64| look_at(&(target + dir * d), &target, &up, 0.0);
            let mut d = 0.15;
            while d < 5.0
                && !paper_fits(
                    board,
                    &View { camera: camera.clone(), cam_from_board: pose_at(d) },
                    CALIB_BORDER_PX,
                )
            {
                d *= 1.02;
            }
            let d = d * (1.0 + 0.3 * rng.uniform());
            CalibView { pose: pose_at(d), distance: d, tilt_deg: tilt, roll_deg: roll }
        })
        .collect()
}

/// Makes a rendered `calib/` photo (linear radiance, `w x h`) harder for a corner detector:
/// a Gaussian blur of `o.calib_blur_px` (a stand-in for defocus), then, with
/// `o.calib_occluder_px > 0`, a flat disc of that radius at the image's mean radiance (a
/// hand or a clip over the board), centred on a random point of the inner-corner area, so it
/// hides at least one corner. Leaves the photo as it is when both are 0.
pub(super) fn harden(o: &SynthOptions, k: usize, view: &View, board: &BoardLayout, img: &mut Vec<f32>) {
    let (w, h) = (o.width as usize, o.height as usize);
    if o.calib_blur_px > 0.0 {
        let plane = crate::calib::corners::Plane { w, h, data: std::mem::take(img) };
        *img = crate::calib::corners::gaussian_blur(&plane, o.calib_blur_px).data;
    }
    if o.calib_occluder_px > 0.0 {
        let mut rng = render::Rng::new(o.seed, STREAM_CALIB_OCCLUDER, k as u64);
        let [n0, n1] = board.inner_corners;
        let on_board = Point3::new(
            rng.uniform() * (n0 - 1) as f64 * board.square,
            rng.uniform() * (n1 - 1) as f64 * board.square,
            0.0,
        );
        let Some(c) = view.camera.project(&(view.cam_from_board * on_board)) else { return };
        let grey = img.iter().sum::<f32>() / img.len().max(1) as f32;
        let r = o.calib_occluder_px;
        for y in (c.y - r).floor().max(0.0) as usize..((c.y + r).ceil().max(0.0) as usize).min(h) {
            for x in (c.x - r).floor().max(0.0) as usize..((c.x + r).ceil().max(0.0) as usize).min(w) {
                if (Vector2::new(x as f64, y as f64) - c).norm() <= r {
                    img[y * w + x] = grey;
                }
            }
        }
    }
}
