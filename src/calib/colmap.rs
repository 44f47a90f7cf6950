//! COLMAP sparse models (`cameras.txt`, `images.txt`, `points3D.txt`) of a calibration, and a
//! PLY of the rig's camera and lights, so that COLMAP, its GUI and the tools that read its
//! text models can load what umbra solved.
//!
//! **Convention** (COLMAP's): the world is the board frame (metres, `z = 0` on the board).
//! Each image line holds `cam_from_world` as a unit quaternion `QW QX QY QZ` (Hamilton,
//! with `QW` not negative) and a translation `TX TY TZ`, so `X_cam = R(q) X_board + t`, the
//! same transform as umbra's `cam_from_board`. COLMAP's pixel centres are at +0.5 (`docs/conventions.md`): every
//! 2D point and the principal point are written as umbra's plus 0.5.
//!
//! **Points.** Every board corner that some view uses is one 3D point; its track lists the
//! `(IMAGE_ID, POINT2D_IDX)` of the observations that the solve used. A corner that was
//! detected but rejected as an outlier stays in its image's 2D point list with
//! `POINT3D_ID = -1`, as COLMAP writes an observation it does not triangulate. The `ERROR`
//! column is the point's own reprojection RMS over its track, pixels:
//! `sqrt(mean_k |project(cam_from_board_k X) - x_k|^2)`, so the RMS over every observation of
//! the model equals the calibration's `rms_px`.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Point3, Vector2, Vector3};

use super::export::colmap_text;
use super::intrinsics::{IntrinsicsReport, ViewCorners};
use super::rig::RigCalibration;
use super::CalibError;
use crate::geom::{pose_from_rt, CameraModel, Pose};
use crate::io::write_atomic;
use crate::rig::Light;

/// COLMAP's pixel centres are at +0.5 of umbra's.
const COLMAP_PIXEL_OFFSET: f64 = 0.5;

/// One image of a model: its board pose and its observations.
#[derive(Clone, Debug)]
pub struct ModelView {
    /// File name (COLMAP's `NAME`).
    pub name: String,
    /// Board to camera.
    pub cam_from_board: Pose,
    /// Each detected corner, umbra pixels, with the index of its 3D point in
    /// [`SparseModel::points_board`] when the solve used it.
    pub observations: Vec<(Vector2<f64>, Option<usize>)>,
}

/// A COLMAP sparse model of one fixed camera looking at a board.
#[derive(Clone, Debug)]
pub struct SparseModel {
    /// The camera (COLMAP camera 1).
    pub camera: CameraModel,
    /// The board corners, board frame, metres.
    pub points_board: Vec<Vector3<f64>>,
    /// The images, COLMAP ids 1, 2, ... in this order.
    pub views: Vec<ModelView>,
}

/// The three text files of a model.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelText {
    /// `cameras.txt`.
    pub cameras: String,
    /// `images.txt`.
    pub images: String,
    /// `points3D.txt`.
    pub points3d: String,
}

fn file_err(path: &Path, msg: impl std::fmt::Display) -> CalibError {
    CalibError::File { path: path.to_path_buf(), msg: msg.to_string() }
}

impl SparseModel {
    /// The model of an intrinsic calibration: every detected view with its solved pose, the
    /// corners the solve used tracked to the board's points. `corners` are the views given to
    /// the solver (`calibrate_from_corners`); their board points are `points_board`'s.
    pub fn from_intrinsics(
        report: &IntrinsicsReport,
        corners: &[ViewCorners],
        points_board: Vec<Vector3<f64>>,
    ) -> Result<Self, CalibError> {
        let mut views = Vec::new();
        for v in report.views.iter().filter(|v| v.detected) {
            let Some(pose) = &v.pose else { continue };
            let c = corners.iter().find(|c| c.file == v.file).ok_or_else(|| {
                CalibError::Solve(format!("{}: the report names a view with no corners", v.file))
            })?;
            let rejected = |i: usize| report.outliers.iter().any(|o| o.file == v.file && o.corner == i);
            let mut observations = Vec::with_capacity(c.pixels.len());
            for (i, (&p, b)) in c.pixels.iter().zip(&c.board_pts).enumerate() {
                // The views' board points are copies of `points_board`'s, so equal bit for bit.
                let at = points_board.iter().position(|q| q == b).ok_or_else(|| {
                    CalibError::BadBoard(format!("{}: corner {i} is not a point of the board", v.file))
                })?;
                observations.push((p, (!rejected(i)).then_some(at)));
            }
            views.push(ModelView {
                name: v.file.clone(),
                cam_from_board: pose_from_rt(&pose.r, &pose.t),
                observations,
            });
        }
        Ok(Self { camera: report.camera.clone(), points_board, views })
    }

