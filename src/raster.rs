//! Operations on rasters: binary images (row-major `w * h`, 4-connectivity unless a name
//! says 8) and dense 3-D grids (x fastest). Otsu's threshold of a histogram, connected
//! regions (listed, or the small ones removed), square dilation, hole filling, shadow-edge
//! bands, and exact Euclidean distance transforms.
//!
//! Nothing here knows what the pixels mean; the stages (masks, silhouette, carving, evaluation)
//! give them their meaning.

use rayon::prelude::*;

/// Otsu's threshold of `values` (clamped to [0, hi]) over 256 bins; returns (t, m0, m1).
pub fn otsu(values: impl Iterator<Item = f32>, hi: f32) -> Option<(f32, f32, f32)> {
    const BINS: usize = 256;
    let mut hist = [0u64; BINS];
    let mut total = 0u64;
    for v in values {
        // Adding a half and truncating rounds these non-negative values (faster than round()).
        let b = ((v.clamp(0.0, hi) / hi) * (BINS as f32 - 1.0) + 0.5) as usize;
        hist[b] += 1;
        total += 1;
    }
    if total == 0 {
        return None;
    }
    let centre = |b: usize| (b as f64) * hi as f64 / (BINS as f64 - 1.0);
    let sum_all: f64 = hist.iter().enumerate().map(|(b, &c)| c as f64 * centre(b)).sum();
    let (mut w0, mut s0) = (0f64, 0f64);
    let mut best: Option<(f64, usize, f64, f64)> = None;
    // Empty bins after the best split give the same score: the split goes mid-gap.
    let mut best_end = 0usize;
    for b in 0..BINS - 1 {
        w0 += hist[b] as f64;
        s0 += hist[b] as f64 * centre(b);
        let w1 = total as f64 - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (s0 / w0, (sum_all - s0) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if best.is_none_or(|bst| between > bst.0 * (1.0 + 1e-12)) {
            best = Some((between, b, m0, m1));
            best_end = b;
        } else if best
            .is_some_and(|bst| hist[b] == 0 && best_end + 1 == b && between >= bst.0 * (1.0 - 1e-12))
        {
            best_end = b;
        }
    }
    let (_, b, m0, m1) = best?;
    // The split lies between bin b and b + 1 (or mid-way across the empty bins after b).
    let t = (centre(b) + centre(best_end + 1)) / 2.0;
    Some((t as f32, m0 as f32, m1 as f32))
}

/// Flips 4-connected regions of either label smaller than `min_px` (shadow first, then lit).
pub fn remove_specks(label: &mut [bool], w: usize, h: usize, min_px: usize) {
    remove_regions(label, w, h, min_px, &[true, false]);
}

/// Flips the 4-connected regions of the labels in `targets` smaller than `min_px`.
pub(crate) fn remove_regions(label: &mut [bool], w: usize, h: usize, min_px: usize, targets: &[bool]) {
    if min_px <= 1 {
        return;
    }
    let mut seen = vec![false; label.len()];
    for &target in targets {
        seen.fill(false);
        let mut region = Vec::new();
        let mut stack = Vec::new();
        for start in 0..label.len() {
            if seen[start] || label[start] != target {
                continue;
            }
            region.clear();
            stack.push(start);
            seen[start] = true;
            while let Some(p) = stack.pop() {
                region.push(p);
                for q in neighbours4(p, w, h) {
                    if !seen[q] && label[q] == target {
                        seen[q] = true;
                        stack.push(q);
                    }
                }
            }
            if region.len() < min_px {
                for &p in &region {
                    label[p] = !target;
                }
            }
        }
    }
}

/// Connected components (8-neighbours) of the pixels where `inside` holds, largest first;
/// each a list of pixel indices.
pub(crate) fn components8(w: usize, h: usize, inside: impl Fn(usize) -> bool) -> Vec<Vec<usize>> {
    let mut seen = vec![false; w * h];
    let mut out = Vec::new();
    for start in 0..w * h {
        if seen[start] || !inside(start) {
            continue;
        }
        seen[start] = true;
        let mut comp = vec![start];
        let mut k = 0;
        while k < comp.len() {
            let (x, y) = ((comp[k] % w) as i64, (comp[k] / w) as i64);
            k += 1;
            for (dx, dy) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                if !seen[j] && inside(j) {
                    seen[j] = true;
                    comp.push(j);
                }
            }
        }
        out.push(comp);
    }
    out.sort_by_key(|c| std::cmp::Reverse(c.len()));
    out
}

