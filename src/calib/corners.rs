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

use nalgebra::{Matrix2, Matrix3, SMatrix, Vector2, Vector3};

use crate::capture::config::BoardSpec;
use crate::capture::image_io::ImageF32;

use super::CalibError;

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

/// A detected board: every inner corner, in board order.
#[derive(Clone, Debug)]
pub struct BoardDetection {
    /// Pixel positions; corner `(i, j)` (board point `(i s, j s, 0)`) is at `j * n0 + i`.
    pub corners_px: Vec<Vector2<f64>>,
    /// Median distance between neighbouring corners, pixels.
    pub square_px: f64,
    /// Sub-pixel window half-size used for each corner, pixels.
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

/// One saddle that passed the ring test.
#[derive(Clone, Debug)]
struct Candidate {
    pos: Vector2<f64>,
    strength: f32,
    /// The two edge directions, angles in [0, pi).
    edges: [f64; 2],
    /// Axis of the bright sectors, angle in [0, pi).
    bright_axis: f64,
}

/// Samples on the ring of the ring test.
const RING_SAMPLES: usize = 32;
/// Local-maximum radius of the saddle response, in units of `sigma`.
const NMS_RADIUS_SIGMAS: f64 = 2.0;
/// Candidates weaker than this fraction of the strongest response are not tested.
const RESPONSE_FLOOR: f32 = 0.005;
/// Largest asymmetry `mean |I(theta) - I(theta + pi)|` allowed, as a fraction of the ring's
/// contrast; chessboard corners measure below 0.1, T- and L-junctions above 0.4.
const MAX_ASYMMETRY: f32 = 0.3;
/// Angular tolerance when matching a neighbour to an edge direction.
const EDGE_TOL_RAD: f64 = 0.35;
/// Accept radius around a predicted corner, as a fraction of the local spacing.
const ACCEPT_FRACTION: f64 = 0.3;

fn angle_mod_pi(a: f64) -> f64 {
    a.rem_euclid(std::f64::consts::PI)
}

/// Difference of two undirected angles, in [0, pi/2].
fn axis_diff(a: f64, b: f64) -> f64 {
    let d = angle_mod_pi(a - b);
    d.min(std::f64::consts::PI - d)
}

fn ring_test(img: &Plane, x: f64, y: f64, radius: f64) -> Option<([f64; 2], f64, f32)> {
    let n = RING_SAMPLES;
    let step = 2.0 * std::f64::consts::PI / n as f64;
    let mut v = [0f32; RING_SAMPLES];
    for (k, vk) in v.iter_mut().enumerate() {
        let t = k as f64 * step;
        *vk = img.sample(x + radius * t.cos(), y + radius * t.sin());
    }
    let (mut lo, mut hi) = (f32::MAX, f32::MIN);
    for &s in &v {
        lo = lo.min(s);
        hi = hi.max(s);
    }
    let contrast = hi - lo;
    if contrast <= 1e-4 {
        return None;
    }
    let asym: f32 = (0..n / 2).map(|k| (v[k] - v[k + n / 2]).abs()).sum::<f32>() / (n / 2) as f32;
    if asym > MAX_ASYMMETRY * contrast {
        return None;
    }
    let mid = 0.5 * (lo + hi);
    let mut crossings = Vec::with_capacity(4);
    for k in 0..n {
        let (a, b) = (v[k], v[(k + 1) % n]);
        if (a > mid) != (b > mid) {
            let f = ((mid - a) / (b - a)) as f64;
            crossings.push((k as f64 + f) * step);
        }
    }
    if crossings.len() != 4 {
        return None;
    }
    // Opposite crossings belong to the same edge line: average their undirected angles.
    let mut edges = [0.0; 2];
    for e in 0..2 {
        let a = angle_mod_pi(crossings[e]);
        let b = angle_mod_pi(crossings[e + 2]);
        if axis_diff(a, b) > EDGE_TOL_RAD {
            return None;
        }
        let mut d = b - a;
        if d > std::f64::consts::FRAC_PI_2 {
            d -= std::f64::consts::PI;
        } else if d < -std::f64::consts::FRAC_PI_2 {
            d += std::f64::consts::PI;
        }
        edges[e] = angle_mod_pi(a + 0.5 * d);
    }
    if axis_diff(edges[0], edges[1]) < 0.3 {
        return None;
    }
    // Bright axis: the bisector of the sector between crossings 0 and 1 if it is bright.
    let bis = 0.5 * (crossings[0] + crossings[1]);
    let k = ((bis / step).round() as usize) % n;
    let bright = v[k] > mid;
    let axis = if bright { bis } else { bis + std::f64::consts::FRAC_PI_2 };
    Some((edges, angle_mod_pi(axis), contrast))
}

fn find_candidates(grey: &Plane, light: &Plane, sigma: f64) -> Vec<Candidate> {
    let b = gaussian_blur(grey, sigma);
    let (w, h) = (b.w, b.h);
    let mut s = vec![0f32; w * h];
    let mut smax = 0f32;
    for y in 1..h.saturating_sub(1) {
        for x in 1..w - 1 {
            let c = b.at(x, y);
            let ixx = b.at(x + 1, y) - 2.0 * c + b.at(x - 1, y);
            let iyy = b.at(x, y + 1) - 2.0 * c + b.at(x, y - 1);
            let ixy =
                0.25 * (b.at(x + 1, y + 1) - b.at(x + 1, y - 1) - b.at(x - 1, y + 1) + b.at(x - 1, y - 1));
            let r = ixy * ixy - ixx * iyy;
            if r > 0.0 {
                s[y * w + x] = r;
                smax = smax.max(r);
            }
        }
    }
    let floor = smax * RESPONSE_FLOOR;
    let nr = (NMS_RADIUS_SIGMAS * sigma).ceil().max(2.0) as usize;
    let ring_r = (3.0 * sigma).max(3.0);
    let margin = (ring_r.ceil() as usize + 1).max(nr);
    let mut out = Vec::new();
    for y in margin..h.saturating_sub(margin) {
        for x in margin..w.saturating_sub(margin) {
            let v = s[y * w + x];
            if v <= floor {
                continue;
            }
            // Cheap 3 x 3 test first: most pixels above the floor fail it.
            if s[y * w + x - 1] > v
                || s[y * w + x + 1] > v
                || s[(y - 1) * w + x] > v
                || s[(y + 1) * w + x] > v
            {
                continue;
            }
            let mut is_max = true;
            'nms: for yy in y - nr..=y + nr {
                for xx in x - nr..=x + nr {
                    let o = s[yy * w + xx];
                    // Ties broken by index so a plateau keeps exactly one maximum.
                    if o > v || (o == v && (yy * w + xx) < (y * w + x)) {
                        is_max = false;
                        break 'nms;
                    }
                }
            }
            if !is_max {
                continue;
            }
            // Sub-pixel peak of the response by a parabola in each axis.
            let px = {
                let (l, r) = (s[y * w + x - 1], s[y * w + x + 1]);
                let d = l - 2.0 * v + r;
                if d < 0.0 {
                    (0.5 * (l - r) / d) as f64
                } else {
                    0.0
                }
            };
            let py = {
                let (u, dn) = (s[(y - 1) * w + x], s[(y + 1) * w + x]);
                let d = u - 2.0 * v + dn;
                if d < 0.0 {
                    (0.5 * (u - dn) / d) as f64
                } else {
                    0.0
                }
            };
            let (fx, fy) = (x as f64 + px.clamp(-0.5, 0.5), y as f64 + py.clamp(-0.5, 0.5));
            if let Some((edges, bright_axis, _)) = ring_test(light, fx, fy, ring_r) {
                out.push(Candidate { pos: Vector2::new(fx, fy), strength: v, edges, bright_axis });
            }
        }
    }
    out.sort_by(|a, b| b.strength.total_cmp(&a.strength));
    out
}

