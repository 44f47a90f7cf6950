//! Chessboard inner-corner detection, ordering by the board-frame rule, sub-pixel refinement.
//!
//! 1. **Saddle response.** The grey image is blurred (Gaussian, `sigma`) and the Hessian
//!    `H = [[Ixx, Ixy], [Ixy, Iyy]]` is taken by finite differences. An X-junction is a saddle
//!    of intensity, `det H < 0`; the response is `S = max(0, -det H)`. At an ideal blurred
//!    X-junction `S = 16 phi(0)^4 c^2` while an L-corner (the outer corner of a black square on
//!    the white margin) gives 1/16 of it, and straight edges give 0.
//! 2. **Ring test.** Around each local maximum of `S` the lightly blurred image is sampled on a
//!    circle. A chessboard corner has exactly four sign changes about the mid level, and is
//!    centrally symmetric (`I(theta) = I(theta + pi)`, true under any perspective since both
//!    edges are straight lines through the point). The sign changes give the two edge
//!    directions and the axis of the bright sectors (the corner's polarity).
//! 3. **Grid growing.** From a seed, neighbours are found along the four edge directions; then
//!    each empty cell next to the grid is predicted by a homography fitted to the labelled
//!    cells around it and filled with the nearest candidate of the right polarity (edge
//!    neighbours have opposite polarity) within 0.3 of the local spacing.
//! 4. **Board frame.** The grid is cut to the expected size and ordered by
//!    `docs/capture-format.md`: `x` along the `inner_corners[0]` side, inner square (0, 0)
//!    black (the origin is the inner corner next to a black corner square), and right-handed
//!    with `z` toward the camera, which in pixel coordinates (v down) means
//!    `cross(d_u/dx, d_u/dy) < 0`.
//! 5. **Sub-pixel refinement** by gradient orthogonality (as OpenCV's `cornerSubPix`): the
//!    corner `q` minimises `sum_i w_i (g_i . (q - p_i))^2` over a window, since at every pixel
//!    `p_i` near an ideal corner the gradient `g_i` is zero or orthogonal to `p_i - q`. The
//!    window half-size is a fraction of the local square size in pixels: a fixed large window
//!    reaches the next corner on foreshortened views and biases the result. The gradients are
//!    taken on *linear* light (blurred by `refine_sigma_px`), where a pixel on an edge is the
//!    area-weighted mean of the two squares, so the edge profile is antisymmetric about the
//!    edge whatever its sub-pixel phase. On the sRGB-like encoding used for steps 1-4 the
//!    profile is skewed and the refined corner moves with the edge's sub-pixel phase: on
//!    boards from the rig renderer the corners were 0.042 px RMS (2D) from the true
//!    projections with sRGB gradients, 0.020 px on linear light, and 0.038 against 0.022 px on
//!    the independently rendered rig-chair photos (`tests/calib_intrinsics.rs`).
//!
//! Steps 1-2 are in [`saddle`], 3-4 in [`grid`], 5 in [`refine`]; this file holds the
//! options, the image planes and [`detect_chessboard`], which runs them in order. With the
//! cargo feature `opencv`, `opencv` holds the alternative: OpenCV's `findChessboardCornersSB`,
//! ordered by the same board-frame rule (a [`Detector`] picks one).

use nalgebra::{Matrix2, Matrix3, SMatrix, Vector2, Vector3};

use crate::capture::config::BoardSpec;
use crate::capture::image_io::ImageF32;

use super::CalibError;

mod grid;
#[cfg(feature = "opencv")]
pub mod opencv;
mod refine;
mod saddle;

pub use grid::fit_homography;
use grid::*;
use refine::*;
use saddle::*;

/// Settings of [`detect_chessboard`]; the defaults are measured on the OpenCV sample photos
/// and the rendered rig boards.
#[derive(Clone, Debug)]
pub struct DetectOptions {
    /// Blur of the saddle response, pixels (scaled up for images larger than 640 x 480).
    pub sigma_px: f64,
    /// Sub-pixel window half-size as a fraction of the local square size.
    pub window_fraction: f64,
    /// Smallest and largest sub-pixel window half-size, pixels.
    pub window_limits: (usize, usize),
    /// Sub-pixel refinement off (for tests of the raw detector).
    pub refine: bool,
    /// Blur of the linear-light image whose gradients refine the corners, pixels (scaled
    /// like `sigma_px`).
    pub refine_sigma_px: f64,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self {
            sigma_px: 1.5,
            window_fraction: 0.3,
            window_limits: (2, 10),
            refine: true,
            refine_sigma_px: 1.4,
        }
    }
}

/// Which chessboard detector finds the corners of the calibration photos.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Detector {
    /// umbra's own ([`detect_chessboard`]).
    #[default]
    Builtin,
    /// OpenCV's `findChessboardCornersSB` (`opencv::detect_chessboard_opencv`).
    #[cfg(feature = "opencv")]
    OpenCv,
}

