//! Camera files: umbra's `camera.json`, COLMAP's `cameras.txt`, mrcal's `.cameramodel`.
//!
//! Pixel conventions: umbra, OpenCV and mrcal put the centre of the top-left pixel at (0, 0);
//! COLMAP puts it at (0.5, 0.5), so its `cx`, `cy` are ours plus 0.5. COLMAP's
//! `FULL_OPENCV` is OpenCV's rational model `fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6`, equal to
//! the five-term model when `k4 = k5 = k6 = 0`. mrcal's `LENSMODEL_OPENCV5` intrinsics are
//! `fx fy cx cy k1 k2 p1 p2 k3`; its `extrinsics` are `rt_cam_ref` (rotation vector, then
//! translation), zero for a lone camera.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::intrinsics::{
    CrossValidation, IntrinsicsReport, ModelChoice, Outlier, ProjectionUncertainty, Stddev, ViewReport,
};
use super::CalibError;
use crate::geom::CameraModel;

/// The `camera.json` written by `umbra calibrate intrinsics`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CameraJson {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Always `"opencv5"`.
    pub model: String,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (top-left pixel centre at 0).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// `k1 k2 p1 p2 k3`.
    pub dist: [f64; 5],
    /// sqrt of the mean squared 2D reprojection error over the used corners, pixels.
    pub rms_px: f64,
    /// One standard deviation of each parameter.
    pub stddev: Stddev,
    /// Per image.
    pub views: Vec<ViewReport>,
    /// Rejected corners.
    pub outliers: Vec<Outlier>,
    /// Distortion model chosen.
    pub model_choice: ModelChoice,
    /// Two-halves cross-validation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cross_validation: Option<CrossValidation>,
    /// Projection uncertainty, pixels.
    pub projection_uncertainty: ProjectionUncertainty,
    /// Problems found.
    pub warnings: Vec<String>,
}

impl CameraJson {
    /// From a calibration report.
    pub fn from_report(r: &IntrinsicsReport) -> Self {
        let c = &r.camera;
        Self {
            width: c.width,
            height: c.height,
            model: "opencv5".into(),
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            dist: c.dist,
            rms_px: r.rms_px,
            stddev: r.stddev.clone(),
            views: r.views.clone(),
            outliers: r.outliers.clone(),
            model_choice: r.model.clone(),
            cross_validation: r.cross_validation.clone(),
            projection_uncertainty: r.projection_uncertainty.clone(),
            warnings: r.warnings.clone(),
        }
    }

    /// The camera model it describes.
    pub fn camera(&self) -> CameraModel {
        CameraModel {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            dist: self.dist,
        }
    }
}

fn file_err(path: &Path, msg: impl std::fmt::Display) -> CalibError {
    CalibError::File { path: path.to_path_buf(), msg: msg.to_string() }
}

fn write_text(path: &Path, text: &str) -> Result<(), CalibError> {
    std::fs::write(path, text).map_err(|e| file_err(path, e))
}

/// Writes `camera.json`. NaN values (views not detected) become `null`.
pub fn write_camera_json(path: &Path, cam: &CameraJson) -> Result<(), CalibError> {
    let text = serde_json::to_string_pretty(cam).map_err(|e| file_err(path, e))?;
    write_text(path, &(text + "\n"))
}

/// COLMAP `cameras.txt` text, camera id 1, `FULL_OPENCV`.
pub fn colmap_text(c: &CameraModel) -> String {
    let d = c.dist;
    format!(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n# Number of cameras: 1\n\
         1 FULL_OPENCV {} {} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} 0 0 0\n",
        c.width,
        c.height,
        c.fx,
        c.fy,
        c.cx + 0.5,
        c.cy + 0.5,
        d[0],
        d[1],
        d[2],
        d[3],
        d[4]
    )
}

/// Writes COLMAP's `cameras.txt`.
pub fn write_colmap(path: &Path, c: &CameraModel) -> Result<(), CalibError> {
    write_text(path, &colmap_text(c))
}