/// Square dilation by `r` pixels (separable: rows, then columns).
pub fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return m.to_vec();
    }
    let mut rows = vec![false; m.len()];
    for y in 0..h {
        dilate_line(m, &mut rows, y * w, 1, w, r);
    }
    let mut out = vec![false; m.len()];
    for x in 0..w {
        dilate_line(&rows, &mut out, x, w, h, r);
    }
    out
}

/// 1-D dilation by `r` of the `len` samples at `start + k * stride`: a sample is set when a
/// set input lies within `r` before it (forward pass) or after it (backward pass).
fn dilate_line(input: &[bool], out: &mut [bool], start: usize, stride: usize, len: usize, r: usize) {
    let at = |k: usize| start + k * stride;
    let mut last: Option<usize> = None;
    for k in 0..len {
        if input[at(k)] {
            last = Some(k);
        }
        if last.is_some_and(|l| k - l <= r) {
            out[at(k)] = true;
        }
    }
    let mut next: Option<usize> = None;
    for k in (0..len).rev() {
        if input[at(k)] {
            next = Some(k);
        }
        if next.is_some_and(|n| n - k <= r) {
            out[at(k)] = true;
        }
    }
}

/// Fills the holes of `m`: pixels not 4-connected to the image border through `false` pixels.
pub fn fill_holes(m: &[bool], w: usize, h: usize) -> Vec<bool> {
    let mut outside = vec![false; m.len()];
    let mut stack: Vec<usize> = Vec::new();
    for p in 0..m.len() {
        let (x, y) = (p % w, p / w);
        if (x == 0 || y == 0 || x + 1 == w || y + 1 == h) && !m[p] {
            outside[p] = true;
            stack.push(p);
        }
    }
    while let Some(p) = stack.pop() {
        for q in neighbours4(p, w, h) {
            if !outside[q] && !m[q] {
                outside[q] = true;
                stack.push(q);
            }
        }
    }
    outside.iter().map(|&o| !o).collect()
}

/// The 4-connected neighbours of pixel `p` in a `w` x `h` image.
fn neighbours4(p: usize, w: usize, h: usize) -> impl Iterator<Item = usize> {
    let (x, y) = (p % w, p / w);
    [(x > 0).then(|| p - 1), (x + 1 < w).then(|| p + 1), (y > 0).then(|| p - w), (y + 1 < h).then(|| p + w)]
        .into_iter()
        .flatten()
}

/// Pixels within `k` px (Chebyshev distance) of a shadow edge of `lit`: a pixel whose 4-neighbour
/// has the other label. `k = 0` marks only the edge pixels themselves.
pub fn near_edge(lit: &[bool], width: u32, height: u32, k: u32) -> Vec<bool> {
    let (w, h) = (width as usize, height as usize);
    let mut edge = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let l = lit[y * w + x];
            let differs = (x > 0 && lit[y * w + x - 1] != l)
                || (x + 1 < w && lit[y * w + x + 1] != l)
                || (y > 0 && lit[(y - 1) * w + x] != l)
                || (y + 1 < h && lit[(y + 1) * w + x] != l);
            edge[y * w + x] = differs;
        }
    }
    dilate(&edge, w, h, k as usize)
}