/// A detected board: every inner corner, in board order.
#[derive(Clone, Debug)]
pub struct BoardDetection {
    /// Pixel positions; corner `(i, j)` (board point `(i s, j s, 0)`) is at `j * n0 + i`.
    pub corners_px: Vec<Vector2<f64>>,
    /// Median over the corners of the distance to the nearest grid neighbour, pixels.
    pub square_px: f64,
    /// Sub-pixel window half-size used for each corner, pixels; empty from a detector that
    /// has no such window (OpenCV's).
    pub window_px: Vec<usize>,
    /// True when the board's symmetry leaves the origin ambiguous (both counts odd or both
    /// even): the corner order is then one of two, picked deterministically.
    pub ambiguous: bool,
}

/// A single-channel f32 image plane.
#[derive(Clone, Debug)]
pub(crate) struct Plane {
    pub w: usize,
    pub h: usize,
    pub data: Vec<f32>,
}

impl Plane {
    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.w + x]
    }

    /// Bilinear sample, clamped at the borders.
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> f32 {
        let xc = x.clamp(0.0, (self.w - 1) as f64);
        let yc = y.clamp(0.0, (self.h - 1) as f64);
        let x0 = (xc.floor() as usize).min(self.w.saturating_sub(2));
        let y0 = (yc.floor() as usize).min(self.h.saturating_sub(2));
        let fx = (xc - x0 as f64) as f32;
        let fy = (yc - y0 as f64) as f32;
        let a = self.at(x0, y0);
        let b = self.at(x0 + 1, y0);
        let c = self.at(x0, y0 + 1);
        let d = self.at(x0 + 1, y0 + 1);
        a + (b - a) * fx + (c - a) * fy + (a - b - c + d) * fx * fy
    }
}

/// Separable Gaussian blur with clamped borders.
pub(crate) fn gaussian_blur(p: &Plane, sigma: f64) -> Plane {
    if sigma <= 0.0 {
        return p.clone();
    }
    let r = (3.0 * sigma).ceil() as isize;
    let mut k: Vec<f32> = (-r..=r).map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32).collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    let (w, h) = (p.w as isize, p.h as isize);
    let mut tmp = vec![0f32; p.data.len()];
    // Rows are padded by edge replication once, so the tap loop has no bounds logic.
    let mut padded = vec![0f32; p.w + 2 * r as usize];
    for y in 0..h as usize {
        let row = &p.data[y * p.w..(y + 1) * p.w];
        let (first, last) = (row[0], row[p.w - 1]);
        padded[..r as usize].fill(first);
        padded[r as usize..r as usize + p.w].copy_from_slice(row);
        padded[r as usize + p.w..].fill(last);
        let dst = &mut tmp[y * p.w..(y + 1) * p.w];
        for (x, d) in dst.iter_mut().enumerate() {
            *d = padded[x..x + k.len()].iter().zip(&k).map(|(a, b)| a * b).sum();
        }
    }
    let mut out = vec![0f32; p.data.len()];
    for y in 0..h {
        for (ki, kv) in k.iter().enumerate() {
            let yy = (y + ki as isize - r).clamp(0, h - 1);
            let src = &tmp[(yy * w) as usize..((yy + 1) * w) as usize];
            let dst = &mut out[(y * w) as usize..((y + 1) * w) as usize];
            for (d, s) in dst.iter_mut().zip(src) {
                *d += kv * s;
            }
        }
    }
    Plane { w: p.w, h: p.h, data: out }
}

fn to_plane(img: &ImageF32) -> Result<Plane, CalibError> {
    encoded_plane(&linear_plane(img)?)
}

/// `linear` decoded back to the camera's sRGB-like encoding: the corner geometry does not
/// depend on it, but noise is then uniform across dark and bright squares, as the sensor and
/// JPEG coder left it.
fn encoded_plane(linear: &Plane) -> Result<Plane, CalibError> {
    let (w, h) = (linear.w, linear.h);
    if w < 16 || h < 16 {
        return Err(CalibError::BadImage(format!("{w} x {h} image with {} values", linear.data.len())));
    }
    const LUT_N: usize = 1 << 16;
    let lut: Vec<f32> =
        (0..=LUT_N).map(|i| crate::capture::image_io::linear_to_srgb(i as f32 / LUT_N as f32)).collect();
    let data = linear.data.iter().map(|&v| lut[(v * LUT_N as f32) as usize]).collect();
    Ok(Plane { w, h, data })
}

