//! The board grid (steps 3 and 4 of [`super`]): grown from a seed candidate by local
//! homographies, cut to the board's size and put in board order.

use super::*;

/// Angular tolerance when matching a neighbour to an edge direction.
pub(super) const EDGE_TOL_RAD: f64 = 0.35;
/// Accept radius around a predicted corner, as a fraction of the local spacing.
pub(super) const ACCEPT_FRACTION: f64 = 0.3;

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

pub(super) fn apply_h(h: &Matrix3<f64>, p: Vector2<f64>) -> Option<Vector2<f64>> {
    let q = h * Vector3::new(p.x, p.y, 1.0);
    (q.z.abs() > 1e-12).then(|| Vector2::new(q.x / q.z, q.y / q.z))
}

type Cell = (i32, i32);

pub(super) struct Grid {
    pub(super) cells: std::collections::HashMap<Cell, usize>,
}

impl Grid {
    pub(super) fn get(&self, c: Cell) -> Option<usize> {
        self.cells.get(&c).copied()
    }

    /// Predicted pixel position of a cell and the local spacing there.
    pub(super) fn predict(&self, c: Cell, cand: &[Candidate]) -> Option<(Vector2<f64>, f64)> {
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
pub(super) fn seed_neighbours(seed: usize, cand: &[Candidate]) -> [Option<usize>; 4] {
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

pub(super) fn grow(seed: usize, cand: &[Candidate], max_extent: i32) -> Option<Grid> {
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
pub(super) fn best_window(grid: &Grid, cand: &[Candidate], n0: i32, n1: i32) -> Option<Vec<Vec<usize>>> {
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
pub(super) fn order_board(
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
