//! Scenes of the DeepShadow-geometry validation set: what a camera one unit above the scene,
//! looking straight down, sees in DeepShadow's own scenes (panels in relief, terrain, several
//! objects, thin stems and petals, smooth blobs), built so that the reconstruction's defaults
//! can be chosen on a set with variety rather than on the two scenes that are public.
//!
//! Units and frame: DeepShadow's units, in the synthetic rig's board frame (z up, the floor is
//! the plane z = 0, see [`super::deepshadow`] for the camera). The view covers about
//! `[-2.9, 2.9]^2` at the floor. Panels ([`ValScene::floorless`]) extend past the view on every
//! side so that the floor is never seen.
//!
//! Every scene is a pure function of its kind and the seed.

use std::f64::consts::PI;

use nalgebra::{Rotation3, Unit, Vector3};

use super::render::Rng;
use super::scenes::{icosphere, knot_tube, pin_mesh, tube};
use crate::mesh::Mesh;

type V3 = Vector3<f64>;

/// One kind of validation scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ValScene {
    /// A panel in high relief filling the view: plateaus and bumps, no floor visible.
    Relief,
    /// Fractal terrain filling the view.
    Terrain,
    /// A sine surface filling the view (DeepShadow's `sine_surface` kind).
    Sine,
    /// Four separate objects on the floor: spheres, a box, a cylinder.
    Objects,
    /// Thin tall stems with a ball or disc on top.
    Stems,
    /// One smooth blob on the floor.
    Blob,
    /// Two loaves (flattened, lumpy ellipsoids) side by side.
    Loaves,
    /// A flower of thin tilted petals around a centre ball, in three rings.
    Petals,
    /// Standing rings half sunk into the floor (arches) beside a post.
    Arches,
    /// Figures: a torus knot, a blob and a box close together, shadowing each other.
    Figures,
}

impl ValScene {
    /// True when the scene fills the view, so no floor is seen.
    pub fn floorless(self) -> bool {
        matches!(self, ValScene::Relief | ValScene::Terrain | ValScene::Sine)
    }

    /// The scene's triangles (board frame, DeepShadow units).
    pub fn mesh(self, seed: u64) -> Mesh {
        let mut rng = Rng::new(seed, 0x7a15, self as u64);
        match self {
            ValScene::Relief => relief(&mut rng),
            ValScene::Terrain => terrain(&mut rng),
            ValScene::Sine => sine(&mut rng),
            ValScene::Objects => objects(&mut rng),
            ValScene::Stems => stems(&mut rng),
            ValScene::Blob => blob_on_floor(&mut rng, [0.0, 0.0], 1.5, 1.0),
            ValScene::Loaves => loaves(&mut rng),
            ValScene::Petals => petals(&mut rng),
            ValScene::Arches => arches(&mut rng),
            ValScene::Figures => figures(&mut rng),
        }
    }
}

/// Half-width of the height-field panels: past the view's half-width at the floor (2.9) and
/// past what raised parts near the border show.
const PANEL_HALF: f64 = 4.0;
/// Grid cells per side of the height-field panels (a cell is 0.03 units, a quarter of a
/// pixel's footprint on the floor at 128 px).
const PANEL_CELLS: usize = 260;

/// A height field `z = f(x, y)` over `[-half, half]^2` on an `n x n` grid, wound
/// counter-clockwise seen from above (normals up), over a second copy [`CRACK_SEAL`] lower
/// and half a cell across: a ray that slips through a shared edge of the first (the
/// renderer's triangle test is not watertight; 1 to 10 pixels per 128 x 128 image did) meets
/// the second instead of the floor.
fn heightfield(n: usize, half: f64, f: impl Fn(f64, f64) -> f64) -> Mesh {
    let step = 2.0 * half / n as f64;
    let mut m = heightfield_layer(n, half, 0.0, &f);
    m.append(&heightfield_layer(n, half, 0.5 * step, &|x, y| f(x, y) - CRACK_SEAL));
    m
}

/// How far below the visible height field its sealing copy lies, DeepShadow units (a
/// thousandth of a pixel's footprint would do; this is 1/30).
const CRACK_SEAL: f64 = 1e-3;

