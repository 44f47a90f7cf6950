//! Marching cubes on analytic SDFs: topology, accuracy, orientation, clip, sparsity.

use std::collections::HashMap;

use umbra::export::marching::{extract, filter_components, volume, Clip, Components, Field};
use umbra::mesh::Mesh;
use umbra::recon::grid::SdfGrid;

const PI: f64 = std::f64::consts::PI;

/// Euler characteristic V - E + F; panics on a degenerate face, an edge not shared by
/// exactly two faces, or two faces that disagree on orientation.
fn check_closed_manifold(m: &Mesh) -> i64 {
    let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
    for t in &m.triangles {
        assert!(t[0] != t[1] && t[1] != t[2] && t[0] != t[2], "degenerate indices {t:?}");
        let n = tri_normal(m, t);
        assert!(n.iter().map(|x| x * x).sum::<f64>() > 0.0, "zero-area triangle {t:?}");
        for k in 0..3 {
            *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
        }
    }
    // Each directed edge once and its reverse present: every undirected edge has exactly
    // two faces, wound oppositely (consistent orientation).
    for (&(a, b), &n) in &directed {
        assert_eq!(n, 1, "directed edge {a}->{b} used {n} times (non-manifold or flipped)");
        assert!(directed.contains_key(&(b, a)), "boundary edge {a}->{b}: not watertight");
    }
    // Vertex manifoldness: the faces around each vertex form one fan.
    let mut around: HashMap<u32, Vec<(u32, u32)>> = HashMap::new();
    for t in &m.triangles {
        for k in 0..3 {
            around.entry(t[k]).or_default().push((t[(k + 1) % 3], t[(k + 2) % 3]));
        }
    }
    for (v, fan) in &around {
        let next: HashMap<u32, u32> = fan.iter().copied().collect();
        let (start, mut cur, mut steps) = (fan[0].0, fan[0].1, 1);
        while cur != start {
            cur = next[&cur];
            steps += 1;
            assert!(steps <= fan.len(), "vertex {v}: fan does not close");
        }
        assert_eq!(steps, fan.len(), "vertex {v}: {} faces in more than one fan", fan.len());
    }
    assert_eq!(around.len(), m.positions.len(), "unreferenced vertices");
    m.positions.len() as i64 - directed.len() as i64 / 2 + m.triangles.len() as i64
}

fn tri_normal(m: &Mesh, t: &[u32; 3]) -> [f64; 3] {
    let [a, b, c] = t.map(|i| m.positions[i as usize]);
    let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let ac = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    [ab[1] * ac[2] - ab[2] * ac[1], ab[2] * ac[0] - ab[0] * ac[2], ab[0] * ac[1] - ab[1] * ac[0]]
}

/// Vertex normals agree with the adjacent faces (outward winding, normals toward f > 0).
fn check_normals(m: &Mesh) {
    assert_eq!(m.normals.len(), m.positions.len());
    let mut bad = 0;
    for t in &m.triangles {
        let n = tri_normal(m, t);
        for &v in t {
            let vn = m.normals[v as usize];
            let l = (vn[0] * vn[0] + vn[1] * vn[1] + vn[2] * vn[2]).sqrt();
            assert!((l - 1.0).abs() < 1e-9, "normal not unit: {l}");
            if vn[0] * n[0] + vn[1] * n[1] + vn[2] * n[2] < 0.0 {
                bad += 1;
            }
        }
    }
    // Marching-cubes slivers across a sharp edge can lean past 90 degrees from the gradient
    // at a vertex; on smooth surfaces none do (measured: 0 for the sphere and torus).
    assert!(bad * 1000 <= m.triangles.len() * 3, "{bad} vertex normals against their faces");
}

fn sphere(p: [f64; 3], c: [f64; 3], r: f64) -> f64 {
    ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt() - r
}

fn torus(p: [f64; 3], big: f64, small: f64) -> f64 {
    let q = (p[0] * p[0] + p[1] * p[1]).sqrt() - big;
    (q * q + p[2] * p[2]).sqrt() - small
}

