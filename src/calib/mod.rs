//! Calibration stage: camera intrinsics from checkerboard photos.
//!
//! - [`corners`]: finds the board's inner corners in a photo, in board order
//!   (`docs/capture-format.md`, "Frames"), refined to sub-pixel accuracy.
//! - [`intrinsics`]: Zhang's closed form, then Levenberg-Marquardt over the OpenCV
//!   five-term model and every view's pose, with outlier rejection, uncertainty,
//!   model selection and cross-validation.
//! - [`synthetic`]: board views through a known camera, for tests and benchmarks.
//! - [`export`]: `camera.json`, COLMAP `cameras.txt` and mrcal `.cameramodel` files.
//! - [`colmap`]: a whole COLMAP sparse model (cameras, board poses, corners) and a rig PLY.
//! - [`corners_file`]: mrcal's corners file (`filename x y level`), written and read.
//! - [`views`]: a calibration that keeps its corners, and views from a corners file.
//!
//! - [`ground`]: the board pose in the fixed view and the ground plane with its uncertainty.
//! - [`lights`]: point and directional lights from the shadows of vertical pins.
//! - [`shading`]: point lights from the irradiance falloff on the board's white squares.
//! - [`rig`]: [`calibrate_rig`], the whole rig of a capture (camera, ground, lights).
//! - [`build`]: [`build_rig`], the one builder of the [`crate::rig::Rig`]: calibrated, given or
//!   from ground truth.
//! - [`file`]: the schema of `calibration.json`.

pub mod build;
pub mod colmap;
pub mod corners;
pub mod corners_file;
pub mod export;
pub mod file;
pub mod ground;
pub mod intrinsics;
pub mod lights;
pub(crate) mod lm;
pub mod report;
pub mod rig;
mod rig_pins;
mod rig_shading;
pub mod shading;
pub mod synthetic;
pub mod views;

pub use build::{
    build_rig, build_rig_detailed, CalibSources, Calibration, RigFrom, TRUTH_CALIBRATION_WARNING,
};
pub use corners::{detect_chessboard, BoardDetection, DetectOptions, Detector};
pub use intrinsics::{calibrate, calibrate_from_corners, CalibOptions, IntrinsicsReport, K3Mode};
pub use rig::{calibrate_rig, CombineShading, RigCalibration, RigOptions};

/// What can go wrong in calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// The image cannot be used (size, channels).
    #[error("unusable image: {0}")]
    BadImage(String),
    /// The board description cannot be used.
    #[error("bad board: {0}")]
    BadBoard(String),
    /// Too little data for the requested model.
    #[error("cannot calibrate: {0}")]
    Underdetermined(String),
    /// The solver did not reach a usable solution.
    #[error("calibration failed: {0}")]
    Solve(String),
    /// The known ground surface (`[ground] file`) cannot be used.
    #[error(transparent)]
    Ground(#[from] crate::ground::GroundError),
    /// Reading the capture (its ground truth).
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    /// OpenCV's chessboard detector failed on a photo.
    #[cfg(feature = "opencv")]
    #[error("{file}: OpenCV chessboard detector")]
    OpenCv {
        /// The photo's name.
        file: String,
        /// What OpenCV or the hand-over to it reported.
        #[source]
        source: corners::opencv::OpenCvError,
    },
    /// Reading or writing a camera file.
    #[error("{path}: {msg}")]
    File {
        /// The file.
        path: std::path::PathBuf,
        /// What went wrong.
        msg: String,
    },
}

/// The upper median of `v` (reordered; 0 when empty).
pub(crate) fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let m = v.len() / 2;
    *v.select_nth_unstable_by(m, f64::total_cmp).1
}
