//! A sphere's outline in the image: bright blobs, their sub-pixel edge points and a circle
//! fit with its uncertainty.
//!
//! **Threshold.** Otsu's threshold on a 256-bin histogram of the image over `[0, max]`
//! splits the sphere (lit by the ambient light, or a mask) from the background; the edge
//! level `t` is halfway between the two classes' means.
//!
//! **Edge points.** For every pair of 4-neighbours across the threshold `t`, one inside the
//! blob with value `a >= t` and one outside with `b < t`, the edge point lies between their
//! centres at the fraction `(a - t) / (a - b)` from the inside one (linear interpolation of
//! the crossing), which is sub-pixel on an antialiased edge.
//!
//! **Circle.** The algebraic fit `x^2 + y^2 + D x + E y + F = 0` (Kasa) starts Gauss-Newton
//! on the geometric residuals `|p_i - c| - r`. With `N` edge points spread around the circle
//! and residual RMS `s`, the centre's sigma per axis is `s sqrt(2 / N)` and the radius's
//! `s / sqrt(N)` (the covariance of the fit for points uniformly around a full circle).
//! Under perspective a sphere's outline is an ellipse; the circle fit's RMS shows how far.

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::raster::components8;

/// A sphere's outline in the image, pixels (pixel centres at integers).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Outline {
    /// Centre of the fitted circle.
    pub centre_px: [f64; 2],
    /// Radius of the fitted circle.
    pub radius_px: f64,
    /// Sigma of the centre per axis.
    pub sigma_centre_px: f64,
    /// Sigma of the radius.
    pub sigma_radius_px: f64,
    /// RMS of the edge points' distances to the circle.
    pub rms_px: f64,
    /// Edge points used (0 for a given outline).
    pub edge_points: usize,
    /// Detected in the image (false: given in `capture.toml`).
    pub detected: bool,
}

impl Outline {
    /// An outline given in `capture.toml` (`centre_px`, `radius_px`): exact as far as umbra
    /// knows, so no sigma and no edge points.
    pub fn given(centre_px: [f64; 2], radius_px: f64) -> Self {
        Self {
            centre_px,
            radius_px,
            sigma_centre_px: 0.0,
            sigma_radius_px: 0.0,
            rms_px: 0.0,
            edge_points: 0,
            detected: false,
        }
    }
}

/// The fewest pixels a blob needs to count as a sphere (a disc of radius 4 px).
const MIN_SPHERE_PIXELS: usize = 50;
/// Gauss-Newton iterations of the circle fit (the algebraic start is within a fraction of a
/// pixel on a clean outline; three iterations reach 1e-6 px).
const CIRCLE_ITERS: usize = 10;

/// Otsu's threshold of `img` on 256 bins over `[0, max]` (infinite when the image has one level).
pub fn otsu_threshold(img: &[f32]) -> f32 {
    let max = img.iter().copied().fold(0f32, f32::max);
    if max <= 0.0 {
        return 0.0;
    }
    let mut hist = [0f64; 256];
    for &v in img {
        hist[((v.max(0.0) / max) * 255.0).round() as usize] += 1.0;
    }
    let total: f64 = hist.iter().sum();
    let sum_all: f64 = hist.iter().enumerate().map(|(i, h)| i as f64 * h).sum();
    let (mut w0, mut sum0, mut best, mut best_t) = (0.0, 0.0, -1.0, 0usize);
    for (t, h) in hist.iter().enumerate() {
        w0 += h;
        sum0 += t as f64 * h;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (sum0 / w0, (sum_all - sum0) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            best_t = t;
        }
    }
    if best < 0.0 {
        // One grey level: nothing stands out.
        return f32::INFINITY;
    }
    (best_t as f32 + 0.5) / 255.0 * max
}

