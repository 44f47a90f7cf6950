//! OpenCV's chessboard detector, `findChessboardCornersSB`, as an alternative to the built-in
//! one (cargo feature `opencv`; `umbra calibrate intrinsics --detector opencv`).
//!
//! The photo goes to OpenCV as the same 8-bit grey picture the built-in detector works on
//! (the grey linear image encoded back with the camera's sRGB-like curve, then rounded), and
//! the flags ask for its most accurate mode: `CALIB_CB_NORMALIZE_IMAGE` (histogram
//! equalisation first), `CALIB_CB_EXHAUSTIVE` (a wider search for hard boards) and
//! `CALIB_CB_ACCURACY` (the image upsampled before the sub-pixel fit, against aliasing).
//!
//! **Convention.** OpenCV puts the centre of the top-left pixel at (0, 0), as umbra does
//! (`docs/conventions.md`), so the corners are taken as they come; `tests/opencv_detector.rs`
//! measures the offset against `umbra synth`'s true projections. OpenCV's corner order (row
//! by row of the pattern size, with its own choice of origin) is replaced by umbra's board
//! frame with the rule the built-in detector applies (`grid::order_board`), so both
//! detectors give the same [`BoardDetection`] and the solver downstream is one.

use ::opencv::core::{Mat, Point2f, Size, Vector};
use nalgebra::Vector2;

use super::{
    encoded_plane, gaussian_blur, linear_plane, local_square_px, median_square_px, order_board,
    BoardDetection,
};
use crate::capture::config::BoardSpec;
use crate::capture::image_io::ImageF32;

/// What can go wrong in the OpenCV detector.
#[derive(Debug, thiserror::Error)]
pub enum OpenCvError {
    /// The image or board cannot be handed to OpenCV.
    #[error("{0}")]
    Input(String),
    /// OpenCV itself reported an error.
    #[error("OpenCV: {0}")]
    Cv(#[from] ::opencv::Error),
}

/// `findChessboardCornersSB`'s flags: see the module doc.
const SB_FLAGS: i32 = ::opencv::calib3d::CALIB_CB_NORMALIZE_IMAGE
    | ::opencv::calib3d::CALIB_CB_EXHAUSTIVE
    | ::opencv::calib3d::CALIB_CB_ACCURACY;

/// Finds the board's inner corners with OpenCV's `findChessboardCornersSB`, in umbra's board
/// order; `Ok(None)` when OpenCV finds no complete board of the given size. `window_px` is
/// empty: OpenCV's fit has no window of umbra's kind.
pub fn detect_chessboard_opencv(
    img: &ImageF32,
    board: &BoardSpec,
) -> Result<Option<BoardDetection>, OpenCvError> {
    let (n0, n1) = (board.inner_corners[0] as usize, board.inner_corners[1] as usize);
    if n0 < 2 || n1 < 2 {
        return Err(OpenCvError::Input(format!("{n0} x {n1} inner corners: need at least 2 x 2")));
    }
    let linear = linear_plane(img).map_err(|e| OpenCvError::Input(e.to_string()))?;
    let grey = encoded_plane(&linear).map_err(|e| OpenCvError::Input(e.to_string()))?;
    let bytes: Vec<u8> = grey.data.iter().map(|&v| (v * 255.0).round().clamp(0.0, 255.0) as u8).collect();
    let (rows, cols) = (to_i32(grey.h)?, to_i32(grey.w)?);
    let mat = Mat::new_rows_cols_with_data(rows, cols, &bytes)?;
    let mut found_px: Vector<Point2f> = Vector::new();
    let pattern = Size::new(to_i32(n0)?, to_i32(n1)?);
    if !::opencv::calib3d::find_chessboard_corners_sb(&mat, pattern, &mut found_px, SB_FLAGS)? {
        return Ok(None);
    }
    if found_px.len() != n0 * n1 {
        return Ok(None);
    }
    let pts: Vec<Vector2<f64>> = found_px.iter().map(|p| Vector2::new(p.x as f64, p.y as f64)).collect();
    // OpenCV's order: `n1` rows of `n0` corners each.
    let rows_px: Vec<Vec<Vector2<f64>>> = pts.chunks(n0).map(<[_]>::to_vec).collect();
    // The board-frame rule reads the squares' brightness on the image the built-in detector
    // uses for it (same blur), so both detectors pick the same origin.
    let scale = (grey.w.min(grey.h) as f64 / 480.0).max(1.0);
    let light = gaussian_blur(&grey, 0.7 * scale);
    let Some((corners_px, ambiguous)) = order_board(&rows_px, &light, n0, n1) else { return Ok(None) };
    let square_px = median_square_px(&local_square_px(&corners_px, n0, n1));
    Ok(Some(BoardDetection { corners_px, square_px, window_px: Vec::new(), ambiguous }))
}

fn to_i32(n: usize) -> Result<i32, OpenCvError> {
    i32::try_from(n).map_err(|_| OpenCvError::Input(format!("{n} is too large for OpenCV")))
}
