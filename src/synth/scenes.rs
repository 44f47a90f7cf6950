//! What the synthetic rig puts on the table: the printed board, the built-in objects (sphere,
//! chair, torus knot), OBJ files, and calibration pins. Everything is in the board frame
//! (z up, board in z = 0), metres, with counter-clockwise (outward) winding.
//!
//! Board print (the same rule as `rig-chair`, rendered by an independent tool): square
//! `(a, b)` covers `[a s, (a+1) s] x [b s, (b+1) s]` for `a = -1..nx-1`, `b = -1..ny-1`, and is
//! black iff `a + b` is even. Inner corner `(i, j)` is at `(i s, j s)`. The black corner squares
//! are `(-1, -1)` and `(-1, ny-1)` (ny - 1 is even when nx is odd, as 9 x 6), so the origin next
//! to `(-1, -1)` with x along the nx corners and y along the ny corners gives z = x X y up, as
//! the capture format requires; from `(-1, ny-1)` y would run toward -y and z would point down.

use std::f64::consts::PI;
use std::path::PathBuf;

use nalgebra::{Rotation3, Vector3};

use crate::mesh::Mesh;

use super::SynthError;

type V3 = Vector3<f64>;

/// The printed checkerboard and the table under it.
#[derive(Clone, Debug, PartialEq)]
pub struct BoardLayout {
    /// Inner corners along x, along y.
    pub inner_corners: [u32; 2],
    /// Square edge, metres.
    pub square: f64,
    /// White paper around the squares, metres.
    pub margin: f64,
    /// Albedo of black squares.
    pub albedo_black: f64,
    /// Albedo of white squares.
    pub albedo_white: f64,
    /// Albedo of the paper margin.
    pub albedo_margin: f64,
    /// Albedo of the table (the plane z = 0 outside the paper).
    pub albedo_table: f64,
}

impl Default for BoardLayout {
    /// The values of `rig-chair`'s board, so both synthetic paths print the same target.
    fn default() -> Self {
        BoardLayout {
            inner_corners: [9, 6],
            square: 0.02,
            margin: 0.02,
            albedo_black: 0.04,
            albedo_white: 0.8,
            albedo_margin: 0.8,
            albedo_table: 0.25,
        }
    }
}

impl BoardLayout {
    /// The printed squares' extent `(x_lo, x_hi, y_lo, y_hi)`.
    pub fn squares_rect(&self) -> [f64; 4] {
        let s = self.square;
        [-s, self.inner_corners[0] as f64 * s, -s, self.inner_corners[1] as f64 * s]
    }

    /// The paper's extent (squares plus margin).
    pub fn paper_rect(&self) -> [f64; 4] {
        let [a, b, c, d] = self.squares_rect();
        let m = self.margin;
        [a - m, b + m, c - m, d + m]
    }

    /// Albedo of the table plane at board point (x, y).
    pub fn albedo(&self, x: f64, y: f64) -> f64 {
        let [x0, x1, y0, y1] = self.squares_rect();
        if x >= x0 && x < x1 && y >= y0 && y < y1 {
            let s = self.square;
            let (a, b) = ((x / s).floor() as i64, (y / s).floor() as i64);
            return if (a + b).rem_euclid(2) == 0 { self.albedo_black } else { self.albedo_white };
        }
        let [p0, p1, q0, q1] = self.paper_rect();
        if x >= p0 && x <= p1 && y >= q0 && y <= q1 {
            self.albedo_margin
        } else {
            self.albedo_table
        }
    }

    /// Inner corner `(i, j)`, board frame.
    pub fn corner(&self, i: u32, j: u32) -> V3 {
        V3::new(i as f64 * self.square, j as f64 * self.square, 0.0)
    }

    /// Centre of the inner-corner grid.
    pub fn centre(&self) -> V3 {
        let c = self.corner(self.inner_corners[0] - 1, self.inner_corners[1] - 1);
        c * 0.5
    }
}