/// Homography `H` (3x3) mapping `src` to `dst` by the normalised DLT; `None` if degenerate.
pub fn fit_homography(src: &[Vector2<f64>], dst: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let n = src.len();
    if n < 4 || dst.len() != n {
        return None;
    }
    let norm = |pts: &[Vector2<f64>]| -> Matrix3<f64> {
        let c = pts.iter().fold(Vector2::zeros(), |a, p| a + p) / pts.len() as f64;
        let d = pts.iter().map(|p| (p - c).norm()).sum::<f64>() / pts.len() as f64;
        let s = if d > 1e-12 { std::f64::consts::SQRT_2 / d } else { 1.0 };
        Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
    };
    let (ts, td) = (norm(src), norm(dst));
    // Normal equations A^T A of the 2n x 9 DLT system: the null vector is its smallest
    // eigenvector, which avoids a 2n-row SVD per call.
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (p, q) in src.iter().zip(dst) {
        let a = ts * Vector3::new(p.x, p.y, 1.0);
        let b = td * Vector3::new(q.x, q.y, 1.0);
        let (x, y) = (a.x / a.z, a.y / a.z);
        let (u, v) = (b.x / b.z, b.y / b.z);
        let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for i in 0..9 {
            for j in 0..9 {
                ata[(i, j)] += r1[i] * r1[j] + r2[i] * r2[j];
            }
        }
    }
    let eig = ata.symmetric_eigen();
    let (imin, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let h = eig.eigenvectors.column(imin);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let full = td.try_inverse()? * hn * ts;
    let s = full[(2, 2)];
    if !s.is_finite() || s.abs() < 1e-15 {
        return Some(full);
    }
    Some(full / s)
}

fn apply_h(h: &Matrix3<f64>, p: Vector2<f64>) -> Option<Vector2<f64>> {
    let q = h * Vector3::new(p.x, p.y, 1.0);
    (q.z.abs() > 1e-12).then(|| Vector2::new(q.x / q.z, q.y / q.z))
}

type Cell = (i32, i32);

struct Grid {
    cells: std::collections::HashMap<Cell, usize>,
}

impl Grid {
    fn get(&self, c: Cell) -> Option<usize> {
        self.cells.get(&c).copied()
    }

    /// Predicted pixel position of a cell and the local spacing there.
    fn predict(&self, c: Cell, cand: &[Candidate]) -> Option<(Vector2<f64>, f64)> {
        let mut src = Vec::new();
        let mut dst = Vec::new();
        for dj in -2..=2 {
            for di in -2..=2 {
                if let Some(k) = self.get((c.0 + di, c.1 + dj)) {
                    src.push(Vector2::new((c.0 + di) as f64, (c.1 + dj) as f64));
                    dst.push(cand[k].pos);
                }
            }
        }
        let spread = |f: fn(&Vector2<f64>) -> f64| {
            let (lo, hi) = src.iter().map(f).fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(v), h.max(v)));
            hi - lo
        };
        let at = |i: i32, j: i32| self.get((i, j)).map(|k| cand[k].pos);
        let (i, j) = c;
        let pred = if src.len() >= 5 && spread(|p| p.x) >= 1.0 && spread(|p| p.y) >= 1.0 {
            let h = fit_homography(&src, &dst)?;
            let p = apply_h(&h, Vector2::new(i as f64, j as f64))?;
            let mut sp = f64::MAX;
            for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                if let Some(q) = apply_h(&h, Vector2::new((i + di) as f64, (j + dj) as f64)) {
                    sp = sp.min((q - p).norm());
                }
            }
            Some((p, sp))
        } else {
            let mut found = None;
            for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                if let (Some(a), Some(b)) = (at(i - di, j - dj), at(i - 2 * di, j - 2 * dj)) {
                    found = Some((2.0 * a - b, (a - b).norm()));
                    break;
                }
            }
            if found.is_none() {
                'par: for (di, dj) in [(1, 1), (1, -1), (-1, 1), (-1, -1)] {
                    if let (Some(a), Some(b), Some(d)) = (at(i - di, j), at(i, j - dj), at(i - di, j - dj)) {
                        found = Some((a + b - d, (a - d).norm().min((b - d).norm())));
                        break 'par;
                    }
                }
            }
            found
        }?;
        (pred.1.is_finite() && pred.1 > 2.0).then_some(pred)
    }
}