    /// The model of a rig calibration: the fixed view of the board (`image_name`) with the
    /// corners its ground pose used; `None` when the ground pose was given, not measured.
    pub fn from_rig(cal: &RigCalibration, image_name: &str) -> Option<Self> {
        let g = cal.ground.as_ref()?;
        let observations = g.corners_px.iter().enumerate().map(|(i, &p)| (p, Some(i))).collect();
        Some(Self {
            camera: cal.camera.clone(),
            points_board: g.board_pts.clone(),
            views: vec![ModelView {
                name: image_name.into(),
                cam_from_board: g.cam_from_board,
                observations,
            }],
        })
    }

    /// Reprojection residual (observed minus projected), umbra pixels; `None` behind the camera.
    fn residual(&self, view: &ModelView, obs: &(Vector2<f64>, Option<usize>)) -> Option<Vector2<f64>> {
        let x = self.points_board[obs.1?];
        let p = self.camera.project(&(view.cam_from_board * Point3::from(x)))?;
        Some(obs.0 - p)
    }

    /// RMS reprojection error over every tracked observation, pixels.
    pub fn rms_px(&self) -> f64 {
        let (s, n) = self
            .views
            .iter()
            .flat_map(|v| v.observations.iter().filter_map(move |o| self.residual(v, o)))
            .fold((0.0, 0usize), |(s, n), r| (s + r.norm_squared(), n + 1));
        if n == 0 {
            f64::NAN
        } else {
            (s / n as f64).sqrt()
        }
    }

    /// The three files' text.
    pub fn text(&self) -> ModelText {
        let n_obs: usize = self.views.iter().map(|v| v.observations.len()).sum();
        let mut images = String::from(
            "# Image list with two lines of data per image:\n\
             #   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n\
             #   POINTS2D[] as (X, Y, POINT3D_ID)\n",
        );
        let mean_obs = if self.views.is_empty() { 0.0 } else { n_obs as f64 / self.views.len() as f64 };
        let _ = writeln!(
            images,
            "# Number of images: {}, mean observations per image: {mean_obs}",
            self.views.len()
        );
        // tracks[point] = (image id, 2D index, squared residual)
        let mut tracks: Vec<Vec<(usize, usize, f64)>> = vec![Vec::new(); self.points_board.len()];
        for (vi, v) in self.views.iter().enumerate() {
            let q = v.cam_from_board.rotation.quaternion();
            // q and -q are the same rotation; COLMAP's own writer keeps QW >= 0.
            let s = if q.w < 0.0 { -1.0 } else { 1.0 };
            let t = v.cam_from_board.translation.vector;
            let _ = writeln!(
                images,
                "{} {} {} {} {} {} {} {} 1 {}",
                vi + 1,
                s * q.w,
                s * q.i,
                s * q.j,
                s * q.k,
                t.x,
                t.y,
                t.z,
                v.name
            );
            let mut line = Vec::with_capacity(v.observations.len());
            for (k, o) in v.observations.iter().enumerate() {
                let id = match (o.1, self.residual(v, o)) {
                    (Some(p), Some(r)) => {
                        tracks[p].push((vi + 1, k, r.norm_squared()));
                        (p + 1) as i64
                    }
                    _ => -1,
                };
                line.push(format!("{} {} {id}", o.0.x + COLMAP_PIXEL_OFFSET, o.0.y + COLMAP_PIXEL_OFFSET));
            }
            images.push_str(&line.join(" "));
            images.push('\n');
        }
        let seen: Vec<usize> = (0..tracks.len()).filter(|&p| !tracks[p].is_empty()).collect();
        let mean_track = if seen.is_empty() {
            0.0
        } else {
            seen.iter().map(|&p| tracks[p].len()).sum::<usize>() as f64 / seen.len() as f64
        };
        let mut points3d = String::from(
            "# 3D point list with one line of data per point:\n\
             #   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n",
        );
        let _ = writeln!(points3d, "# Number of points: {}, mean track length: {mean_track}", seen.len());
        for &p in &seen {
            let x = self.points_board[p];
            let tr = &tracks[p];
            let rms = (tr.iter().map(|t| t.2).sum::<f64>() / tr.len() as f64).sqrt();
            let track: Vec<String> = tr.iter().map(|t| format!("{} {}", t.0, t.1)).collect();
            // The board's corners are drawn white.
            let _ =
                writeln!(points3d, "{} {} {} {} 255 255 255 {rms} {}", p + 1, x.x, x.y, x.z, track.join(" "));
        }
        ModelText { cameras: colmap_text(&self.camera), images, points3d }
    }

