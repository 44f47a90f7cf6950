//! What a spheres calibration keeps for `calibration.json` (its `spheres` table) and for the
//! picture `calib/spheres.png`: each sphere's outline and 3D centre, and per light the
//! highlight taken on each sphere, its sigma, the highlight the solved light predicts and
//! the distance between the two.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{Outline, SphereHit, SpheresCalibration};

/// One light's spheres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpheresReportLight {
    /// The photo, relative to the capture's folder (`lightcal/003.png`).
    pub photo: String,
    /// Each sphere with a highlight.
    pub hits: Vec<SphereHit>,
}

/// `calibration.json`'s `spheres`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpheresReport {
    /// One outline per `[[lights.spheres]]`.
    pub outlines: Vec<Outline>,
    /// Sphere centres, camera frame, metres (perspective only).
    pub centres_cam: Vec<Option<[f64; 3]>>,
    /// The view was taken as orthographic (no camera model).
    pub orthographic: bool,
    /// One per light, in `lights/` order.
    pub lights: Vec<SpheresReportLight>,
}

impl SpheresReport {
    /// The worst residual of any sphere in any light, px (0 without hits).
    pub fn worst_residual_px(&self) -> f64 {
        self.lights
            .iter()
            .flat_map(|l| &l.hits)
            .map(|h| h.residual_px)
            .filter(|r| r.is_finite())
            .fold(0.0, f64::max)
    }
}

impl SpheresCalibration {
    /// The report, photos named relative to `root` (the capture's folder).
    pub fn report(&self, root: &Path) -> SpheresReport {
        SpheresReport {
            outlines: self.outlines.clone(),
            centres_cam: self.centres_cam.clone(),
            orthographic: self.orthographic,
            lights: self
                .lights
                .iter()
                .map(|l| SpheresReportLight {
                    photo: l.photo.strip_prefix(root).unwrap_or(&l.photo).display().to_string(),
                    hits: l.hits.clone(),
                })
                .collect(),
        }
    }
}