/// What stands on the board.
#[derive(Clone, Debug, PartialEq)]
pub enum SceneKind {
    /// A sphere resting on the board.
    Sphere,
    /// A chair made of boxes, with thin legs.
    Chair,
    /// A (2, 3) torus knot, tilted: concavities and self-shadowing.
    Knot,
    /// A mesh from an OBJ file.
    Obj(PathBuf),
}

impl SceneKind {
    /// `sphere`, `chair`, `knot`, or a path to an OBJ file.
    pub fn parse(s: &str) -> Self {
        match s {
            "sphere" => SceneKind::Sphere,
            "chair" => SceneKind::Chair,
            "knot" => SceneKind::Knot,
            p => SceneKind::Obj(PathBuf::from(p)),
        }
    }

    /// Name recorded in `truth.json`.
    pub fn name(&self) -> String {
        match self {
            SceneKind::Sphere => "sphere".into(),
            SceneKind::Chair => "chair".into(),
            SceneKind::Knot => "knot".into(),
            SceneKind::Obj(p) => p.display().to_string(),
        }
    }
}

/// Where built-in objects stand (board frame): inside the board, away from the pins, as in
/// `rig-chair`.
pub const OBJECT_AT: [f64; 2] = [0.08, 0.05];
/// Height of the built-in chair (and the size OBJ files are scaled to), metres.
pub const OBJECT_HEIGHT: f64 = 0.11;
/// Yaw of the chair about z, degrees (rig-chair's).
pub const CHAIR_YAW_DEG: f64 = 25.0;
/// Object albedo.
pub const OBJECT_ALBEDO: f64 = 0.6;
/// Pin albedo.
pub const PIN_ALBEDO: f64 = 0.7;
/// Pin radius and height, metres (rig-chair's).
pub const PIN_RADIUS: f64 = 0.0015;
/// Pin height, metres.
pub const PIN_HEIGHT: f64 = 0.04;

/// The object mesh of a scene, board frame. OBJ files are used as they are with
/// `keep_obj_coords`, else scaled so their largest extent is [`OBJECT_HEIGHT`], stood on
/// z = 0 and centred on [`OBJECT_AT`].
pub fn object_mesh(kind: &SceneKind, keep_obj_coords: bool) -> Result<Mesh, SynthError> {
    let mut m = match kind {
        SceneKind::Sphere => {
            let r = 0.04;
            let mut m = icosphere(4);
            for p in &mut m.positions {
                *p = [OBJECT_AT[0] + r * p[0], OBJECT_AT[1] + r * p[1], r + r * p[2]];
            }
            m
        }
        SceneKind::Chair => chair(),
        SceneKind::Knot => knot(),
        SceneKind::Obj(path) => {
            let m = Mesh::read_obj(path)?;
            if m.triangles.is_empty() {
                return Err(SynthError::Invalid(format!("{}: the OBJ file has no faces", path.display())));
            }
            if keep_obj_coords {
                m
            } else {
                normalise(m)
            }
        }
    };
    m.normals.clear();
    orient_outward(&mut m);
    Ok(m)
}

/// Scales a mesh to the rig's object size and stands it on the board.
fn normalise(mut m: Mesh) -> Mesh {
    let Some((lo, hi)) = m.bounds() else { return m };
    let ext = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let k = if ext > 0.0 { OBJECT_HEIGHT / ext } else { 1.0 };
    let c = [(lo[0] + hi[0]) * 0.5, (lo[1] + hi[1]) * 0.5];
    for p in &mut m.positions {
        *p = [OBJECT_AT[0] + k * (p[0] - c[0]), OBJECT_AT[1] + k * (p[1] - c[1]), k * (p[2] - lo[2])];
    }
    m
}

/// Signed volume (divergence theorem); positive for a closed mesh wound outward.
pub fn signed_volume(m: &Mesh) -> f64 {
    m.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| V3::from(m.positions[i as usize]));
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum()
}

/// Flips every triangle when the mesh encloses negative volume (an inward-wound file).
fn orient_outward(m: &mut Mesh) {
    if signed_volume(m) < 0.0 {
        for t in &mut m.triangles {
            t.swap(1, 2);
        }
    }
}