fn plate(p: [f64; 3], half: [f64; 3]) -> f64 {
    let q = [0, 1, 2].map(|a| p[a].abs() - half[a]);
    let outside = q.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt();
    outside + q[0].max(q[1]).max(q[2]).min(0.0)
}

/// A grid over [-1, 1]^3 with `n` samples per axis, band 4 voxels.
fn grid_for(n: usize, f: impl Fn([f64; 3]) -> f64 + Sync) -> SdfGrid {
    let voxel = 2.0 / (n - 1) as f64;
    SdfGrid::from_fn([-1.0; 3], voxel, [n; 3], (4.0 * voxel) as f32, "board", |p| f(p) as f32)
}

/// Extracts, checks topology and normals; returns (mesh, chi, worst |sdf| at a vertex in
/// voxels, relative volume error).
fn run(g: &SdfGrid, clip: Clip, sdf: &dyn Fn([f64; 3]) -> f64, exact_volume: f64) -> (Mesh, i64, f64, f64) {
    let (m, _) = extract(&Field::new(g, clip));
    let chi = check_closed_manifold(&m);
    check_normals(&m);
    let worst = m.positions.iter().map(|&p| sdf(p).abs()).fold(0.0, f64::max) / g.voxel;
    let err = volume(&m) / exact_volume - 1.0;
    (m, chi, worst, err)
}

#[test]
fn sphere_at_several_resolutions() {
    let (c, r) = ([0.05, -0.03, 0.02], 0.61);
    let sdf = |p| sphere(p, c, r);
    let exact = 4.0 / 3.0 * PI * r.powi(3);
    for n in [16, 24, 40, 64, 97] {
        let g = grid_for(n, sdf);
        let (m, chi, worst, err) = run(&g, Clip::None, &sdf, exact);
        eprintln!(
            "sphere n {n}: V {} F {} chi {chi} worst {worst:.3} vox vol {:+.3} %",
            m.positions.len(),
            m.triangles.len(),
            100.0 * err
        );
        assert_eq!(chi, 2);
        assert!(worst < 0.5, "vertex {worst} voxels off the surface");
        // Measured -2.85 % at n = 16 (r = 4.6 voxels), -1.22 % at 24, -0.43 % at 40: the
        // chord error falls as (voxel / r)^2; 1 % holds from r = 7 voxels on.
        if n >= 40 {
            assert!(err.abs() < 0.01, "volume error {err}");
        }
    }
}

#[test]
fn torus_at_several_resolutions() {
    let sdf = |p| torus(p, 0.55, 0.22);
    let exact = 2.0 * PI * PI * 0.55 * 0.22f64.powi(2);
    for n in [24, 48, 80] {
        let g = grid_for(n, sdf);
        let (m, chi, worst, err) = run(&g, Clip::None, &sdf, exact);
        eprintln!(
            "torus n {n}: V {} F {} chi {chi} worst {worst:.3} vox vol {:+.3} %",
            m.positions.len(),
            m.triangles.len(),
            100.0 * err
        );
        assert_eq!(chi, 0, "torus genus 1");
        assert!(worst < 0.5);
        if n >= 48 {
            assert!(err.abs() < 0.01, "volume error {err}");
        }
    }
}

#[test]
fn two_touching_spheres() {
    let r = 0.4;
    let sdf = |p| sphere(p, [-r, 0.01, 0.0], r).min(sphere(p, [r, 0.01, 0.0], r));
    let exact = 2.0 * 4.0 / 3.0 * PI * r.powi(3);
    for n in [32, 57, 80] {
        let g = grid_for(n, sdf);
        let (m, chi, worst, err) = run(&g, Clip::None, &sdf, exact);
        let (_, cs) = filter_components(&m, Components::AtLeast(0));
        eprintln!(
            "touching n {n}: comps {} chi {chi} worst {worst:.3} vox vol {:+.3} %",
            cs.found,
            100.0 * err
        );
        // Two genus-0 surfaces, or one where the grid joins them at the contact point.
        assert!(cs.found == 1 || cs.found == 2);
        assert_eq!(chi, 2 * cs.found as i64);
        assert!(worst < 0.5);
        if n >= 57 {
            assert!(err.abs() < 0.01, "volume error {err}");
        }
    }
}

