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