/// Finds the edge neighbours of the seed: along +e0, -e0, +e1, -e1.
fn seed_neighbours(seed: usize, cand: &[Candidate]) -> [Option<usize>; 4] {
    let c = &cand[seed];
    let mut out = [None; 4];
    for (slot, (e, sign)) in [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)].into_iter().enumerate() {
        let dir = Vector2::new(c.edges[e].cos(), c.edges[e].sin()) * sign;
        let mut best: Option<(f64, usize)> = None;
        for (k, q) in cand.iter().enumerate() {
            if k == seed || axis_diff(q.bright_axis, c.bright_axis) < std::f64::consts::FRAC_PI_4 {
                continue;
            }
            let v = q.pos - c.pos;
            let d = v.norm();
            if d < 4.0 {
                continue;
            }
            let cosang = v.dot(&dir) / d;
            if cosang < EDGE_TOL_RAD.cos() {
                continue;
            }
            let ang = v.y.atan2(v.x);
            if axis_diff(q.edges[0], ang).min(axis_diff(q.edges[1], ang)) > EDGE_TOL_RAD {
                continue;
            }
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, k));
            }
        }
        out[slot] = best.map(|b| b.1);
    }
    out
}

fn grow(seed: usize, cand: &[Candidate], max_extent: i32) -> Option<Grid> {
    let nb = seed_neighbours(seed, cand);
    if (nb[0].is_none() && nb[1].is_none()) || (nb[2].is_none() && nb[3].is_none()) {
        return None;
    }
    let mut grid = Grid { cells: Default::default() };
    let mut used = vec![false; cand.len()];
    grid.cells.insert((0, 0), seed);
    used[seed] = true;
    for (k, cell) in nb.iter().zip([(1, 0), (-1, 0), (0, 1), (0, -1)]) {
        if let Some(k) = *k {
            if !used[k] {
                grid.cells.insert(cell, k);
                used[k] = true;
            }
        }
    }
    let seed_axis = cand[seed].bright_axis;
    loop {
        let (mut imin, mut imax, mut jmin, mut jmax) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
        for &(i, j) in grid.cells.keys() {
            imin = imin.min(i);
            imax = imax.max(i);
            jmin = jmin.min(j);
            jmax = jmax.max(j);
        }
        let mut frontier: Vec<Cell> = Vec::new();
        for j in jmin - 1..=jmax + 1 {
            for i in imin - 1..=imax + 1 {
                if grid.get((i, j)).is_some() {
                    continue;
                }
                let ni = (i.max(imax) - i.min(imin)) + 1;
                let nj = (j.max(jmax) - j.min(jmin)) + 1;
                if ni > max_extent || nj > max_extent {
                    continue;
                }
                let n = [(1, 0), (-1, 0), (0, 1), (0, -1)]
                    .iter()
                    .filter(|d| grid.get((i + d.0, j + d.1)).is_some())
                    .count();
                if n > 0 {
                    frontier.push((i, j));
                }
            }
        }
        let mut added = false;
        for cell in frontier {
            let Some((p, spacing)) = grid.predict(cell, cand) else { continue };
            let want_same = (cell.0 + cell.1).rem_euclid(2) == 0;
            let mut best: Option<(f64, usize)> = None;
            for (k, q) in cand.iter().enumerate() {
                if used[k] {
                    continue;
                }
                let d = (q.pos - p).norm();
                if d > ACCEPT_FRACTION * spacing {
                    continue;
                }
                let same = axis_diff(q.bright_axis, seed_axis) < std::f64::consts::FRAC_PI_4;
                if same != want_same {
                    continue;
                }
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, k));
                }
            }
            if let Some((_, k)) = best {
                grid.cells.insert(cell, k);
                used[k] = true;
                added = true;
            }
        }
        if !added {
            break;
        }
    }
    Some(grid)
}