/// The grey linear-light plane of `img`, clipped to [0, 1].
fn linear_plane(img: &ImageF32) -> Result<Plane, CalibError> {
    let grey = if img.channels == 1 {
        std::borrow::Cow::Borrowed(img)
    } else {
        std::borrow::Cow::Owned(img.to_grey())
    };
    let (w, h) = (grey.width as usize, grey.height as usize);
    if grey.data.len() != w * h {
        return Err(CalibError::BadImage(format!("{w} x {h} image with {} values", grey.data.len())));
    }
    Ok(Plane { w, h, data: grey.data.iter().map(|v| v.clamp(0.0, 1.0)).collect() })
}

/// Finds the board's inner corners in a grey (or colour) linear image; `Ok(None)` when no
/// complete board of the given size is seen.
pub fn detect_chessboard(
    img: &ImageF32,
    board: &BoardSpec,
    opts: &DetectOptions,
) -> Result<Option<BoardDetection>, CalibError> {
    let (n0, n1) = (board.inner_corners[0] as usize, board.inner_corners[1] as usize);
    if n0 < 2 || n1 < 2 {
        return Err(CalibError::BadBoard(format!("{n0} x {n1} inner corners: need at least 2 x 2")));
    }
    // Linear light for the sub-pixel refinement, its encoding for everything before it.
    let linear = linear_plane(img)?;
    let grey = encoded_plane(&linear)?;
    let scale = (grey.w.min(grey.h) as f64 / 480.0).max(1.0);
    let sigma = opts.sigma_px * scale;
    let light = gaussian_blur(&grey, 0.7 * scale);
    let cand = find_candidates(&grey, &light, sigma);
    if cand.len() < n0 * n1 {
        return Ok(None);
    }
    let max_extent = (n0.max(n1) + 2) as i32;
    let mut tried = vec![false; cand.len()];
    let mut found = None;
    for seed in 0..cand.len().min(40) {
        if tried[seed] {
            continue;
        }
        let Some(grid) = grow(seed, &cand, max_extent) else { continue };
        for &k in grid.cells.values() {
            tried[k] = true;
        }
        if grid.cells.len() < n0 * n1 {
            continue;
        }
        if let Some(rows) = best_window(&grid, &cand, n0 as i32, n1 as i32) {
            found = Some(rows);
            break;
        }
    }
    let Some(rows) = found else { return Ok(None) };
    let rows_px: Vec<Vec<Vector2<f64>>> =
        rows.iter().map(|r| r.iter().map(|&k| cand[k].pos).collect()).collect();
    let Some((mut corners, ambiguous)) = order_board(&rows_px, &light, n0, n1) else { return Ok(None) };
    let local = local_square_px(&corners, n0, n1);
    let square_px = median_square_px(&local);
    let (wmin, wmax) = opts.window_limits;
    let window_px: Vec<usize> = local
        .iter()
        .map(|&m| ((opts.window_fraction * m).floor() as usize).clamp(wmin, wmax.max(wmin)))
        .collect();
    if opts.refine {
        for (c, &hw) in corners.iter_mut().zip(&window_px) {
            *c = refine_in_patch(&linear, *c, hw, opts.refine_sigma_px * scale);
        }
    }
    Ok(Some(BoardDetection { corners_px: corners, square_px, window_px, ambiguous }))
}

/// Local square size at each corner of a board-ordered grid (`n0` per row): the shortest edge
/// to a grid neighbour, pixels.
fn local_square_px(corners: &[Vector2<f64>], n0: usize, n1: usize) -> Vec<f64> {
    let mut local = vec![f64::MAX; corners.len()];
    for y in 0..n1 {
        for x in 0..n0 {
            let p = corners[y * n0 + x];
            let mut m = f64::MAX;
            if x + 1 < n0 {
                m = m.min((corners[y * n0 + x + 1] - p).norm());
            }
            if x > 0 {
                m = m.min((corners[y * n0 + x - 1] - p).norm());
            }
            if y + 1 < n1 {
                m = m.min((corners[(y + 1) * n0 + x] - p).norm());
            }
            if y > 0 {
                m = m.min((corners[(y - 1) * n0 + x] - p).norm());
            }
            local[y * n0 + x] = m;
        }
    }
    local
}

/// [`BoardDetection::square_px`]: the upper median of the local square sizes.
fn median_square_px(local: &[f64]) -> f64 {
    let mut sorted = local.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted[sorted.len() / 2]
}

/// The corner-detection images of one photo, for detectors of partial boards
/// (`ground::ground_from_partial_board`): candidates, the lightly blurred image and its
/// gradients.
pub(crate) struct CornerImages {
    light: Plane,
    gx: Plane,
    gy: Plane,
    ring_r: f64,
    cand: Vec<Candidate>,
}

/// The largest grid-connected patch of corner candidates, labelled by its own cells.
#[derive(Clone, Debug)]
pub(crate) struct GridPatch {
    /// Cell `(i, j)` and its (unrefined) pixel position.
    pub cells: Vec<((i32, i32), Vector2<f64>)>,
}