/// Squared Euclidean distance transform along one line (Felzenszwalb and Huttenlocher 2012):
/// `out[q] = min_p (q - p)^2 + f[p]`.
fn edt_1d(f: &[f32], out: &mut [f32], v: &mut [usize], z: &mut [f32]) {
    let n = f.len();
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f32::NEG_INFINITY;
    z[1] = f32::INFINITY;
    for q in 1..n {
        if f[q] == f32::INFINITY {
            continue;
        }
        loop {
            let p = v[k];
            let s = if f[p] == f32::INFINITY {
                f32::NEG_INFINITY
            } else {
                ((f[q] + (q * q) as f32) - (f[p] + (p * p) as f32)) / (2.0 * (q as f32 - p as f32))
            };
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0 and the first parabola is dominated: replace it.
                v[0] = q;
                z[0] = f32::NEG_INFINITY;
                z[1] = f32::INFINITY;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f32::INFINITY;
            break;
        }
    }
    if f[v[0]] == f32::INFINITY {
        out.iter_mut().for_each(|o| *o = f32::INFINITY);
        return;
    }
    k = 0;
    for (q, o) in out.iter_mut().enumerate() {
        while z[k + 1] < q as f32 {
            k += 1;
        }
        let p = v[k];
        let d = q as f32 - p as f32;
        *o = d * d + f[p];
    }
}

/// Squared distance (in voxels^2) from every point to the nearest point where `seed` is true.
pub fn squared_distance(seed: &[bool], dims: [usize; 3]) -> Vec<f32> {
    let mut d: Vec<f32> = seed.iter().map(|&s| if s { 0.0 } else { f32::INFINITY }).collect();
    let [nx, ny, nz] = dims;
    let line_pass =
        |d: &mut Vec<f32>, len: usize, count: usize, index: &(dyn Fn(usize, usize) -> usize + Sync)| {
            let lines: Vec<Vec<f32>> = (0..count)
                .into_par_iter()
                .map(|l| {
                    let f: Vec<f32> = (0..len).map(|t| d[index(l, t)]).collect();
                    let mut out = vec![0.0; len];
                    let (mut v, mut z) = (vec![0usize; len], vec![0f32; len + 1]);
                    edt_1d(&f, &mut out, &mut v, &mut z);
                    out
                })
                .collect();
            for (l, line) in lines.iter().enumerate() {
                for (t, val) in line.iter().enumerate() {
                    d[index(l, t)] = *val;
                }
            }
        };
    line_pass(&mut d, nx, ny * nz, &|l, t| t + nx * l);
    line_pass(&mut d, ny, nx * nz, &|l, t| (l % nx) + nx * (t + ny * (l / nx)));
    line_pass(&mut d, nz, nx * ny, &|l, t| l + nx * ny * t);
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edt_matches_brute_force() {
        let dims = [9, 7, 5];
        let n = dims[0] * dims[1] * dims[2];
        let seed: Vec<bool> = (0..n).map(|i| (i * 7919) % 23 == 0).collect();
        let d = squared_distance(&seed, dims);
        for idx in 0..n {
            let (i, j, k) = (idx % 9, (idx / 9) % 7, idx / 63);
            let mut best = f32::INFINITY;
            for s in 0..n {
                if seed[s] {
                    let (a, b, c) = (s % 9, (s / 9) % 7, s / 63);
                    let dd = (i as f32 - a as f32).powi(2)
                        + (j as f32 - b as f32).powi(2)
                        + (k as f32 - c as f32).powi(2);
                    best = best.min(dd);
                }
            }
            assert_eq!(d[idx], best, "at {i} {j} {k}");
        }
    }

    /// `near_edge` is the edge pixels dilated by `k` in the Chebyshev metric: checked against
    /// that definition pixel by pixel.
    #[test]
    fn near_edge_is_the_chebyshev_band_of_the_edge() {
        let (w, h) = (13usize, 9usize);
        let lit: Vec<bool> = (0..w * h).map(|p| (p * 7 + p / w) % 5 < 2).collect();
        let edge = near_edge(&lit, w as u32, h as u32, 0);
        for k in 0..3usize {
            let band = near_edge(&lit, w as u32, h as u32, k as u32);
            for p in 0..w * h {
                let (x, y) = ((p % w) as i64, (p / w) as i64);
                let expect = (0..w * h).any(|q| {
                    let (a, b) = ((q % w) as i64, (q / w) as i64);
                    edge[q] && (a - x).abs().max((b - y).abs()) <= k as i64
                });
                assert_eq!(band[p], expect, "pixel {p}, k {k}");
            }
        }
    }
}