/// Cuts the grown grid to a fully filled window of the board's size; returns the window's
/// cells as `rows[j][i]` with `(ni, nj)` its size.
fn best_window(grid: &Grid, cand: &[Candidate], n0: i32, n1: i32) -> Option<Vec<Vec<usize>>> {
    let (mut imin, mut imax, mut jmin, mut jmax) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
    for &(i, j) in grid.cells.keys() {
        imin = imin.min(i);
        imax = imax.max(i);
        jmin = jmin.min(j);
        jmax = jmax.max(j);
    }
    let mut best: Option<(f32, Vec<Vec<usize>>)> = None;
    for (wi, wj) in [(n0, n1), (n1, n0)] {
        for j0 in jmin..=jmax - wj + 1 {
            for i0 in imin..=imax - wi + 1 {
                let mut rows = Vec::with_capacity(wj as usize);
                let mut score = 0f32;
                let mut full = true;
                'fill: for j in j0..j0 + wj {
                    let mut row = Vec::with_capacity(wi as usize);
                    for i in i0..i0 + wi {
                        match grid.get((i, j)) {
                            Some(k) => {
                                score += cand[k].strength.sqrt();
                                row.push(k);
                            }
                            None => {
                                full = false;
                                break 'fill;
                            }
                        }
                    }
                    rows.push(row);
                }
                if full && best.as_ref().is_none_or(|(s, _)| score > *s) {
                    best = Some((score, rows));
                }
            }
        }
    }
    best.map(|b| b.1)
}

