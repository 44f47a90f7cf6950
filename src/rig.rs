//! The calibrated rig: what every stage after calibration needs to know about the scene.
//!
//! World frame: the board frame when the capture has a board (z up, board in z = 0), else the
//! camera frame. `cam_from_world` maps world points into the camera frame.
//!
//! `rig.json` ([`RigFile`]) holds a known non-planar ground by its file alone
//! ([`GroundRecord::Surface`]: kind, capture-relative file, capture folder), not the per-pixel
//! map it becomes (hundreds of MB at 12 MP): reading the rig rebuilds the map from the file
//! with the rig's camera and pose, which gives the same map bit for bit.

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::capture::config::GroundKind;

use crate::geom::{CameraModel, Pose};

/// One light setting, in the frame of the record that holds it: a [`Rig`]'s lights are in the
/// camera frame; [`Light::transformed`] gives them in another.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Light {
    /// Isotropic point light at this position, metres.
    Point {
        /// Position (`pos_cam` in `rig.json`, whose lights are in the camera frame).
        #[serde(rename = "pos_cam")]
        position: [f64; 3],
    },
    /// Directional light: unit vector toward the light.
    Directional {
        /// Unit direction toward the light (`dir_cam` in `rig.json`).
        #[serde(rename = "dir_cam")]
        direction: [f64; 3],
    },
}

impl Light {
    /// The same light in frame `b`, given `b_from_a` for a light in frame `a`: a position is
    /// moved by the whole pose, a direction only rotated.
    pub fn transformed(&self, b_from_a: &Pose) -> Light {
        match self {
            Light::Point { position } => {
                let p = b_from_a * Point3::from(*position);
                Light::Point { position: [p.x, p.y, p.z] }
            }
            Light::Directional { direction } => {
                let d = b_from_a.rotation * Vector3::from(*direction);
                Light::Directional { direction: [d.x, d.y, d.z] }
            }
        }
    }

    /// Unit direction from point `x` (in the light's frame) toward the light, and the distance
    /// (`f64::INFINITY` for a directional light).
    pub fn toward(&self, x: &Vector3<f64>) -> (Vector3<f64>, f64) {
        match self {
            Light::Point { position } => {
                let d = Vector3::from(*position) - x;
                let n = d.norm();
                (d / n.max(1e-300), n)
            }
            Light::Directional { direction } => (Vector3::from(*direction).normalize(), f64::INFINITY),
        }
    }
}

/// The ground of the scene.
#[derive(Clone, Debug, PartialEq)]
pub enum Ground {
    /// The plane `n . X + d = 0` in the camera frame (the board plane).
    Plane {
        /// Unit normal pointing up (toward the camera side), camera frame.
        n_cam: [f64; 3],
        /// Offset: `n . X + d = 0`.
        d: f64,
    },
    /// No known ground.
    None,
    /// A known non-planar ground (`[ground] kind = "mesh"` or `"depth"`), as the fixed camera
    /// sees it; the world frame is then the board frame.
    Surface(std::sync::Arc<crate::ground::GroundSurface>),
}

impl Ground {
    /// Whether the scene has a known ground (a plane or a surface).
    pub fn is_known(&self) -> bool {
        !matches!(self, Ground::None)
    }

    /// The known non-planar ground, if that is the ground.
    pub fn surface(&self) -> Option<&crate::ground::GroundSurface> {
        match self {
            Ground::Surface(s) => Some(s),
            _ => None,
        }
    }
}

/// A bounding sphere, world frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bound {
    /// Centre, world frame, metres.
    pub center: [f64; 3],
    /// Radius, metres.
    pub radius: f64,
}

/// Camera, ground, lights: the output of calibration, the input of reconstruction.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    /// Intrinsics and distortion.
    pub camera: CameraModel,
    /// World (board) to camera; identity without a board.
    pub cam_from_world: Pose,
    /// Whether the world frame is the board frame.
    pub has_board: bool,
    /// Ground plane.
    pub ground: Ground,
    /// One light per `lights/` image, in order.
    pub lights: Vec<Light>,
    /// Bounding sphere of the object, world frame, when known.
    pub bound: Option<Bound>,
}

impl Rig {
    /// Camera centre in the world frame.
    pub fn camera_center_world(&self) -> Point3<f64> {
        self.cam_from_world.inverse_transform_point(&Point3::origin())
    }
}

/// `rig.json`: the rig as written next to a reconstruction, so later stages (export, eval)
/// can render the fixed view without the capture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RigFile {
    /// Intrinsics.
    pub camera: CameraModel,
    /// World-to-camera rotation, row-major.
    #[serde(rename = "R")]
    pub r: [[f64; 3]; 3],
    /// World-to-camera translation, metres.
    pub t: [f64; 3],
    /// The rotation as the unit quaternion `[i, j, k, w]` it is held as, so that the pose reads
    /// back bit for bit (`R` read back and orthonormalised moves it by about 1e-16, which
    /// changes later stages' results). Used only while `R` is the matrix it gives, so an edited
    /// `R` wins; files without it read `R`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quaternion: Option<[f64; 4]>,
    /// Whether the world frame is the board frame.
    pub has_board: bool,
    /// Ground plane, or the file of a known surface.
    pub ground: GroundRecord,
    /// Lights.
    pub lights: Vec<Light>,
    /// Bounding sphere, world frame.
    pub bound: Option<Bound>,
}

