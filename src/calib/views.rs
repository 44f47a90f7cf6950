//! An intrinsic calibration that keeps the corners it solved from (for the COLMAP model and
//! the corners file), and views read from a corners file.
//!
//! The detector gives full boards in umbra's board order (`docs/capture-format.md`,
//! "Frames"), or nothing.

use nalgebra::Vector2;
use rayon::prelude::*;

use super::corners::{detect_chessboard, DetectOptions, Detector};
use super::corners_file::ImageCorners;
use super::intrinsics::{board_points, calibrate_from_corners, CalibOptions, IntrinsicsReport, ViewCorners};
use super::CalibError;
use crate::capture::config::BoardSpec;
use crate::capture::image_io::ImageF32;

/// Detects the board in every image (in parallel) with `detector` (`opts` are the built-in
/// detector's settings): one entry per image, in order, with no corners where no board was
/// found. Also returns the detection's wall time, seconds.
pub fn detect_views(
    images: &[(String, ImageF32)],
    board: &BoardSpec,
    detector: Detector,
    opts: &DetectOptions,
) -> Result<(Vec<ViewCorners>, f64), CalibError> {
    let t0 = std::time::Instant::now();
    let found: Vec<Result<Option<Vec<Vector2<f64>>>, CalibError>> = images
        .par_iter()
        .map(|(_name, im)| {
            let det = match detector {
                Detector::Builtin => detect_chessboard(im, board, opts)?,
                #[cfg(feature = "opencv")]
                Detector::OpenCv => super::corners::opencv::detect_chessboard_opencv(im, board)
                    .map_err(|source| CalibError::OpenCv { file: _name.clone(), source })?,
            };
            Ok(det.map(|d| d.corners_px))
        })
        .collect();
    let pts = board_points(board);
    let mut views = Vec::with_capacity(images.len());
    for ((name, _), det) in images.iter().zip(found) {
        let pixels = det?.unwrap_or_default();
        let board_pts = if pixels.is_empty() { Vec::new() } else { pts.clone() };
        views.push(ViewCorners { file: name.clone(), board_pts, pixels });
    }
    Ok((views, t0.elapsed().as_secs_f64()))
}

/// The views of a corners file, in the file's order: each image's seen corners with their
/// board points.
pub fn views_from_corners(corners: &[ImageCorners], board: &BoardSpec) -> Vec<ViewCorners> {
    let pts = board_points(board);
    corners
        .iter()
        .map(|c| {
            let (board_pts, pixels) =
                c.corners_px.iter().zip(&pts).filter_map(|(p, b)| p.map(|p| (*b, p))).unzip();
            ViewCorners { file: c.file.clone(), board_pts, pixels }
        })
        .collect()
}

/// [`super::calibrate`], also returning the corners it solved from.
pub fn calibrate_with(
    images: &[(String, ImageF32)],
    board: &BoardSpec,
    opts: &CalibOptions,
) -> Result<(IntrinsicsReport, Vec<ViewCorners>), CalibError> {
    let first = images.first().ok_or_else(|| CalibError::Underdetermined("no images".into()))?;
    let (width, height) = (first.1.width, first.1.height);
    if let Some((name, _)) = images.iter().find(|(_, im)| im.width != width || im.height != height) {
        return Err(CalibError::BadImage(format!(
            "{name}: size differs from {}'s {width} x {height}",
            first.0
        )));
    }
    let (views, detect_s) = detect_views(images, board, opts.detector, &opts.detect)?;
    let mut report = calibrate_from_corners(&views, width, height, opts)?;
    report.detect_s = detect_s;
    Ok((report, views))
}