    /// Writes `cameras.txt`, `images.txt` and `points3D.txt` into `dir` (made if missing).
    pub fn write(&self, dir: &Path) -> Result<(), CalibError> {
        std::fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
        let t = self.text();
        for (name, text) in
            [("cameras.txt", &t.cameras), ("images.txt", &t.images), ("points3D.txt", &t.points3d)]
        {
            let path = dir.join(name);
            write_atomic(&path, text.as_bytes()).map_err(|e| file_err(&path, e))?;
        }
        Ok(())
    }
}

/// An ASCII PLY of the rig in the board frame (metres): the camera centre (red), every point
/// light (yellow), and for a directional light a point `distance_m` from the board origin
/// toward it (blue). Meant for viewing beside the COLMAP model in COLMAP's GUI or MeshLab.
pub fn rig_ply(cal: &RigCalibration, distance_m: f64) -> Option<String> {
    let g = cal.ground.as_ref()?;
    let board_from_cam = g.cam_from_board.inverse();
    let centre = board_from_cam * Point3::origin();
    let mut pts: Vec<(Vector3<f64>, [u8; 3], String)> = vec![(centre.coords, [255, 0, 0], "camera".into())];
    for l in &cal.lights {
        match l.light {
            Light::Point { position: pos_cam } => {
                let p = board_from_cam * Point3::from(Vector3::from(pos_cam));
                pts.push((p.coords, [255, 255, 0], format!("point light {}", l.name)));
            }
            Light::Directional { direction: dir_cam } => {
                let d = board_from_cam.rotation * Vector3::from(dir_cam);
                pts.push((d.normalize() * distance_m, [0, 0, 255], format!("directional light {}", l.name)));
            }
        }
    }
    let mut s = String::from("ply\nformat ascii 1.0\ncomment umbra rig, board frame, metres\n");
    for (i, (_, _, what)) in pts.iter().enumerate() {
        let _ = writeln!(s, "comment vertex {i}: {what}");
    }
    let _ = write!(
        s,
        "element vertex {}\nproperty double x\nproperty double y\nproperty double z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        pts.len()
    );
    for (p, c, _) in &pts {
        let _ = writeln!(s, "{} {} {} {} {} {}", p.x, p.y, p.z, c[0], c[1], c[2]);
    }
    Some(s)
}

/// Writes the rig's COLMAP model (the fixed view of the board, `image_name`) and `rig.ply`
/// into `dir`. Fails when the board pose was given rather than measured: there is no view
/// to write.
pub fn write_rig(cal: &RigCalibration, image_name: &str, dir: &Path) -> Result<(), CalibError> {
    let model = SparseModel::from_rig(cal, image_name)
        .ok_or_else(|| file_err(dir, "no measured board pose: a COLMAP model needs the board's view"))?;
    model.write(dir)?;
    // Directional lights are drawn 1 m from the board origin, beyond any tabletop rig.
    let ply = rig_ply(cal, 1.0).unwrap_or_default();
    let path = dir.join("rig.ply");
    write_atomic(&path, ply.as_bytes()).map_err(|e| file_err(&path, e))
}