/// Orders a window of corner positions `rows[j][i]` by the board-frame rule; returns the
/// board-ordered corners and whether the choice was ambiguous.
fn order_board(
    rows: &[Vec<Vector2<f64>>],
    light: &Plane,
    n0: usize,
    n1: usize,
) -> Option<(Vec<Vector2<f64>>, bool)> {
    let nj = rows.len();
    let ni = rows.first()?.len();
    let mut options: Vec<(f32, Vec<Vector2<f64>>)> = Vec::new();
    for transpose in [false, true] {
        for flip_x in [false, true] {
            for flip_y in [false, true] {
                // Map board index (x, y) to window cell (i, j).
                let (wx, wy) = if transpose { (nj, ni) } else { (ni, nj) };
                if wx != n0 || wy != n1 {
                    continue;
                }
                let get = |x: usize, y: usize| -> Vector2<f64> {
                    let x = if flip_x { n0 - 1 - x } else { x };
                    let y = if flip_y { n1 - 1 - y } else { y };
                    if transpose {
                        rows[x][y]
                    } else {
                        rows[y][x]
                    }
                };
                let dx = get(n0 - 1, 0) - get(0, 0);
                let dy = get(0, n1 - 1) - get(0, 0);
                if dx.x * dy.y - dx.y * dy.x >= 0.0 {
                    continue;
                }
                let mut ordered = Vec::with_capacity(n0 * n1);
                for y in 0..n1 {
                    for x in 0..n0 {
                        ordered.push(get(x, y));
                    }
                }
                // Inner square (a, b) is black iff a + b is even: score positive when the
                // odd squares are the brighter ones.
                let mut score = 0f32;
                for b in 0..n1 - 1 {
                    for a in 0..n0 - 1 {
                        let c = (ordered[b * n0 + a]
                            + ordered[b * n0 + a + 1]
                            + ordered[(b + 1) * n0 + a]
                            + ordered[(b + 1) * n0 + a + 1])
                            / 4.0;
                        let v = light.sample(c.x, c.y);
                        score += if (a + b) % 2 == 1 { v } else { -v };
                    }
                }
                options.push((score, ordered));
            }
        }
    }
    options.sort_by(|a, b| b.0.total_cmp(&a.0));
    let ambiguous =
        options.len() > 1 && (options[0].0 - options[1].0).abs() <= 1e-3 * options[0].0.abs().max(1e-6);
    options.into_iter().next().map(|o| (o.1, ambiguous))
}

/// Gradient-orthogonality refinement of one corner; returns the input when it diverges.
fn refine_corner(gx: &Plane, gy: &Plane, p0: Vector2<f64>, half: usize) -> Vector2<f64> {
    refine_iterations(gx, gy, p0, half).map_or(p0, |(q, _)| q)
}