/// [`Ground`] as `rig.json` holds it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum GroundRecord {
    /// The plane `n . X + d = 0` in the camera frame (the board plane).
    Plane {
        /// Unit normal pointing up (toward the camera side), camera frame.
        n_cam: [f64; 3],
        /// Offset: `n . X + d = 0`.
        d: f64,
    },
    /// No known ground.
    None,
    /// A known non-planar ground, by the file it is read from (`[ground] kind` and `file`).
    Surface {
        /// `mesh` or `depth`.
        kind: GroundKind,
        /// `[ground] file`, relative to the capture folder.
        file: PathBuf,
        /// The capture folder, absolute.
        capture: PathBuf,
    },
}

/// Why `rig.json` cannot be read or written.
#[derive(Debug, Error)]
pub enum RigFileError {
    /// The file cannot be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// `rig.json`.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a rig.
    #[error("{}: {source}", path.display())]
    Parse {
        /// `rig.json`.
        path: PathBuf,
        /// Cause.
        #[source]
        source: serde_json::Error,
    },
    /// The rig's known ground surface cannot be rebuilt from its file.
    #[error("{}: the ground surface cannot be rebuilt from {}: {source}", path.display(), ground.display())]
    Ground {
        /// `rig.json`.
        path: PathBuf,
        /// The ground file it names.
        ground: PathBuf,
        /// Cause.
        #[source]
        source: crate::ground::GroundError,
    },
}

impl From<&Rig> for RigFile {
    fn from(r: &Rig) -> Self {
        let (rot, t) = crate::geom::pose_to_rt(&r.cam_from_world);
        let q = r.cam_from_world.rotation.coords;
        let ground = match &r.ground {
            Ground::Plane { n_cam, d } => GroundRecord::Plane { n_cam: *n_cam, d: *d },
            Ground::None => GroundRecord::None,
            Ground::Surface(s) => GroundRecord::Surface {
                kind: s.source.kind,
                file: s.source.file.clone(),
                capture: s.source.capture.clone(),
            },
        };
        RigFile {
            camera: r.camera.clone(),
            r: rot,
            t,
            quaternion: Some([q.x, q.y, q.z, q.w]),
            has_board: r.has_board,
            ground,
            lights: r.lights.clone(),
            bound: r.bound,
        }
    }
}

impl RigFile {
    /// The rig this file describes; a known ground surface is rebuilt from its file with the
    /// file's camera and pose. `path` names `rig.json` in errors.
    pub fn rig(&self, path: &Path) -> Result<Rig, RigFileError> {
        self.rig_in(path, None)
    }

    /// [`RigFile::rig`], the ground file read from the capture folder `capture` when given
    /// (the capture of the run that reads it: a copied or moved capture keeps its outputs),
    /// else from the folder recorded when it was written.
    pub fn rig_in(&self, path: &Path, capture: Option<&Path>) -> Result<Rig, RigFileError> {
        let cam_from_world = self.pose();
        let ground = match &self.ground {
            GroundRecord::Plane { n_cam, d } => Ground::Plane { n_cam: *n_cam, d: *d },
            GroundRecord::None => Ground::None,
            GroundRecord::Surface { kind, file, capture: recorded } => {
                let capture = capture.unwrap_or(recorded);
                let s = crate::ground::load_in(*kind, capture, file, &self.camera, &cam_from_world).map_err(
                    |source| RigFileError::Ground {
                        path: path.to_path_buf(),
                        ground: capture.join(file),
                        source,
                    },
                )?;
                Ground::Surface(std::sync::Arc::new(s))
            }
        };
        Ok(Rig {
            camera: self.camera.clone(),
            cam_from_world,
            has_board: self.has_board,
            ground,
            lights: self.lights.clone(),
            bound: self.bound,
        })
    }

    /// The world-to-camera pose: the quaternion when `R` is its matrix, else `R` made a
    /// rotation ([`crate::geom::pose_from_rt`]).
    pub fn pose(&self) -> Pose {
        let from_r = || crate::geom::pose_from_rt(&self.r, &self.t);
        let Some([i, j, k, w]) = self.quaternion else { return from_r() };
        let q = nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(w, i, j, k));
        let pose = Pose::from_parts(nalgebra::Translation3::new(self.t[0], self.t[1], self.t[2]), q);
        if crate::geom::pose_to_rt(&pose).0 == self.r {
            pose
        } else {
            from_r()
        }
    }
}

impl Rig {
    /// Writes `rig.json` atomically.
    pub fn write_json(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(&RigFile::from(self)).map_err(std::io::Error::other)?;
        crate::io::write_atomic(path, text.as_bytes())
    }

    /// Reads `rig.json` (a known ground surface is rebuilt from its file, [`RigFile::rig`]).
    pub fn read_json(path: &Path) -> Result<Rig, RigFileError> {
        Self::read_json_in(path, None)
    }

    /// [`Rig::read_json`], a known ground's file read from `capture` when given
    /// ([`RigFile::rig_in`]).
    pub fn read_json_in(path: &Path, capture: Option<&Path>) -> Result<Rig, RigFileError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| RigFileError::Io { path: path.to_path_buf(), source })?;
        let f: RigFile = serde_json::from_str(&text)
            .map_err(|source| RigFileError::Parse { path: path.to_path_buf(), source })?;
        f.rig_in(path, capture)
    }
}
