//! A small CPU rasteriser for the report's still picture of the mesh (shown where WebGL is
//! not available, and as the viewer's first frame).
//!
//! Orthographic views around the bound centre, camera at azimuth `a`, elevation `e`: view
//! direction `v = -(cos e cos a, cos e sin a, sin e)` (world z up), screen axes
//! `r = normalize(v x z)`, `u = r x v`; a vertex `X` maps to `(r . (X - c), u . (X - c))`
//! scaled to the image, depth `v . (X - c)`. Triangles are filled with edge functions and a
//! z-buffer; the shade is Lambert with a light from above the viewer,
//! `0.2 + 0.8 max(0, n . l)` with `n` the face normal turned toward the viewer.

use nalgebra::Vector3;

use crate::mesh::Mesh;

/// Renders `mesh` orthographically from azimuth/elevation (degrees) around `center`, fitting
/// a sphere of `radius`. Returns RGB bytes of `size` x `size`.
pub fn render_mesh(
    mesh: &Mesh,
    center: [f64; 3],
    radius: f64,
    az_deg: f64,
    el_deg: f64,
    size: usize,
) -> Vec<u8> {
    let (a, e) = (az_deg.to_radians(), el_deg.to_radians());
    let v = -Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin());
    let r = v.cross(&Vector3::z()).normalize();
    let u = r.cross(&v);
    let c = Vector3::from(center);
    let light = (-v + 0.6 * u + 0.3 * r).normalize();
    let scale = size as f64 / (2.2 * radius.max(1e-9));
    let half = size as f64 / 2.0;
    let proj: Vec<[f64; 3]> = mesh
        .positions
        .iter()
        .map(|p| {
            let d = Vector3::from(*p) - c;
            [half + scale * r.dot(&d), half - scale * u.dot(&d), v.dot(&d)]
        })
        .collect();
    let mut z = vec![f64::INFINITY; size * size];
    let mut rgb: Vec<u8> = (0..size * size)
        .flat_map(|i| {
            let g = 235 - (20 * (i / size) / size) as u8;
            [g, g, g.saturating_add(8)]
        })
        .collect();
    for t in &mesh.triangles {
        let [p0, p1, p2] = t.map(|i| proj.get(i as usize).copied());
        let (Some(p0), Some(p1), Some(p2)) = (p0, p1, p2) else { continue };
        let [w0, w1, w2] = t.map(|i| Vector3::from(mesh.positions[i as usize]));
        let mut n = (w1 - w0).cross(&(w2 - w0));
        if n.norm() < 1e-300 {
            continue;
        }
        n = n.normalize();
        if n.dot(&v) > 0.0 {
            n = -n;
        }
        let shade = 0.2 + 0.8 * n.dot(&light).max(0.0);
        let col =
            [200.0 * shade, 170.0 * shade, 120.0 * shade].map(|c: f64| c.round().clamp(0.0, 255.0) as u8);
        let area = (p1[0] - p0[0]) * (p2[1] - p0[1]) - (p1[1] - p0[1]) * (p2[0] - p0[0]);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = p0[0].min(p1[0]).min(p2[0]).floor().max(0.0) as usize;
        let x1 = (p0[0].max(p1[0]).max(p2[0]).ceil() as usize).min(size - 1);
        let y0 = p0[1].min(p1[1]).min(p2[1]).floor().max(0.0) as usize;
        let y1 = (p0[1].max(p1[1]).max(p2[1]).ceil() as usize).min(size - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let e0 = ((p2[0] - p1[0]) * (py - p1[1]) - (p2[1] - p1[1]) * (px - p1[0])) / area;
                let e1 = ((p0[0] - p2[0]) * (py - p2[1]) - (p0[1] - p2[1]) * (px - p2[0])) / area;
                let e2 = 1.0 - e0 - e1;
                if e0 < 0.0 || e1 < 0.0 || e2 < 0.0 {
                    continue;
                }
                let depth = e0 * p0[2] + e1 * p1[2] + e2 * p2[2];
                let i = y * size + x;
                if depth < z[i] {
                    z[i] = depth;
                    rgb[3 * i..3 * i + 3].copy_from_slice(&col);
                }
            }
        }
    }
    rgb
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rasteriser_fills_a_square_facing_the_viewer() {
        // Two triangles covering x, y in [-1, 1] at z = 0, seen from straight above.
        let mesh = Mesh {
            positions: vec![[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]],
            normals: vec![],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        };
        // Elevation 89 deg, not 90: straight down the screen axis r = v x z is undefined.
        let rgb = render_mesh(&mesh, [0.0; 3], 1.0, 0.0, 89.0, 110);
        // Square of side 2 at scale 110 / 2.2 = 50 px per unit: 100 x 100 px of 110 x 110.
        // The background is grey (r = g); the mesh colour has r > g.
        let lit = (0..110 * 110).filter(|&i| rgb[3 * i] != rgb[3 * i + 1]).count();
        assert!((lit as i64 - 10_000).abs() < 450, "{lit} pixels filled");
    }
}
