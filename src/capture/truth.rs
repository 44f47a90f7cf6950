//! `gt/truth.json`: exact rig parameters of a synthetic or scanned capture.
//!
//! Unknown fields are allowed here (unlike `capture.toml`): renderers record extra facts
//! about how they made the scene, and evaluation reads only what it needs.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::config::{LightKind, PinSpec};
use super::CaptureError;
use crate::geom::{pose_from_rt, CameraModel, Pose};

/// Bounding sphere of the object (board frame, or camera frame without a board).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoundSphere {
    /// Centre, metres.
    pub center: [f64; 3],
    /// Radius, metres.
    pub radius: f64,
}

/// The fields of `gt/truth.json` that umbra reads and writes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Intrinsic matrix, row-major.
    #[serde(rename = "K")]
    pub k: [[f64; 3]; 3],
    /// `k1 k2 p1 p2 k3`.
    pub dist: [f64; 5],
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Board-to-camera rotation (absent without a board).
    #[serde(rename = "R", default, skip_serializing_if = "Option::is_none")]
    pub r: Option<[[f64; 3]; 3]>,
    /// Board-to-camera translation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<[f64; 3]>,
    /// Light positions (or directions toward the light), camera frame.
    pub lights_camera: Vec<[f64; 3]>,
    /// The same in the board frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lights_board: Option<Vec<[f64; 3]>>,
    /// Point or directional.
    #[serde(default)]
    pub light_kind: LightKind,
    /// Calibration pins.
    #[serde(default)]
    pub pins: Vec<PinTruth>,
    /// Bounding sphere.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_bound: Option<BoundSphere>,
    /// Poses of the `calib/` photos (board to camera), in file order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calib_poses: Option<Vec<PoseTruth>>,
}

/// A pin as recorded in truth (the radius is a renderer fact).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PinTruth {
    /// Foot, board x y.
    pub at: [f64; 2],
    /// Height, metres.
    pub height: f64,
    /// Radius of the rendered cylinder, metres.
    #[serde(default)]
    pub radius: Option<f64>,
}

impl From<&PinTruth> for PinSpec {
    fn from(p: &PinTruth) -> Self {
        PinSpec { at: p.at, height: p.height }
    }
}

/// A recorded pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseTruth {
    /// Rotation, row-major.
    #[serde(rename = "R")]
    pub r: [[f64; 3]; 3],
    /// Translation, metres.
    pub t: [f64; 3],
}

impl GroundTruth {
    /// Reads and parses `truth.json`.
    pub fn read(path: &Path) -> Result<Self, CaptureError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| CaptureError::Io { path: path.to_path_buf(), source })?;
        serde_json::from_str(&text).map_err(|e| CaptureError::Invalid {
            path: path.to_path_buf(),
            msg: format!("line {} column {}: {e}", e.line(), e.column()),
        })
    }

    /// The true camera.
    pub fn camera(&self) -> CameraModel {
        CameraModel {
            width: self.width,
            height: self.height,
            fx: self.k[0][0],
            fy: self.k[1][1],
            cx: self.k[0][2],
            cy: self.k[1][2],
            dist: self.dist,
        }
    }

    /// The true board pose, when there is a board.
    pub fn cam_from_board(&self) -> Option<Pose> {
        Some(pose_from_rt(self.r.as_ref()?, self.t.as_ref()?))
    }
}