impl CornerImages {
    /// Saddle candidates and the images the refiner needs.
    pub fn new(img: &ImageF32, opts: &DetectOptions) -> Result<Self, CalibError> {
        let grey = to_plane(img)?;
        let scale = (grey.w.min(grey.h) as f64 / 480.0).max(1.0);
        let sigma = opts.sigma_px * scale;
        let light = gaussian_blur(&grey, 0.7 * scale);
        let cand = find_candidates(&grey, &light, sigma);
        let (gx, gy) = gradients(&light);
        Ok(Self { light, gx, gy, ring_r: (3.0 * sigma).max(3.0), cand })
    }

    /// The grid grown from each of the strongest seeds with the most cells.
    pub fn largest_patch(&self, max_extent: i32) -> Option<GridPatch> {
        let mut tried = vec![false; self.cand.len()];
        let mut best: Option<Grid> = None;
        for seed in 0..self.cand.len().min(60) {
            if tried[seed] {
                continue;
            }
            let Some(grid) = grow(seed, &self.cand, max_extent) else { continue };
            for &k in grid.cells.values() {
                tried[k] = true;
            }
            if best.as_ref().is_none_or(|b| grid.cells.len() > b.cells.len()) {
                best = Some(grid);
            }
        }
        let grid = best?;
        let mut cells: Vec<((i32, i32), Vector2<f64>)> =
            grid.cells.iter().map(|(&c, &k)| (c, self.cand[k].pos)).collect();
        cells.sort_by_key(|c| (c.0 .1, c.0 .0));
        Some(GridPatch { cells })
    }

    /// Lightly blurred grey level at a pixel (sRGB-like encoding).
    pub fn level(&self, p: Vector2<f64>) -> f32 {
        self.light.sample(p.x, p.y)
    }

    /// Sub-pixel corner near `p0` by gradient orthogonality, with its bright-sector axis
    /// (angle in [0, pi)); `None` when the refinement leaves the window or the refined point
    /// fails the ring test (an occluded or partly hidden corner).
    pub fn refine_checked(&self, p0: Vector2<f64>, half: usize) -> Option<(Vector2<f64>, f64)> {
        let q = refine_corner_opt(&self.gx, &self.gy, p0, half)?;
        let (_, axis, _) = ring_test(&self.light, q.x, q.y, self.ring_r)?;
        Some((q, axis))
    }
}

/// Difference of two undirected angles, in [0, pi/2] (for callers outside this module).
pub(crate) fn axis_angle_diff(a: f64, b: f64) -> f64 {
    axis_diff(a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patch_refinement_matches_the_whole_image() {
        // A skewed X-junction near the left border, box-filtered by 16 x 16 samples per pixel.
        let (w, h) = (96usize, 64usize);
        let (c, a, b) = (Vector2::new(9.3, 30.6), Vector2::new(1.0, 0.2), Vector2::new(-0.5, 1.0));
        let det = a.x * b.y - a.y * b.x;
        let mut data = vec![0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut v = 0.0;
                for s in 0..256 {
                    let d = Vector2::new(
                        x as f64 - 0.46875 + 0.0625 * (s % 16) as f64,
                        y as f64 - 0.46875 + 0.0625 * (s / 16) as f64,
                    ) - c;
                    let (u, t) = ((d.x * b.y - d.y * b.x) / det, (a.x * d.y - a.y * d.x) / det);
                    v += if (u > 0.0) == (t > 0.0) { 0.8 } else { 0.05 };
                }
                data[y * w + x] = v / 256.0;
            }
        }
        let lin = Plane { w, h, data };
        for half in [3usize, 6] {
            let (gx, gy) = gradients(&gaussian_blur(&lin, 1.4));
            let p0 = c + Vector2::new(0.6, -0.4);
            let full = refine_corner(&gx, &gy, p0, half);
            let patch = refine_in_patch(&lin, p0, half, 1.4);
            assert!((full - patch).norm() < 1e-9, "{full:?} {patch:?}");
            // Measured 0.032 px (half 3) and 0.009 px (half 6) from the true corner.
            assert!((full - c).norm() < 0.05, "half {half}: {full:?}");
        }
    }

    #[test]
    fn homography_recovers_projective_map() {
        let h = Matrix3::new(2.0, 0.1, 5.0, -0.2, 1.5, 3.0, 1e-3, -2e-3, 1.0);
        let src: Vec<_> = (0..12).map(|k| Vector2::new((k % 4) as f64, (k / 4) as f64)).collect();
        let dst: Vec<_> = src.iter().map(|p| apply_h(&h, *p).unwrap()).collect();
        let est = fit_homography(&src, &dst).unwrap();
        for p in &src {
            assert!((apply_h(&est, *p).unwrap() - apply_h(&h, *p).unwrap()).norm() < 1e-9);
        }
    }
}