/// An axis-aligned box, outward winding.
fn box_mesh(lo: [f64; 3], hi: [f64; 3]) -> Mesh {
    let positions = (0..8)
        .map(|i| {
            [
                if i & 1 == 0 { lo[0] } else { hi[0] },
                if i & 2 == 0 { lo[1] } else { hi[1] },
                if i & 4 == 0 { lo[2] } else { hi[2] },
            ]
        })
        .collect();
    // Vertex i has bits (x, y, z); each face is listed counter-clockwise from outside.
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let triangles = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    Mesh { positions, normals: vec![], triangles }
}

/// rig-chair's chair: four 8 mm legs, a seat and a backrest, 0.12 m tall before scaling to
/// [`OBJECT_HEIGHT`], turned [`CHAIR_YAW_DEG`] about z and standing at [`OBJECT_AT`].
fn chair() -> Mesh {
    let mut m = Mesh::default();
    let (leg_in, leg_out, leg_top): (f64, f64, f64) = (0.020, 0.028, 0.045);
    for sx in [-1.0f64, 1.0] {
        for sy in [-1.0, 1.0] {
            let xs = [sx * leg_in, sx * leg_out];
            let ys = [sy * leg_in, sy * leg_out];
            m.append(&box_mesh(
                [xs[0].min(xs[1]), ys[0].min(ys[1]), 0.0],
                [xs[0].max(xs[1]), ys[0].max(ys[1]), leg_top],
            ));
        }
    }
    m.append(&box_mesh([-0.03, -0.03, 0.045], [0.03, 0.03, 0.055]));
    m.append(&box_mesh([-0.03, 0.022, 0.055], [0.03, 0.03, 0.12]));
    let k = OBJECT_HEIGHT / 0.12;
    let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), CHAIR_YAW_DEG.to_radians());
    for p in &mut m.positions {
        let q = rot * (V3::from(*p) * k);
        *p = [q.x + OBJECT_AT[0], q.y + OBJECT_AT[1], q.z];
    }
    m
}