#[test]
fn thin_plate_sharp_edges() {
    for n in [40, 64, 100] {
        let voxel = 2.0 / (n - 1) as f64;
        // 2.5 voxels thick, so the two faces are only a few samples apart.
        let half = [0.7, 0.5, 1.25 * voxel];
        let sdf = |p| plate(p, half);
        let exact = 8.0 * half[0] * half[1] * half[2];
        let g = grid_for(n, sdf);
        let (m, chi, worst, err) = run(&g, Clip::None, &sdf, exact);
        eprintln!(
            "plate n {n}: F {} chi {chi} worst {worst:.3} vox vol {:+.3} %",
            m.triangles.len(),
            100.0 * err
        );
        assert_eq!(chi, 2);
        assert!(worst < 0.5);
        // Sampling cuts each sharp rim edge by about 0.26 voxel^2 of cross-section, against
        // 2.5 voxels of thickness: the relative loss is proportional to the voxel (measured
        // -3.59 % at n = 40, -2.2 % at 64, -1.4 % at 100). The 1 % check is on the rounded
        // plate below.
        assert!(err.abs() < 0.04, "volume error {err}");
    }
}

#[test]
fn thin_plate_rounded_edges() {
    // A plate of thickness 2 rr with fully rounded rims: thin, but smooth. Volume by
    // Steiner: rectangle area * 2 rr + perimeter * pi rr^2 / 2 + 4/3 pi rr^3.
    let rr = 0.05;
    let core = [0.65, 0.45, 0.0];
    let sdf = |p| plate(p, core) - rr;
    let exact = 4.0 * core[0] * core[1] * 2.0 * rr
        + 0.5 * PI * rr * rr * 4.0 * (core[0] + core[1])
        + 4.0 / 3.0 * PI * rr.powi(3);
    for n in [40, 64, 100, 128] {
        let g = grid_for(n, sdf);
        let (m, chi, worst, err) = run(&g, Clip::None, &sdf, exact);
        eprintln!(
            "rounded plate n {n} ({:.1} voxels thick): F {} chi {chi} worst {worst:.3} vox vol {:+.3} %",
            2.0 * rr / g.voxel,
            m.triangles.len(),
            100.0 * err
        );
        assert_eq!(chi, 2);
        assert!(worst < 0.5);
        // Measured -3.07 % at n = 40 (rim radius 1 voxel), -1.22 % at 64: the rim's chord
        // error goes as (voxel / rr)^2, under 1 % from 2.5 voxels of rim radius on.
        if n >= 100 {
            assert!(err.abs() < 0.01, "volume error {err}");
        }
    }
}

#[test]
fn board_clip_closes_the_base_flat() {
    // A sphere whose centre sits 0.2 above the board: the mesh is the sphere above z = 0 with
    // a flat disc of radius sqrt(r^2 - 0.2^2) at z = 0.
    let (r, zc) = (0.5, 0.2);
    let sdf = |p: [f64; 3]| sphere(p, [0.0, 0.0, zc], r);
    let clipped = |p: [f64; 3]| sdf(p).max(-p[2]);
    let h = r + zc;
    let exact = 4.0 / 3.0 * PI * r.powi(3) - PI * (r - zc).powi(2) * (3.0 * r - (r - zc)) / 3.0;
    assert!(exact > 0.0 && h > 0.0);
    for n in [33, 48, 64] {
        let g = grid_for(n, sdf);
        let (m, chi, worst, err) = run(&g, Clip::BoardZ, &clipped, exact);
        eprintln!("clip n {n}: chi {chi} worst {worst:.3} vox vol {:+.3} %", 100.0 * err);
        assert_eq!(chi, 2);
        assert!(worst < 0.5);
        // Measured -1.28 % at n = 33 (r = 8 voxels), as for the unclipped sphere.
        if n >= 48 {
            assert!(err.abs() < 0.01, "volume error {err}");
        }
        let zmin = m.positions.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
        assert_eq!(zmin, 0.0, "the cap lies exactly in z = 0");
        let cap: Vec<&[f64; 3]> =
            m.normals.iter().zip(&m.positions).filter(|(_, p)| p[2] == 0.0).map(|(n, _)| n).collect();
        assert!(cap.len() > 10);
        // Cap vertices inside the rim have the plane's normal.
        let down = cap.iter().filter(|n| n[2] < -0.999).count();
        assert!(down * 2 > cap.len(), "{down} of {} cap normals point down", cap.len());
    }
}