/// Reads the first camera of a COLMAP `cameras.txt` (`FULL_OPENCV`, `OPENCV` or `PINHOLE`).
pub fn parse_colmap(text: &str) -> Result<CameraModel, String> {
    let line =
        text.lines().map(str::trim).find(|l| !l.is_empty() && !l.starts_with('#')).ok_or("no camera line")?;
    let f: Vec<&str> = line.split_whitespace().collect();
    if f.len() < 4 {
        return Err(format!("short camera line: {line}"));
    }
    let num = |s: &str| s.parse::<f64>().map_err(|e| format!("{s}: {e}"));
    let p: Vec<f64> = f[4..].iter().map(|s| num(s)).collect::<Result<_, _>>()?;
    let (w, h) =
        (f[2].parse::<u32>().map_err(|e| e.to_string())?, f[3].parse::<u32>().map_err(|e| e.to_string())?);
    let need = |n: usize| {
        if p.len() < n {
            Err(format!("{} needs {n} parameters, has {}", f[1], p.len()))
        } else {
            Ok(())
        }
    };
    let (fx, fy, cx, cy, dist) = match f[1] {
        "FULL_OPENCV" => {
            need(12)?;
            if p[9] != 0.0 || p[10] != 0.0 || p[11] != 0.0 {
                return Err("FULL_OPENCV with k4..k6 != 0 is not the five-term model".into());
            }
            (p[0], p[1], p[2], p[3], [p[4], p[5], p[6], p[7], p[8]])
        }
        "OPENCV" => {
            need(8)?;
            (p[0], p[1], p[2], p[3], [p[4], p[5], p[6], p[7], 0.0])
        }
        "PINHOLE" => {
            need(4)?;
            (p[0], p[1], p[2], p[3], [0.0; 5])
        }
        m => return Err(format!("COLMAP model {m} is not supported")),
    };
    Ok(CameraModel { width: w, height: h, fx, fy, cx: cx - 0.5, cy: cy - 0.5, dist })
}

/// Reads a COLMAP `cameras.txt`.
pub fn read_colmap(path: &Path) -> Result<CameraModel, CalibError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e))?;
    parse_colmap(&text).map_err(|m| file_err(path, m))
}

/// mrcal `.cameramodel` text (`LENSMODEL_OPENCV5`, identity extrinsics).
pub fn mrcal_text(c: &CameraModel) -> String {
    let d = c.dist;
    format!(
        "# generated by umbra calibrate intrinsics\n{{\n    'lensmodel':  'LENSMODEL_OPENCV5',\n\
         \x20   # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....\n\
         \x20   'intrinsics': [ {:.17e}, {:.17e}, {:.17e}, {:.17e}, {:.17e}, {:.17e}, {:.17e}, {:.17e}, {:.17e},],\n\
         \x20   # extrinsics are rt_fromref\n    'extrinsics': [ 0, 0, 0, 0, 0, 0,],\n\
         \x20   'imagersize': [ {}, {},],\n}}\n",
        c.fx, c.fy, c.cx, c.cy, d[0], d[1], d[2], d[3], d[4], c.width, c.height
    )
}

/// Writes an mrcal `.cameramodel`.
pub fn write_mrcal(path: &Path, c: &CameraModel) -> Result<(), CalibError> {
    write_text(path, &mrcal_text(c))
}

fn list_after(text: &str, key: &str) -> Result<Vec<f64>, String> {
    let quoted = [format!("'{key}'"), format!("\"{key}\"")];
    let at = quoted.iter().find_map(|q| text.find(q.as_str())).ok_or(format!("no {key}"))?;
    let rest = &text[at..];
    let open = rest.find('[').ok_or(format!("{key}: no list"))?;
    let close = rest[open..].find(']').ok_or(format!("{key}: unterminated list"))? + open;
    rest[open + 1..close]
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<f64>().map_err(|e| format!("{key}: {s}: {e}")))
        .collect()
}

/// Reads an mrcal `.cameramodel` with `LENSMODEL_OPENCV4` or `LENSMODEL_OPENCV5`.
pub fn parse_mrcal(text: &str) -> Result<CameraModel, String> {
    // Comments first: they may hold brackets.
    let clean: String =
        text.lines().map(|l| l.split('#').next().unwrap_or("")).collect::<Vec<_>>().join("\n");
    let lens = if clean.contains("LENSMODEL_OPENCV5") {
        5
    } else if clean.contains("LENSMODEL_OPENCV4") {
        4
    } else {
        return Err("only LENSMODEL_OPENCV4 and LENSMODEL_OPENCV5 are supported".into());
    };
    let intr = list_after(&clean, "intrinsics")?;
    let size = list_after(&clean, "imagersize")?;
    if intr.len() != 4 + lens || size.len() != 2 {
        return Err(format!("{} intrinsics and {} imagersize values", intr.len(), size.len()));
    }
    let mut dist = [0.0; 5];
    dist[..lens].copy_from_slice(&intr[4..]);
    Ok(CameraModel {
        width: size[0] as u32,
        height: size[1] as u32,
        fx: intr[0],
        fy: intr[1],
        cx: intr[2],
        cy: intr[3],
        dist,
    })
}

/// Reads an mrcal `.cameramodel`.
pub fn read_mrcal(path: &Path) -> Result<CameraModel, CalibError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e))?;
    parse_mrcal(&text).map_err(|m| file_err(path, m))
}
