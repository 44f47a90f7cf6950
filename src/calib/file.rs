//! The schema of `calibration.json`: the facts a rig calibration states (camera intrinsics,
//! board pose, lights in the camera frame), every part optional and unknown fields ignored, so
//! evaluation reads the files of every writer (`umbra calibrate`, `umbra run`, a hand-made one).
//! Frames and units: `docs/conventions.md`.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::CalibError;
use crate::geom::pose_to_rt;
use crate::rig::{Light, Rig};

/// `calibration.json` as written by calibration: every part optional, unknown fields ignored.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFile {
    /// Intrinsics.
    #[serde(default)]
    pub camera: Option<CalibCamera>,
    /// Board pose.
    #[serde(default)]
    pub ground: Option<CalibGround>,
    /// Lights, in `lights/` order.
    #[serde(default)]
    pub lights: Option<Vec<CalibLight>>,
}

/// `camera` of `calibration.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CalibCamera {
    /// Focal x, px.
    pub fx: Option<f64>,
    /// Focal y, px.
    pub fy: Option<f64>,
    /// Principal point x, px.
    pub cx: Option<f64>,
    /// Principal point y, px.
    pub cy: Option<f64>,
    /// Distortion.
    pub dist: Option<[f64; 5]>,
}

/// `ground` of `calibration.json`: the board pose, `X_cam = R X_board + t`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CalibGround {
    /// Rotation, row-major.
    #[serde(rename = "R")]
    pub r: Option<[[f64; 3]; 3]>,
    /// Translation, metres.
    pub t: Option<[f64; 3]>,
}

/// One light of `calibration.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CalibLight {
    /// Point light position, camera frame, metres.
    #[serde(default)]
    pub position_camera: Option<[f64; 3]>,
    /// Directional light: unit vector toward the light, camera frame.
    #[serde(default)]
    pub direction_camera: Option<[f64; 3]>,
    /// Point light: RMS position uncertainty (1 sigma), metres; absent for given lights.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_m: Option<f64>,
    /// Directional light: direction uncertainty (1 sigma), radians; absent for given lights.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_rad: Option<f64>,
}

impl CalibLight {
    /// The sigma in the light's own unit (metres or radians), whichever is present.
    pub fn sigma(&self) -> Option<f64> {
        self.sigma_m.or(self.sigma_rad)
    }
}

impl CalibrationFile {
    /// Reads `calibration.json`.
    pub fn read(path: &Path) -> Result<Self, CalibError> {
        let err = |msg: String| CalibError::File { path: path.into(), msg };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        serde_json::from_str(&text).map_err(|e| err(e.to_string()))
    }

    /// The same facts from a `rig.json`, with each light's sigma from `light_sigma` (metres
    /// for a point light, radians for a directional one; `lights/` order, missing or `None`
    /// where not known).
    pub fn from_rig_with_sigmas(rig: &Rig, light_sigma: &[Option<f64>]) -> Self {
        let mut f = Self::from_rig(rig);
        for (l, s) in f.lights.iter_mut().flatten().zip(light_sigma) {
            if l.position_camera.is_some() {
                l.sigma_m = *s;
            } else {
                l.sigma_rad = *s;
            }
        }
        f
    }

    /// The same facts from a `rig.json`.
    pub fn from_rig(rig: &Rig) -> Self {
        let (r, t) = pose_to_rt(&rig.cam_from_world);
        let c = &rig.camera;
        CalibrationFile {
            camera: Some(CalibCamera {
                fx: Some(c.fx),
                fy: Some(c.fy),
                cx: Some(c.cx),
                cy: Some(c.cy),
                dist: Some(c.dist),
            }),
            ground: rig.has_board.then_some(CalibGround { r: Some(r), t: Some(t) }),
            lights: Some(
                rig.lights
                    .iter()
                    .map(|l| match l {
                        Light::Point { position } => {
                            CalibLight { position_camera: Some(*position), ..CalibLight::default() }
                        }
                        Light::Directional { direction } => {
                            CalibLight { direction_camera: Some(*direction), ..CalibLight::default() }
                        }
                    })
                    .collect(),
            ),
        }
    }
}
