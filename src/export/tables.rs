//! The marching-cubes case table, generated at start-up from first principles rather than
//! copied, so that every rule it follows is visible and tested.
//!
//! A case is the 8-bit inside mask of a cell's corners (corner `c` = bits `x | y << 1 | z << 2`,
//! inside = value < 0) plus one bit per cube face saying, for a face whose inside corners are
//! diagonal (an *ambiguous* face), whether they are joined across the face. The bit comes from
//! the asymptotic decider on the face's four values alone, so the two cells sharing a face
//! always draw the same segments on it: the surface is watertight.
//!
//! Construction of a case:
//! 1. On every face, draw segments between the crossed edges (one segment for 2 crossings; two
//!    for an ambiguous face, cutting off the two corners of the side that is *not* joined).
//! 2. Orient each segment so that the surface normal points toward the outside corners: with
//!    `d` the in-face direction from the inside to the outside corners and `n_F` the outward
//!    face normal, the boundary of an outward-oriented patch runs along `d x n_F` (Stokes: the
//!    patch lies to the left of its boundary seen from the normal's side, i.e. `N x t` points
//!    into the cell, `-n_F`).
//! 3. Every crossed edge lies on two faces, so it is the head of one segment and the tail of
//!    one: the segments chain into closed loops.
//! 4. Triangulate each loop (keeping its orientation) by dynamic programming over polygon
//!    triangulations, minimising total diagonal length (edge midpoints as positions), and never
//!    using a diagonal between two vertices of a common cube face that the face rule gives to
//!    the neighbouring cell. (Two vertices of a common face not joined by its segment lie on
//!    an ambiguous face; if both cells drew that diagonal the edge would have four
//!    triangles.) Every other diagonal joins two edges that share no face and belongs to this
//!    cell only. The mesh is then a closed 2-manifold: each mesh edge is a face segment (one
//!    triangle in each of the two cells) or a diagonal of one loop (two triangles of it).
//!
//! Edge `e` = `axis * 4 + r`, where `r = bu | bv << 1` gives the corner bits of the two other
//! axes (`u < v`), and the edge runs from the corner with the axis bit 0 to the one with it 1.
//! Face `f` = `axis * 2 + side`.

use std::sync::OnceLock;

/// Cases: 8 corner bits plus 6 face bits.
pub(crate) const CASES: usize = 1 << 14;