fn heightfield_layer(n: usize, half: f64, shift: f64, f: &impl Fn(f64, f64) -> f64) -> Mesh {
    let step = 2.0 * half / n as f64;
    let mut positions = Vec::with_capacity((n + 1) * (n + 1));
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (-half + shift + i as f64 * step, -half + shift + j as f64 * step);
            positions.push([x, y, f(x, y)]);
        }
    }
    let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
    let mut triangles = Vec::with_capacity(2 * n * n);
    for j in 0..n {
        for i in 0..n {
            triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    Mesh { positions, normals: vec![], triangles }
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn range(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.uniform()
}

/// Plateaus (rounded rectangles with steep sides) and round bumps on a base plate.
fn relief(rng: &mut Rng) -> Mesh {
    struct Plateau {
        c: [f64; 2],
        half: [f64; 2],
        yaw: f64,
        height: f64,
    }
    let plateaus: Vec<Plateau> = (0..7)
        .map(|_| Plateau {
            c: [range(rng, -2.2, 2.2), range(rng, -2.2, 2.2)],
            half: [range(rng, 0.3, 0.9), range(rng, 0.2, 0.7)],
            yaw: range(rng, 0.0, PI),
            height: range(rng, 0.3, 0.9),
        })
        .collect();
    let bumps: Vec<([f64; 2], f64, f64)> = (0..6)
        .map(|_| {
            ([range(rng, -2.5, 2.5), range(rng, -2.5, 2.5)], range(rng, 0.25, 0.6), range(rng, 0.2, 0.6))
        })
        .collect();
    heightfield(PANEL_CELLS, PANEL_HALF, |x, y| {
        let mut z: f64 = 0.1;
        for p in &plateaus {
            let (s, c) = p.yaw.sin_cos();
            let (dx, dy) = (x - p.c[0], y - p.c[1]);
            let (u, v) = ((c * dx + s * dy).abs(), (-s * dx + c * dy).abs());
            // Steep sides: the top is reached 0.08 units inside the outline.
            let inside = smoothstep(0.0, 0.08, p.half[0] - u) * smoothstep(0.0, 0.08, p.half[1] - v);
            z = z.max(0.1 + p.height * inside);
        }
        for (c, r, h) in &bumps {
            let d2 = ((x - c[0]).powi(2) + (y - c[1]).powi(2)) / (r * r);
            if d2 < 1.0 {
                z = z.max(0.1 + h * (1.0 - d2).sqrt());
            }
        }
        z
    })
}

/// Octaves of randomly turned sine ridges, amplitude halving per octave.
fn terrain(rng: &mut Rng) -> Mesh {
    let waves: Vec<(f64, f64, f64, f64)> = (0..5)
        .flat_map(|o| {
            let k = 0.9 * 2f64.powi(o);
            let amp = 0.45 / 2f64.powi(o);
            (0..3)
                .map(|_| (k, range(rng, 0.0, PI), range(rng, 0.0, 2.0 * PI), amp / 3f64.sqrt()))
                .collect::<Vec<_>>()
        })
        .collect();
    heightfield(PANEL_CELLS, PANEL_HALF, |x, y| {
        let s: f64 =
            waves.iter().map(|(k, dir, ph, a)| a * (k * (x * dir.cos() + y * dir.sin()) + ph).sin()).sum();
        0.8 + s
    })
}

fn sine(rng: &mut Rng) -> Mesh {
    let (kx, ky) = (range(rng, 1.6, 2.4), range(rng, 1.6, 2.4));
    let amp = range(rng, 0.3, 0.45);
    heightfield(PANEL_CELLS, PANEL_HALF, |x, y| 0.6 + amp * (kx * x).sin() * (ky * y).cos())
}

/// An icosphere scaled by `r` (per axis), turned by `rot` and moved to `c`.
fn ellipsoid(r: [f64; 3], rot: &Rotation3<f64>, c: V3) -> Mesh {
    let mut m = icosphere(3);
    for p in &mut m.positions {
        let q = rot * V3::new(p[0] * r[0], p[1] * r[1], p[2] * r[2]) + c;
        *p = [q.x, q.y, q.z];
    }
    m
}

fn box_at(c: [f64; 2], half: [f64; 3], yaw: f64) -> Mesh {
    let rot = Rotation3::from_axis_angle(&V3::z_axis(), yaw);
    let mut m = Mesh::default();
    let corners: Vec<V3> = (0..8)
        .map(|i| {
            let s = |b: usize| if i & b == 0 { -1.0 } else { 1.0 };
            rot * V3::new(s(1) * half[0], s(2) * half[1], (s(4) + 1.0) * half[2]) + V3::new(c[0], c[1], 0.0)
        })
        .collect();
    m.positions = corners.iter().map(|p| [p.x, p.y, p.z]).collect();
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    m.triangles = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    m
}

fn objects(rng: &mut Rng) -> Mesh {
    let mut m = Mesh::default();
    let r = range(rng, 0.5, 0.7);
    m.append(&ellipsoid([r; 3], &Rotation3::identity(), V3::new(-1.1, -0.9, r)));
    m.append(&box_at([1.0, -1.0], [0.45, 0.3, range(rng, 0.3, 0.5)], range(rng, 0.0, PI)));
    m.append(&pin_mesh([0.9, 1.1], range(rng, 0.8, 1.2), 0.35));
    let r2 = range(rng, 0.3, 0.4);
    m.append(&ellipsoid([r2; 3], &Rotation3::identity(), V3::new(-1.0, 1.2, r2)));
    m
}

fn stems(rng: &mut Rng) -> Mesh {
    let mut m = Mesh::default();
    for k in 0..6 {
        let a = 2.0 * PI * k as f64 / 6.0 + range(rng, -0.3, 0.3);
        let rad = range(rng, 0.6, 1.8);
        let at = [rad * a.cos(), rad * a.sin()];
        let h = range(rng, 1.0, 2.4);
        m.append(&pin_mesh(at, h, range(rng, 0.05, 0.1)));
        if k % 2 == 0 {
            let r = range(rng, 0.2, 0.3);
            m.append(&ellipsoid([r; 3], &Rotation3::identity(), V3::new(at[0], at[1], h + 0.8 * r)));
        } else {
            let tilt = Rotation3::from_axis_angle(&V3::x_axis(), range(rng, 0.2, 0.7));
            m.append(&ellipsoid([0.35, 0.35, 0.03], &tilt, V3::new(at[0], at[1], h)));
        }
    }
    m
}

/// An icosphere of radius `r` with low-frequency lumps, flattened to `flat` in z, resting on
/// the floor (slightly sunk, so no gap under it) at `at`.
fn blob_on_floor(rng: &mut Rng, at: [f64; 2], r: f64, flat: f64) -> Mesh {
    let lumps: Vec<(V3, f64)> = (0..5)
        .map(|_| {
            let d = V3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()).normalize();
            (d, range(rng, 0.08, 0.2))
        })
        .collect();
    let mut m = icosphere(4);
    for p in &mut m.positions {
        let d = V3::from(*p);
        let s: f64 = lumps.iter().map(|(c, a)| a * (-(1.0 - d.dot(c)) * 4.0).exp()).sum();
        let q = d * r * (1.0 + s);
        *p = [q.x, q.y, q.z * flat];
    }
    let zmin = m.positions.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
    for p in &mut m.positions {
        *p = [p[0] + at[0], p[1] + at[1], p[2] - zmin - 0.02 * r];
    }
    m
}

fn loaves(rng: &mut Rng) -> Mesh {
    let mut m = Mesh::default();
    for (at, yaw) in [([-0.9, 0.2], 0.4f64), ([1.0, -0.3], -0.3)] {
        let mut b = blob_on_floor(rng, [0.0, 0.0], 1.0, 0.55);
        let rot = Rotation3::from_axis_angle(&V3::z_axis(), yaw);
        for p in &mut b.positions {
            let q = rot * V3::new(p[0] * 1.2, p[1] * 0.7, p[2]);
            *p = [q.x + at[0], q.y + at[1], q.z];
        }
        m.append(&b);
    }
    m
}

fn petals(rng: &mut Rng) -> Mesh {
    let mut m = Mesh::default();
    m.append(&ellipsoid([0.35; 3], &Rotation3::identity(), V3::new(0.0, 0.0, 1.1)));
    m.append(&pin_mesh([0.0, 0.0], 1.0, 0.08));
    for (ring, (count, len, tilt_deg, z)) in
        [(5, 0.5, 30.0, 1.15), (7, 0.75, 45.0, 1.05), (9, 1.0, 60.0, 0.95)].into_iter().enumerate()
    {
        let phase = range(rng, 0.0, 2.0 * PI) + ring as f64;
        for k in 0..count {
            let a = phase + 2.0 * PI * k as f64 / count as f64;
            // A thin petal pointing outward along `a`, its outer end tilted down by `tilt`.
            let tilt =
                Rotation3::from_axis_angle(&V3::y_axis(), (tilt_deg + range(rng, -8.0, 8.0)).to_radians());
            let yaw = Rotation3::from_axis_angle(&V3::z_axis(), a);
            let rot = yaw * tilt;
            let c = V3::new(0.0, 0.0, z) + rot * V3::new(0.5 * len, 0.0, 0.0);
            m.append(&ellipsoid([0.5 * len, 0.3 * len, 0.03], &rot, c));
        }
    }
    m
}

fn arches(rng: &mut Rng) -> Mesh {
    let mut m = Mesh::default();
    for (at, yaw, big_r) in [([-0.9, -0.6], 0.3f64, 0.9), ([0.9, 0.7], 1.6, 0.7)] {
        let r_tube = range(rng, 0.12, 0.2);
        let axis = Unit::new_normalize(V3::new(yaw.cos(), yaw.sin(), 0.0));
        let ring = tube(120, 16, r_tube, |s| {
            let t = 2.0 * PI * s;
            // A vertical circle through the axis perpendicular to `axis`, centre below the
            // floor so a bit more than half stands above it.
            let side = V3::new(-axis.y, axis.x, 0.0);
            let c = V3::new(at[0], at[1], -0.25 * big_r) + (side * t.cos() + V3::z() * t.sin()) * big_r;
            let tng = -side * t.sin() + V3::z() * t.cos();
            (c, tng, *axis)
        });
        m.append(&ring);
    }
    m.append(&pin_mesh([0.2, -1.6], 1.3, 0.25));
    m
}

fn figures(rng: &mut Rng) -> Mesh {
    let mut m = Mesh::default();
    let mut knot = knot_tube(0.7, 0.3, 0.18, 240, 14);
    let rot = Rotation3::from_axis_angle(&V3::x_axis(), range(rng, 0.6, 1.1));
    let pts: Vec<V3> = knot.positions.iter().map(|p| rot * V3::from(*p)).collect();
    let zmin = pts.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
    knot.positions = pts.iter().map(|p| [p.x - 0.7, p.y + 0.3, p.z - zmin]).collect();
    m.append(&knot);
    m.append(&blob_on_floor(rng, [0.9, 0.6], 0.6, 1.2));
    m.append(&box_at([0.6, -1.1], [0.35, 0.35, 0.6], range(rng, 0.0, PI)));
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;

    #[test]
    fn scenes_are_deterministic_and_in_view() {
        for s in ValScene::value_variants() {
            let (a, b) = (s.mesh(3), s.mesh(3));
            assert_eq!(a.positions, b.positions, "{s:?}");
            assert!(!a.triangles.is_empty(), "{s:?}");
            let (lo, hi) = a.bounds().unwrap();
            // The arches' rings go below the floor (hidden by it) by up to 1.25 radii + tube.
            assert!(lo[2] > -1.5 && hi[2] < 3.5, "{s:?}: z {} .. {}", lo[2], hi[2]);
            if s.floorless() {
                // The panel covers the view's footprint on the floor (half-width 2.9).
                assert!(lo[0] < -3.0 && hi[0] > 3.0 && lo[1] < -3.0 && hi[1] > 3.0, "{s:?}");
                assert!(lo[2] > 0.0, "{s:?}: the panel stays above the floor");
            } else {
                assert!(lo[0] > -2.9 && hi[0] < 2.9 && lo[1] > -2.9 && hi[1] < 2.9, "{s:?}: {lo:?} {hi:?}");
            }
        }
        assert_ne!(ValScene::Relief.mesh(1).positions, ValScene::Relief.mesh(2).positions);
    }
}