/// The iterations of [`refine_corner`]: the last point and the length of the last step;
/// `None` when the normal matrix is singular or the point leaves the window.
fn refine_iterations(gx: &Plane, gy: &Plane, p0: Vector2<f64>, half: usize) -> Option<(Vector2<f64>, f64)> {
    let hw = half as f64;
    let inv2s2 = 1.0 / (hw * hw); // OpenCV's mask: exp(-(d / half)^2)
    let mut q = p0;
    let mut step = f64::MAX;
    for _ in 0..30 {
        let mut a = Matrix2::zeros();
        let mut b = Vector2::zeros();
        for dy in -(half as i32)..=half as i32 {
            for dx in -(half as i32)..=half as i32 {
                let x = q.x + dx as f64;
                let y = q.y + dy as f64;
                let wgt = (-((dx * dx + dy * dy) as f64) * inv2s2).exp();
                let g = Vector2::new(gx.sample(x, y) as f64, gy.sample(x, y) as f64);
                let m = g * g.transpose() * wgt;
                a += m;
                b += m * Vector2::new(x, y);
            }
        }
        let qn = a.try_inverse()? * b;
        step = (qn - q).norm();
        q = qn;
        if (q - p0).norm() > hw || !q.x.is_finite() {
            return None;
        }
        if step < 1e-3 {
            break;
        }
    }
    Some((q, step))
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

/// [`refine_corner`] on the gradients of `linear` blurred by `sigma`, computed only on the
/// patch the refinement can read (the window around any point within `half` of `p0`, plus
/// the gradient and blur footprints): the same values as on the whole image at a fraction
/// of the cost, since the corners cover a small part of it.
fn refine_in_patch(linear: &Plane, p0: Vector2<f64>, half: usize, sigma: f64) -> Vector2<f64> {
    if !(p0.x.is_finite() && p0.y.is_finite()) {
        return p0;
    }
    let margin = 2 * half as isize + (3.0 * sigma).ceil() as isize + 3;
    let (w, h) = (linear.w as isize, linear.h as isize);
    let (cx, cy) = (p0.x.floor() as isize, p0.y.floor() as isize);
    let (x0, x1) = ((cx - margin).clamp(0, w - 1), (cx + margin + 1).clamp(0, w - 1));
    let (y0, y1) = ((cy - margin).clamp(0, h - 1), (cy + margin + 1).clamp(0, h - 1));
    let (pw, ph) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    if pw < 3 || ph < 3 {
        return p0;
    }
    let mut data = Vec::with_capacity(pw * ph);
    for y in y0 as usize..=y1 as usize {
        data.extend_from_slice(&linear.data[y * linear.w + x0 as usize..=y * linear.w + x1 as usize]);
    }
    let (gx, gy) = gradients(&gaussian_blur(&Plane { w: pw, h: ph, data }, sigma));
    let off = Vector2::new(x0 as f64, y0 as f64);
    let q = refine_corner(&gx, &gy, p0 - off, half);
    if q == p0 - off {
        p0
    } else {
        q + off
    }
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
    // Local square size: the shortest edge to a grid neighbour.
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
    let mut sorted = local.clone();
    sorted.sort_by(f64::total_cmp);
    let square_px = sorted[sorted.len() / 2];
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

/// As [`refine_corner`], but `None` instead of the start when the refinement diverges or does
/// not converge: a slow crawl after 30 steps is noise around the fixed point, a large step is
/// not.
fn refine_corner_opt(gx: &Plane, gy: &Plane, p0: Vector2<f64>, half: usize) -> Option<Vector2<f64>> {
    refine_iterations(gx, gy, p0, half).filter(|&(_, last)| last < 0.05).map(|(q, _)| q)
}

fn gradients(p: &Plane) -> (Plane, Plane) {
    let (w, h) = (p.w, p.h);
    let mut gx = vec![0f32; w * h];
    let mut gy = vec![0f32; w * h];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            gx[y * w + x] = 0.5 * (p.at(x + 1, y) - p.at(x - 1, y));
            gy[y * w + x] = 0.5 * (p.at(x, y + 1) - p.at(x, y - 1));
        }
    }
    (Plane { w, h, data: gx }, Plane { w, h, data: gy })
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