/// Subdivided icosahedron on the unit sphere.
pub(crate) fn icosphere(levels: u32) -> Mesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut pos: Vec<V3> = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|p| V3::from(*p).normalize())
    .collect();
    let mut tris: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid = std::collections::HashMap::new();
        let mut next = Vec::with_capacity(tris.len() * 4);
        let mut midpoint = |a: u32, b: u32, pos: &mut Vec<V3>| -> u32 {
            *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                pos.push(((pos[a as usize] + pos[b as usize]) * 0.5).normalize());
                (pos.len() - 1) as u32
            })
        };
        for [a, b, c] in tris {
            let ab = midpoint(a, b, &mut pos);
            let bc = midpoint(b, c, &mut pos);
            let ca = midpoint(c, a, &mut pos);
            next.extend_from_slice(&[[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        tris = next;
    }
    Mesh { positions: pos.iter().map(|p| [p.x, p.y, p.z]).collect(), normals: vec![], triangles: tris }
}

/// A closed tube of radius `r` along a closed curve given by `frame(s)` for s in [0, 1):
/// returns (centre, unit tangent, a unit vector not parallel to the tangent).
pub(crate) fn tube(n_along: usize, n_around: usize, r: f64, frame: impl Fn(f64) -> (V3, V3, V3)) -> Mesh {
    let mut positions = Vec::with_capacity(n_along * n_around);
    for i in 0..n_along {
        let (c, tng, hint) = frame(i as f64 / n_along as f64);
        let nrm = (hint - tng * hint.dot(&tng)).normalize();
        let bin = tng.cross(&nrm);
        for j in 0..n_around {
            let a = 2.0 * PI * j as f64 / n_around as f64;
            let p = c + (nrm * a.cos() + bin * a.sin()) * r;
            positions.push([p.x, p.y, p.z]);
        }
    }
    let id = |i: usize, j: usize| ((i % n_along) * n_around + j % n_around) as u32;
    let mut triangles = Vec::with_capacity(2 * n_along * n_around);
    for i in 0..n_along {
        for j in 0..n_around {
            triangles.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
            triangles.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
        }
    }
    Mesh { positions, normals: vec![], triangles }
}

/// A (2, 3) torus knot tube, tilted 55 degrees about x so it stands up (about 0.07 m tall),
/// resting on its lowest vertex at [`OBJECT_AT`].
fn knot() -> Mesh {
    let mut m = knot_tube(0.028, 0.013, 0.0075, 360, 18);
    let rot = Rotation3::from_axis_angle(&Vector3::x_axis(), 55f64.to_radians());
    let pts: Vec<V3> = m.positions.iter().map(|p| rot * V3::from(*p)).collect();
    let zmin = pts.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
    let (lo, hi) = pts
        .iter()
        .fold((V3::repeat(f64::INFINITY), V3::repeat(f64::NEG_INFINITY)), |(l, h), p| (l.inf(p), h.sup(p)));
    let c = (lo + hi) * 0.5;
    m.positions =
        pts.iter().map(|p| [p.x - c.x + OBJECT_AT[0], p.y - c.y + OBJECT_AT[1], p.z - zmin]).collect();
    m
}

/// A (2, 3) torus knot tube around the z axis: core radius `big_r`, the knot's swing `a` about
/// it, tube radius `tube_r`, `n_along` rings of `n_around` vertices.
pub(crate) fn knot_tube(big_r: f64, a: f64, tube_r: f64, n_along: usize, n_around: usize) -> Mesh {
    let (p, q) = (2.0, 3.0);
    let curve = |s: f64| {
        let t = 2.0 * PI * s;
        let rr = big_r + a * (q * t).cos();
        V3::new(rr * (p * t).cos(), rr * (p * t).sin(), -a * (q * t).sin())
    };
    tube(n_along, n_around, tube_r, |s| {
        let t = 2.0 * PI * s;
        let h = 1e-6;
        let c = curve(s);
        let tng = (curve(s + h) - curve(s - h)).normalize();
        // From the torus core circle to the knot: never parallel to the tangent, and periodic.
        let core = V3::new(big_r * (p * t).cos(), big_r * (p * t).sin(), 0.0);
        (c, tng, c - core)
    })
}

/// A vertical pin: a closed cylinder standing on the board.
pub fn pin_mesh(at: [f64; 2], height: f64, radius: f64) -> Mesh {
    let n = 24;
    let mut positions = Vec::with_capacity(2 * n + 2);
    for z in [0.0, height] {
        for j in 0..n {
            let a = 2.0 * PI * j as f64 / n as f64;
            positions.push([at[0] + radius * a.cos(), at[1] + radius * a.sin(), z]);
        }
    }
    positions.push([at[0], at[1], 0.0]);
    positions.push([at[0], at[1], height]);
    let (bot, top) = ((2 * n) as u32, (2 * n + 1) as u32);
    let mut triangles = Vec::new();
    for j in 0..n {
        let (a, b) = (j as u32, ((j + 1) % n) as u32);
        let (c, d) = (a + n as u32, b + n as u32);
        triangles.push([a, b, d]);
        triangles.push([a, d, c]);
        triangles.push([bot, b, a]);
        triangles.push([top, c, d]);
    }
    Mesh { positions, normals: vec![], triangles }
}

/// Spacing of the bumpy ground's vertex lattice, metres: well under a pixel's footprint on the
/// table at 256 px wide (about 1 mm) against a shortest wavelength of 40 mm, so the facets
/// hardly show in the shading.
pub const BUMP_LATTICE_M: f64 = 0.002;
/// Width of each rise from flat ground to full bump height, metres.
pub const BUMP_RAMP_M: f64 = 0.015;
/// How far the bumps reach past the printed squares on every side, metres (ramps included):
/// the shadows of an object on the board fall within it at the lights `umbra synth` places.
pub const BUMP_REACH_M: f64 = 0.12;
/// Half the side of the flat skirt around the bump patch, metres: the whole table the fixed
/// camera sees, so every ground pixel of the view sees the ground mesh.
pub const BUMP_SKIRT_M: f64 = 5.0;

/// A smooth random height field over the table around the board (board frame, metres), for
/// `umbra synth --ground-bumps`: `z = peak * f(x, y) * window(x, y)`, `f` the sum of six sines
/// of random direction, wavelength (40 to 90 mm) and phase for `seed`, shifted and scaled into
/// [0, 1] over the patch. `window` is 0 over the printed squares (a real board lies flat, and
/// the pose is fitted to its corners and the pins stand on it) and under the object's foot (the
/// vertices within 2 mm of z = 0, plus 5 mm), rises over [`BUMP_RAMP_M`] to 1 outside them, and
/// falls back to 0 over the last [`BUMP_RAMP_M`] of the patch (the squares plus
/// [`BUMP_REACH_M`] on every side). A flat skirt out to [`BUMP_SKIRT_M`] joins the patch's
/// edge without a crack, so the mesh is the whole ground: the table plane where it is flat.
pub fn bump_mesh(object: &Mesh, centre: &Vector3<f64>, board: &BoardLayout, peak_m: f64, seed: u64) -> Mesh {
    let mut rng = crate::rng::SplitMix64::new(seed ^ 0x6275_6d70);
    let waves: Vec<(f64, f64, f64)> = (0..6)
        .map(|_| {
            let angle = rng.next_f64() * 2.0 * PI;
            let k = 2.0 * PI / (0.04 + 0.05 * rng.next_f64());
            (k * angle.cos(), k * angle.sin(), rng.next_f64() * 2.0 * PI)
        })
        .collect();
    let foot = object
        .positions
        .iter()
        .filter(|p| p[2] < 0.002)
        .map(|p| ((p[0] - centre.x).powi(2) + (p[1] - centre.y).powi(2)).sqrt())
        .fold(0.0, f64::max)
        + 0.005;
    let smooth = |t: f64| {
        let t = t.clamp(0.0, 1.0);
        t * t * (3.0 - 2.0 * t)
    };
    let [x0, x1, y0, y1] = board.squares_rect();
    // Distance outside the squares (0 on and inside them).
    let outside = |x: f64, y: f64| {
        let dx = (x0 - x).max(x - x1).max(0.0);
        let dy = (y0 - y).max(y - y1).max(0.0);
        dx.hypot(dy)
    };
    let (px0, px1, py0, py1) = (x0 - BUMP_REACH_M, x1 + BUMP_REACH_M, y0 - BUMP_REACH_M, y1 + BUMP_REACH_M);
    let window = |x: f64, y: f64| {
        let r = (x - centre.x).hypot(y - centre.y);
        let to_edge = (x - px0).min(px1 - x).min(y - py0).min(py1 - y);
        smooth((r - foot) / BUMP_RAMP_M) * smooth(outside(x, y) / BUMP_RAMP_M) * smooth(to_edge / BUMP_RAMP_M)
    };
    let nx = ((px1 - px0) / BUMP_LATTICE_M).ceil() as usize + 1;
    let ny = ((py1 - py0) / BUMP_LATTICE_M).ceil() as usize + 1;
    let (sx, sy) = ((px1 - px0) / (nx - 1) as f64, (py1 - py0) / (ny - 1) as f64);
    let xy = |i: usize, j: usize| (px0 + sx * i as f64, py0 + sy * j as f64);
    let raw: Vec<f64> = (0..nx * ny)
        .map(|q| {
            let (x, y) = xy(q % nx, q / nx);
            waves.iter().map(|(kx, ky, ph)| (kx * x + ky * y + ph).sin()).sum()
        })
        .collect();
    let (lo, hi) = raw.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    let mut m = Mesh::default();
    for (q, &v) in raw.iter().enumerate() {
        let (x, y) = xy(q % nx, q / nx);
        let f = if hi > lo { (v - lo) / (hi - lo) } else { 0.0 };
        m.positions.push([x, y, peak_m * f * window(x, y)]);
    }
    let mut peak = m.positions.iter().map(|p| p[2]).fold(0.0, f64::max);
    if peak <= 0.0 {
        peak = 1.0;
    }
    // Rescaled so the highest point is the peak asked for.
    for p in &mut m.positions {
        p[2] *= peak_m / peak;
    }
    let v = |a: usize, b: usize| (a + nx * b) as u32;
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            m.triangles.push([v(i, j), v(i + 1, j), v(i + 1, j + 1)]);
            m.triangles.push([v(i, j), v(i + 1, j + 1), v(i, j + 1)]);
        }
    }
    // The skirt: the ring between the patch's edge (z = 0 there) and a far square, as four
    // trapezoids, each a fan from its two outer corners over the patch's edge vertices.
    let base = m.positions.len() as u32;
    let (cx, cy) = ((px0 + px1) / 2.0, (py0 + py1) / 2.0);
    for (x, y) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
        m.positions.push([cx + x * BUMP_SKIRT_M, cy + y * BUMP_SKIRT_M, 0.0]);
    }
    // The edge counter-clockwise seen from above (+z), with the outer corner behind it.
    let sides: [(Vec<u32>, u32); 4] = [
        ((0..nx).map(|i| v(i, 0)).collect(), 0),
        ((0..ny).map(|j| v(nx - 1, j)).collect(), 1),
        ((0..nx).rev().map(|i| v(i, ny - 1)).collect(), 2),
        ((0..ny).rev().map(|j| v(0, j)).collect(), 3),
    ];
    for (edge, k) in &sides {
        let (a, b) = (base + k, base + (k + 1) % 4);
        let mid = edge.len() / 2;
        for (w, pair) in edge.windows(2).enumerate() {
            let outer = if w < mid { a } else { b };
            m.triangles.push([pair[1], pair[0], outer]);
        }
        m.triangles.push([edge[mid], a, b]);
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_ins_are_closed_and_outward() {
        for kind in [SceneKind::Sphere, SceneKind::Chair, SceneKind::Knot] {
            let m = object_mesh(&kind, false).unwrap();
            assert!(signed_volume(&m) > 0.0, "{kind:?}");
            let (lo, hi) = m.bounds().unwrap();
            assert!(lo[2].abs() < 1e-12, "{kind:?} stands on the board: z_min {}", lo[2]);
            assert!(hi[2] > 0.05 && hi[2] < 0.13, "{kind:?} height {}", hi[2]);
        }
        let chair = object_mesh(&SceneKind::Chair, false).unwrap();
        assert_eq!(chair.triangles.len(), 72);
        let (_, hi) = chair.bounds().unwrap();
        assert!((hi[2] - 0.11).abs() < 1e-12);
        // Each box has its own volume: 4 legs + seat + back (unscaled dims times k^3).
        let k: f64 = 0.11 / 0.12;
        let want = (4.0 * 0.008 * 0.008 * 0.045 + 0.06 * 0.06 * 0.01 + 0.06 * 0.008 * 0.065) * k.powi(3);
        assert!((signed_volume(&chair) - want).abs() < 1e-12);
        let pin = pin_mesh([0.0, 0.0], 0.04, 0.0015);
        assert!(signed_volume(&pin) > 0.0);
    }

    #[test]
    fn board_frame_is_right_handed_with_black_origin_square() {
        let b = BoardLayout::default();
        let s = b.square;
        // The square touching the origin at (-x, -y) is black; its neighbours are white.
        assert_eq!(b.albedo(-0.5 * s, -0.5 * s), b.albedo_black);
        assert_eq!(b.albedo(0.5 * s, -0.5 * s), b.albedo_white);
        assert_eq!(b.albedo(-0.5 * s, 0.5 * s), b.albedo_white);
        // The other black corner square is (-1, ny-1); the two corner squares at x = nx-1 are white.
        let (nx, ny) = (b.inner_corners[0] as f64, b.inner_corners[1] as f64);
        assert_eq!(b.albedo(-0.5 * s, (ny - 0.5) * s), b.albedo_black);
        assert_eq!(b.albedo((nx - 0.5) * s, -0.5 * s), b.albedo_white);
        assert_eq!(b.albedo((nx - 0.5) * s, (ny - 0.5) * s), b.albedo_white);
        // From the other black corner square, x along +x and y along -y give z = x X y = -z.
        let z = V3::x().cross(&(-V3::y()));
        assert!(z.z < 0.0);
        assert_eq!(b.albedo(-0.03, 0.0), b.albedo_margin);
        assert_eq!(b.albedo(0.3, 0.0), b.albedo_table);
    }
}