#[test]
fn object_touching_the_grid_box_is_still_closed() {
    // A sphere larger than the box: the padding layer closes it along the box faces.
    let sdf = |p| sphere(p, [0.0; 3], 1.2);
    let g = grid_for(24, sdf);
    let (m, _) = extract(&Field::new(&g, Clip::None));
    assert_eq!(check_closed_manifold(&m), 2);
    assert!(volume(&m) > 0.0);
}

#[test]
fn sparse_and_dense_grids_give_the_same_mesh() {
    let sdf = |p| torus(p, 0.5, 0.2) as f32;
    let n = 96;
    let voxel = 2.0 / (n - 1) as f64;
    let sparse = SdfGrid::from_fn([-1.0; 3], voxel, [n; 3], (4.0 * voxel) as f32, "board", sdf);
    let dense = SdfGrid::from_fn([-1.0; 3], voxel, [n; 3], 100.0, "board", sdf);
    assert!(sparse.stored_blocks() < dense.stored_blocks());
    assert_eq!(dense.stored_blocks(), dense.block_table.len());
    let (a, sa) = extract(&Field::new(&sparse, Clip::None));
    let (b, sb) = extract(&Field::new(&dense, Clip::None));
    assert!(sa.active_blocks < sb.active_blocks);
    assert_eq!(a.triangles, b.triangles);
    assert_eq!(a.positions, b.positions);
}

#[test]
fn largest_component_and_size_filter() {
    // A big sphere and a small one apart.
    let sdf = |p| sphere(p, [-0.4, 0.0, 0.0], 0.45).min(sphere(p, [0.6, 0.0, 0.0], 0.2));
    let g = grid_for(48, sdf);
    let (m, _) = extract(&Field::new(&g, Clip::None));
    let (big, cs) = filter_components(&m, Components::Largest);
    assert_eq!((cs.found, cs.kept), (2, 1));
    assert_eq!(check_closed_manifold(&big), 2);
    assert!(big.positions.iter().all(|p| p[0] < 0.1));
    let (all, cs) = filter_components(&m, Components::AtLeast(0));
    assert_eq!((cs.found, cs.kept), (2, 2));
    assert_eq!(all.triangles.len(), m.triangles.len());
    let small_tris = m.triangles.len() - big.triangles.len();
    let (only_big, cs) = filter_components(&m, Components::AtLeast(small_tris + 1));
    assert_eq!(cs.kept, 1);
    assert_eq!(only_big.triangles.len(), big.triangles.len());
    // Area ratio (0.2 / 0.45)^2 = 0.2: the small sphere holds about a fifth of the big one's
    // triangles, so a 10 % share keeps it and a 30 % share drops it.
    let share = small_tris as f64 / big.triangles.len() as f64;
    assert!((0.15..0.25).contains(&share), "triangle share {share}");
    assert_eq!(filter_components(&m, Components::Significant(0.1)).1.kept, 2);
    assert_eq!(filter_components(&m, Components::Significant(0.3)).1.kept, 1);
}

#[test]
fn empty_field_gives_empty_mesh() {
    let g = grid_for(16, |p| sphere(p, [5.0; 3], 0.1));
    let (m, s) = extract(&Field::new(&g, Clip::None));
    assert!(m.triangles.is_empty() && m.positions.is_empty());
    assert_eq!(s.active_blocks, 0);
}
