//! mrcal's corners file (`mrgingham`'s output, `mrcal-calibrate-cameras --corners-cache`):
//! one line per corner, `filename x y level`, in the board's row-major order, and
//! `filename - -` for an image where no board was found. `level` is the image pyramid level
//! the corner came from (0: full resolution; mrcal weighs a corner by `0.5^level`), `-` for a
//! corner to ignore.
//!
//! Pixel coordinates are umbra's, OpenCV's and mrcal's (top-left pixel centre at 0, 0).
//! umbra's board order (`j * n0 + i`, `docs/capture-format.md`) is row-major with `n0`
//! corners per row, which is mrcal's order for `--object-width-n n0 --object-height-n n1`.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::Vector2;

use super::intrinsics::ViewCorners;
use super::CalibError;
use crate::io::write_atomic;

/// One image's corners: every board corner in board order, `None` where not seen; an empty
/// list when no board was found.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageCorners {
    /// File name, as written in the file.
    pub file: String,
    /// Corners in board order.
    pub corners_px: Vec<Option<Vector2<f64>>>,
}

fn file_err(path: &Path, msg: impl std::fmt::Display) -> CalibError {
    CalibError::File { path: path.to_path_buf(), msg: msg.to_string() }
}

/// The text of a corners file of `views` (full boards or none, as the detectors give them).
pub fn corners_text(views: &[ViewCorners]) -> String {
    let mut s = String::from("# filename x y level\n");
    for v in views {
        if v.pixels.is_empty() {
            let _ = writeln!(s, "{} - -", v.file);
        }
        for p in &v.pixels {
            // Shortest text that reads back to the same f64.
            let _ = writeln!(s, "{} {} {} 0", v.file, p.x, p.y);
        }
    }
    s
}

/// Writes a corners file.
pub fn write_corners(path: &Path, views: &[ViewCorners]) -> Result<(), CalibError> {
    write_atomic(path, corners_text(views).as_bytes()).map_err(|e| file_err(path, e))
}

/// Parses a corners file. Lines of one image must be consecutive; an image with corners
/// must have `n_corners` lines.
pub fn parse_corners(text: &str, n_corners: usize) -> Result<Vec<ImageCorners>, String> {
    let mut out: Vec<ImageCorners> = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() < 3 {
            return Err(format!("line {}: expected `filename x y [level]`, got `{line}`", ln + 1));
        }
        let new_image = out.last().is_none_or(|l| l.file != f[0]);
        if new_image {
            if out.iter().any(|l| l.file == f[0]) {
                return Err(format!("line {}: {}'s corners are not consecutive", ln + 1, f[0]));
            }
            out.push(ImageCorners { file: f[0].to_string(), corners_px: Vec::new() });
        }
        let img = out.last_mut().ok_or("no image")?;
        if f[1] == "-" {
            if !img.corners_px.is_empty() {
                return Err(format!("line {}: `{} - -` after corners of the same image", ln + 1, f[0]));
            }
            continue;
        }
        let num = |s: &str| s.parse::<f64>().map_err(|e| format!("line {}: {s}: {e}", ln + 1));
        let p = Vector2::new(num(f[1])?, num(f[2])?);
        let skip = f.get(3).is_some_and(|l| *l == "-");
        img.corners_px.push((!skip).then_some(p));
    }
    for img in &out {
        if !img.corners_px.is_empty() && img.corners_px.len() != n_corners {
            return Err(format!("{}: {} corners, the board has {n_corners}", img.file, img.corners_px.len()));
        }
    }
    Ok(out)
}

/// Reads a corners file.
pub fn read_corners(path: &Path, n_corners: usize) -> Result<Vec<ImageCorners>, CalibError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e))?;
    parse_corners(&text, n_corners).map_err(|m| file_err(path, m))
}