/// The two axes other than `a`, increasing.
#[inline]
pub(crate) const fn other_axes(a: usize) -> (usize, usize) {
    match a {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

/// The corners at both ends of edge `e`: (axis bit 0, axis bit 1).
#[inline]
pub(crate) const fn edge_corners(e: usize) -> (usize, usize) {
    let a = e / 4;
    let (u, v) = other_axes(a);
    let r = e % 4;
    let c0 = ((r & 1) << u) | (((r >> 1) & 1) << v);
    (c0, c0 | (1 << a))
}

/// The edge along axis `a` that starts at corner `c0` (whose `a` bit is 0).
#[inline]
const fn edge_from(a: usize, c0: usize) -> usize {
    let (u, v) = other_axes(a);
    a * 4 + ((c0 >> u) & 1) + (((c0 >> v) & 1) << 1)
}

/// The four corners of face `f` in face-local order (u, v) = (0,0), (1,0), (0,1), (1,1).
#[inline]
pub(crate) const fn face_corners(f: usize) -> [usize; 4] {
    let (a, side) = (f / 2, f % 2);
    let (u, v) = other_axes(a);
    let base = side << a;
    [base, base | (1 << u), base | (1 << v), base | (1 << u) | (1 << v)]
}

/// Whether face `f` is ambiguous for inside mask `case` (inside corners on one diagonal).
#[inline]
pub(crate) fn face_ambiguous(case: usize, f: usize) -> bool {
    let q = face_corners(f).map(|c| (case >> c) & 1);
    q[0] == q[3] && q[1] == q[2] && q[0] != q[1]
}

fn corner_pos(c: usize) -> [f64; 3] {
    [(c & 1) as f64, ((c >> 1) & 1) as f64, ((c >> 2) & 1) as f64]
}

fn edge_mid(e: usize) -> [f64; 3] {
    let (c0, c1) = edge_corners(e);
    let (p, q) = (corner_pos(c0), corner_pos(c1));
    [(p[0] + q[0]) / 2.0, (p[1] + q[1]) / 2.0, (p[2] + q[2]) / 2.0]
}

/// The two faces edge `e` lies on.
fn edge_faces(e: usize) -> [usize; 2] {
    let a = e / 4;
    let (u, v) = other_axes(a);
    let (c0, _) = edge_corners(e);
    [u * 2 + ((c0 >> u) & 1), v * 2 + ((c0 >> v) & 1)]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The generated table: triangles (as edge ids) of every case.
pub(crate) struct Table {
    /// `offsets[case]..offsets[case + 1]` indexes `tris`.
    offsets: Vec<u32>,
    tris: Vec<[u8; 3]>,
    /// Per corner mask: bit `f` set when face `f` is ambiguous.
    pub(crate) ambiguous: [u8; 256],
    /// Loops that had no valid triangulation (none: checked by a test).
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) failures: usize,
}

impl Table {
    /// Triangles of a case (`corner mask | face bits << 8`).
    #[inline]
    pub(crate) fn triangles(&self, case: usize) -> &[[u8; 3]] {
        &self.tris[self.offsets[case] as usize..self.offsets[case + 1] as usize]
    }
}

/// The table, built once.
pub(crate) fn table() -> &'static Table {
    static TABLE: OnceLock<Table> = OnceLock::new();
    TABLE.get_or_init(build)
}

fn build() -> Table {
    let mut offsets = Vec::with_capacity(CASES + 1);
    let mut tris = Vec::new();
    let mut ambiguous = [0u8; 256];
    for (case, amb) in ambiguous.iter_mut().enumerate() {
        for f in 0..6 {
            if face_ambiguous(case, f) {
                *amb |= 1 << f;
            }
        }
    }
    let mut failures = 0;
    for idx in 0..CASES {
        offsets.push(tris.len() as u32);
        let (case, faces) = (idx & 0xff, idx >> 8);
        if faces & !(ambiguous[case] as usize) != 0 {
            // Face bits on unambiguous faces never occur at run time.
            continue;
        }
        let (t, fail) = case_triangles(case, faces);
        failures += fail;
        tris.extend(t);
    }
    offsets.push(tris.len() as u32);
    Table { offsets, tris, ambiguous, failures }
}

/// Oriented face segments (tail edge, head edge) of a case.
fn segments(case: usize, faces: usize) -> Vec<(usize, usize)> {
    let inside = |c: usize| (case >> c) & 1 == 1;
    let mut segs = Vec::new();
    for f in 0..6 {
        let (a, side) = (f / 2, f % 2);
        let (u, v) = other_axes(a);
        let q = face_corners(f);
        // Boundary edges of the face and the local corners they join.
        let face_edges = [
            (edge_from(u, q[0]), 0, 1),
            (edge_from(v, q[1]), 1, 3),
            (edge_from(u, q[2]), 2, 3),
            (edge_from(v, q[0]), 0, 2),
        ];
        let crossed: Vec<usize> =
            face_edges.iter().filter(|&&(_, i, j)| inside(q[i]) != inside(q[j])).map(|e| e.0).collect();
        let mut pairs = Vec::new();
        if crossed.len() == 2 {
            pairs.push((crossed[0], crossed[1]));
        } else if crossed.len() == 4 {
            // Cut off the corners that are not joined: the inside ones unless the face bit
            // says the inside corners are joined across the face.
            let joined = (faces >> f) & 1 == 1;
            for (li, &c) in q.iter().enumerate() {
                if inside(c) != joined {
                    let es: Vec<usize> =
                        face_edges.iter().filter(|&&(_, i, j)| i == li || j == li).map(|e| e.0).collect();
                    pairs.push((es[0], es[1]));
                }
            }
        }
        let mut n_f = [0.0; 3];
        n_f[a] = if side == 1 { 1.0 } else { -1.0 };
        for (e1, e2) in pairs {
            let (mut x, mut y) = ([0.0; 3], [0.0; 3]);
            for e in [e1, e2] {
                let (c0, c1) = edge_corners(e);
                let (ci, co) = if inside(c0) { (c0, c1) } else { (c1, c0) };
                let (pi, po) = (corner_pos(ci), corner_pos(co));
                for k in 0..3 {
                    x[k] += pi[k] / 2.0;
                    y[k] += po[k] / 2.0;
                }
            }
            let t_req = cross(sub(y, x), n_f);
            if dot(sub(edge_mid(e2), edge_mid(e1)), t_req) > 0.0 {
                segs.push((e1, e2));
            } else {
                segs.push((e2, e1));
            }
        }
    }
    segs
}

/// Triangles of one case and the number of loops that could not be triangulated.
fn case_triangles(case: usize, faces: usize) -> (Vec<[u8; 3]>, usize) {
    let segs = segments(case, faces);
    let mut next = [usize::MAX; 12];
    for &(t, h) in &segs {
        next[t] = h;
    }
    let mut used = [false; 12];
    let mut out = Vec::new();
    let mut failures = 0;
    for &(start, _) in &segs {
        if used[start] {
            continue;
        }
        let mut lp = Vec::new();
        let mut e = start;
        while !used[e] && e != usize::MAX {
            used[e] = true;
            lp.push(e);
            e = next[e];
        }
        match triangulate(&lp) {
            Some(t) => out.extend(t),
            None => failures += 1,
        }
    }
    (out, failures)
}

/// Minimum-diagonal-length triangulation of the loop avoiding face-sharing diagonals.
fn triangulate(lp: &[usize]) -> Option<Vec<[u8; 3]>> {
    let n = lp.len();
    if n < 3 {
        return None;
    }
    // Two loop vertices on a common face that are not joined by its segment lie on an
    // ambiguous face. Such a diagonal is given to exactly one of the two cells sharing the
    // face: pairs on parallel edges to the cell that has the face as its side 0, pairs on
    // perpendicular edges to the other. (Giving all of them to one side leaves 12 loops of
    // 9 vertices with no triangulation; this split leaves none: checked by a test.)
    let forbidden = |a: usize, b: usize| {
        let (fa, fb) = (edge_faces(lp[a]), edge_faces(lp[b]));
        let parallel = lp[a] / 4 == lp[b] / 4;
        fa.iter().any(|f| fb.contains(f) && (f % 2 == 1) == parallel)
    };
    let is_side = |a: usize, b: usize| b == a + 1 || (a == 0 && b == n - 1);
    let allowed = |a: usize, b: usize| is_side(a, b) || !forbidden(a, b);
    let len = |a: usize, b: usize| {
        if is_side(a, b) {
            0.0
        } else {
            let d = sub(edge_mid(lp[a]), edge_mid(lp[b]));
            dot(d, d).sqrt()
        }
    };
    // cost[i][j]: best triangulation of the sub-polygon i..=j (closed by chord i-j).
    let mut cost = vec![vec![f64::INFINITY; n]; n];
    let mut split = vec![vec![usize::MAX; n]; n];
    for i in 0..n - 1 {
        cost[i][i + 1] = 0.0;
    }
    for gap in 2..n {
        for i in 0..n - gap {
            let j = i + gap;
            if !allowed(i, j) {
                continue;
            }
            for k in i + 1..j {
                let c = cost[i][k] + cost[k][j] + len(i, k) + len(k, j);
                if c < cost[i][j] {
                    cost[i][j] = c;
                    split[i][j] = k;
                }
            }
        }
    }
    if !cost[0][n - 1].is_finite() {
        return None;
    }
    let mut tris = Vec::with_capacity(n - 2);
    let mut stack = vec![(0, n - 1)];
    while let Some((i, j)) = stack.pop() {
        if j <= i + 1 {
            continue;
        }
        let k = split[i][j];
        tris.push([lp[i] as u8, lp[k] as u8, lp[j] as u8]);
        stack.push((i, k));
        stack.push((k, j));
    }
    Some(tris)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn every_case_triangulates_into_closed_oriented_patches() {
        let t = table();
        assert_eq!(t.failures, 0, "loops without a face-safe triangulation");
        for idx in 0..CASES {
            let (case, faces) = (idx & 0xff, idx >> 8);
            if faces & !(t.ambiguous[case] as usize) != 0 {
                continue;
            }
            let tris = t.triangles(idx);
            let crossed = (0..12)
                .filter(|&e| {
                    let (a, b) = edge_corners(e);
                    (case >> a) & 1 != (case >> b) & 1
                })
                .count();
            // Euler: each loop of n vertices gives n - 2 triangles.
            assert_eq!(tris.is_empty(), crossed == 0, "case {idx}");
            // Directed edges: interior ones come in opposite pairs, boundary ones are face
            // segments, each used once.
            let mut directed: HashMap<(u8, u8), usize> = HashMap::new();
            for tr in tris {
                for k in 0..3 {
                    *directed.entry((tr[k], tr[(k + 1) % 3])).or_default() += 1;
                }
            }
            let segs = segments(case, faces);
            for (&(a, b), &n) in &directed {
                assert_eq!(n, 1, "case {idx}: directed edge {a}->{b} used {n} times");
                let boundary = segs.contains(&(a as usize, b as usize));
                let interior = directed.contains_key(&(b, a));
                assert!(boundary != interior, "case {idx}: edge {a}->{b}");
            }
            // Every face segment is a triangle side.
            for &(a, b) in &segs {
                assert!(directed.contains_key(&(a as u8, b as u8)), "case {idx}: segment {a}->{b} unused");
            }
        }
    }

    #[test]
    fn single_corner_normal_points_out() {
        // Corner 0 inside: the triangle's normal must point away from corner 0, i.e. (1,1,1).
        let t = table();
        let tris = t.triangles(1);
        assert_eq!(tris.len(), 1);
        let [a, b, c] = tris[0].map(|e| edge_mid(e as usize));
        let n = cross(sub(b, a), sub(c, a));
        assert!(n.iter().all(|&x| x > 0.0), "{n:?}");
    }
}