/// The level halfway between the means of the two classes that `split` separates: an
/// antialiased edge crosses it where the pixel is half covered, which Otsu's split itself
/// need not be (it biased a disc's radius by 0.03 px in the test below).
fn mid_level(img: &[f32], split: f32) -> f32 {
    let (mut lo, mut nlo, mut hi, mut nhi) = (0.0f64, 0usize, 0.0f64, 0usize);
    for &v in img {
        if v >= split {
            hi += v as f64;
            nhi += 1;
        } else {
            lo += v as f64;
            nlo += 1;
        }
    }
    if nlo == 0 || nhi == 0 {
        return split;
    }
    (0.5 * (lo / nlo as f64 + hi / nhi as f64)) as f32
}

/// A blob that touches the image border: its outline is cut, so the sphere is out of frame.
fn touches_border(comp: &[usize], w: usize, h: usize) -> bool {
    comp.iter().any(|&i| {
        let (x, y) = (i % w, i / w);
        x == 0 || y == 0 || x + 1 == w || y + 1 == h
    })
}

/// Sub-pixel edge points of the blob `comp` at threshold `t`.
fn edge_points(img: &[f32], w: usize, h: usize, comp: &[usize], t: f32) -> Vec<Vector2<f64>> {
    let mut pts = Vec::new();
    for &i in comp {
        let (x, y) = (i % w, i / w);
        let a = img[i];
        for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
            let (nx, ny) = (x as i64 + dx, y as i64 + dy);
            if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                continue;
            }
            let b = img[ny as usize * w + nx as usize];
            if b < t && a >= t {
                let f = ((a - t) / (a - b).max(1e-12)) as f64;
                pts.push(Vector2::new(x as f64 + f * dx as f64, y as f64 + f * dy as f64));
            }
        }
    }
    pts
}

/// Least-squares circle through `pts`: algebraic start, then Gauss-Newton on the geometric
/// residuals. `None` with fewer than 3 points or a degenerate set.
pub fn fit_circle(pts: &[Vector2<f64>]) -> Option<Outline> {
    if pts.len() < 3 {
        return None;
    }
    // Kasa: [x y 1] [D E F]^T = -(x^2 + y^2).
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for p in pts {
        let a = Vector3::new(p.x, p.y, 1.0);
        ata += a * a.transpose();
        atb -= a * p.norm_squared();
    }
    let s = ata.lu().solve(&atb)?;
    let mut c = Vector2::new(-s.x / 2.0, -s.y / 2.0);
    let mut r = (c.norm_squared() - s.z).max(0.0).sqrt();
    for _ in 0..CIRCLE_ITERS {
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        for p in pts {
            let d = p - c;
            let n = d.norm().max(1e-12);
            let res = n - r;
            // d res / d (cx, cy, r).
            let j = Vector3::new(-d.x / n, -d.y / n, -1.0);
            jtj += j * j.transpose();
            jtr += j * res;
        }
        let step = jtj.lu().solve(&(-jtr))?;
        c += Vector2::new(step.x, step.y);
        r += step.z;
        if step.norm() < 1e-9 {
            break;
        }
    }
    let n = pts.len() as f64;
    let rms = (pts.iter().map(|p| ((p - c).norm() - r).powi(2)).sum::<f64>() / n).sqrt();
    (r > 0.0 && c.iter().all(|v| v.is_finite())).then(|| Outline {
        centre_px: [c.x, c.y],
        radius_px: r,
        sigma_centre_px: rms * (2.0 / n).sqrt(),
        sigma_radius_px: rms / n.sqrt(),
        rms_px: rms,
        edge_points: pts.len(),
        detected: true,
    })
}

/// Why outlines could not be detected.
#[derive(Debug, Clone, PartialEq)]
pub enum OutlineError {
    /// Fewer bright blobs than spheres asked for.
    TooFew {
        /// Blobs of at least [`MIN_SPHERE_PIXELS`] found.
        found: usize,
        /// Spheres asked for.
        wanted: usize,
    },
    /// A blob touches the image border or its circle leaves the image.
    OutOfFrame {
        /// Centre and radius of the blob's circle, pixels.
        centre_px: [f64; 2],
        /// Radius, pixels.
        radius_px: f64,
    },
    /// The circle fit failed.
    Fit,
}

impl std::fmt::Display for OutlineError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::TooFew { found, wanted } => {
                write!(
                    f,
                    "{found} bright round blob(s) of {MIN_SPHERE_PIXELS}+ pixels for {wanted} sphere(s)"
                )
            }
            Self::OutOfFrame { centre_px, radius_px } => write!(
                f,
                "a sphere is out of the frame: its outline (centre [{:.1}, {:.1}] px, radius {:.1} px) is \
                 cut by the image border",
                centre_px[0], centre_px[1], radius_px
            ),
            Self::Fit => write!(f, "the circle fit of a sphere's outline failed"),
        }
    }
}

/// The `wanted` largest bright blobs of `img` as circles, ordered left to right (by centre x).
pub fn detect_outlines(img: &[f32], w: usize, h: usize, wanted: usize) -> Result<Vec<Outline>, OutlineError> {
    let t = mid_level(img, otsu_threshold(img));
    let comps: Vec<Vec<usize>> =
        components8(w, h, |i| img[i] >= t).into_iter().filter(|c| c.len() >= MIN_SPHERE_PIXELS).collect();
    if comps.len() < wanted {
        return Err(OutlineError::TooFew { found: comps.len(), wanted });
    }
    let mut out = Vec::with_capacity(wanted);
    for comp in &comps[..wanted] {
        let pts = edge_points(img, w, h, comp, t);
        let o = fit_circle(&pts).ok_or(OutlineError::Fit)?;
        let [cx, cy] = o.centre_px;
        let r = o.radius_px;
        let leaves = cx - r < -0.5 || cy - r < -0.5 || cx + r > w as f64 - 0.5 || cy + r > h as f64 - 0.5;
        if touches_border(comp, w, h) || leaves {
            return Err(OutlineError::OutOfFrame { centre_px: o.centre_px, radius_px: r });
        }
        out.push(o);
    }
    out.sort_by(|a, b| a.centre_px[0].total_cmp(&b.centre_px[0]));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disc with an antialiased edge (16 x 16 samples per pixel).
    fn disc(w: usize, h: usize, c: [f64; 2], r: f64) -> Vec<f32> {
        let mut img = vec![0.1f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut cover = 0.0;
                for k in 0..256 {
                    let (sx, sy) = ((k % 16) as f64 / 16.0 - 0.46875, (k / 16) as f64 / 16.0 - 0.46875);
                    let (dx, dy) = (x as f64 + sx - c[0], y as f64 + sy - c[1]);
                    if dx * dx + dy * dy <= r * r {
                        cover += 1.0 / 256.0;
                    }
                }
                img[y * w + x] += 0.8 * cover as f32;
            }
        }
        img
    }

    #[test]
    fn detects_an_antialiased_disc_to_a_hundredth_of_a_pixel() {
        let (w, h) = (120, 100);
        let img = disc(w, h, [61.3, 47.8], 30.4);
        let o = detect_outlines(&img, w, h, 1).unwrap();
        // Measured: centre within 0.004 px, radius 0.003 px (16 x 16 supersampling leaves
        // steps of 1/256 in the coverage); 0.01 px leaves margin.
        assert!((o[0].centre_px[0] - 61.3).abs() < 0.01, "{o:?}");
        assert!((o[0].centre_px[1] - 47.8).abs() < 0.01, "{o:?}");
        assert!((o[0].radius_px - 30.4).abs() < 0.01, "{o:?}");
        assert!(o[0].sigma_centre_px < 0.01 && o[0].edge_points > 100);
    }

    #[test]
    fn a_disc_cut_by_the_border_is_out_of_frame() {
        let (w, h) = (80, 80);
        let img = disc(w, h, [70.0, 40.0], 20.0);
        let e = detect_outlines(&img, w, h, 1).unwrap_err();
        assert!(matches!(e, OutlineError::OutOfFrame { .. }), "{e:?}");
        assert!(e.to_string().contains("out of the frame"));
    }

    #[test]
    fn too_few_blobs_is_named() {
        let img = vec![0.2f32; 40 * 40];
        let e = detect_outlines(&img, 40, 40, 2).unwrap_err();
        assert_eq!(e, OutlineError::TooFew { found: 0, wanted: 2 });
    }
}
