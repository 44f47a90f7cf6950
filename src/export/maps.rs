//! Depth and normal maps of the fixed view, rendered from the (clipped) SDF.
//!
//! For pixel `(u, v)` (pixel centres at integers, see `docs/conventions.md`) the camera-frame
//! ray `d_cam = pixel_ray(u, v)` (lens distortion inverted) becomes the world ray
//! `o + t d_w` with `o` the camera centre and `d_w = R^T d_cam` (`R` the rotation of
//! `cam_from_world`). The ray is clipped to the grid's box and marched: it jumps across
//! blocks where the field is `+truncation` throughout, and elsewhere steps by
//! `max(0.9 g, voxel / 2)` while `g > 0` (sphere tracing, floored so that a field whose
//! gradient is not exactly unit cannot stall it); the first sign change is refined by
//! bisection. At the hit `X_w`:
//!
//! ```text
//! depth_m  = (cam_from_world X_w).z                    (camera z-depth, metres)
//! n_cam    = R grad g(X_w) / |grad g(X_w)|, flipped if n_cam . d_cam > 0 (faces the camera)
//! ```
//!
//! `grad g` is a central difference whose step, a multiple of the fitted grid's voxel, depends
//! on what fitted the field's normals ([`normal_step_voxels`]).
//!
//! Pixels whose ray meets no object surface get depth 0 and normal (0, 0, 0). The ground is
//! not rendered: with the board clip the field is positive below z = 0.
//!
//! **Films on the ground.** With a ground clip, a hit less than [`FILM_HEIGHT_VOXELS`] above
//! the ground whose normal is within 60 degrees of the ground's ([`FILM_MIN_COS`]) is taken
//! for ground, and the ray goes on through it. Such a skin is lit and shadowed as the ground
//! under it would be, so no photo tells the two apart; the shadows leave them where the masks
//! are wrong near the object's base. The mesh keeps them.

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::marching::Field;
use crate::capture::image_io::{write_exr, write_png8};
use crate::recon::grid::{SdfGrid, ABSENT_OUTSIDE, BLOCK};
use crate::rig::Rig;

/// Sphere-tracing safety factor: a step of 0.9 g stays short of the surface while the
/// trilinear field overestimates the distance by less than 10 %.
const TRACE_FACTOR: f64 = 0.9;
/// Smallest step, in voxels.
const MIN_STEP_VOXELS: f64 = 0.5;
/// Bisection halvings: an interval of up to 3 voxels / 2^24 is under 2e-7 voxel, below the
/// f32 resolution of the depth.
const BISECTIONS: usize = 24;

/// Step of the normal's central difference, in voxels, for a field fitted to shadows alone.
/// Shadows fix where the surface is, not its slope, so a wider stencil smooths the facets the
/// trilinear grid leaves (measured at `smooth_gradient`).
pub const NORMAL_STEP_SHADOWS: f64 = 1.0;
/// The same where the shading term fitted the normals. That term fits the half-voxel central
/// difference (`recon::shading::NormalKind::Central`), so the wide stencil only blurs what it
/// fitted. Chosen on 23 scenes (the ground-plane set with rig-chair, and the DeepShadow-geometry
/// set with the two DeepShadow scenes; docs/recon.md, "Normals of the maps"): mean normal
/// MAE 8.73 / 9.15 deg at 1 voxel, 8.19 / 9.17 at 0.5, 8.06 / 9.10 at 0.6, 8.11 / 9.06 at 0.75.
pub const NORMAL_STEP_SHADING: f64 = 0.6;

/// Hits at most this many voxels (of the fitted grid) above the ground clip, facing up, are
/// taken for ground ([`FILM_MIN_COS`]). Chosen on the ground-plane set with rig-chair through
/// `umbra run` (nine captures, export only; docs/export.md, "Films on the ground"): false area
/// 3.83 % of the object's pixels with no rule, 2.62 / 1.95 / 1.87 % at 1 / 2 / 2 voxels with
/// a cosine of 0.8 / 0.6 / 0.5, missed pixels 1.78 -> 1.80 %; 3 voxels at 0.5 gives 1.77 %
/// and 1.82 %, but reaches about 5 mm up at the default grid.
pub const FILM_HEIGHT_VOXELS: f64 = 2.0;
/// Smallest cosine between a film's normal and the ground's (60 degrees): 0.4 and 0.3 remove
/// little more (false area 1.83 / 1.80 %) and take more of the objects' lower sides.
pub const FILM_MIN_COS: f64 = 0.5;

/// Height below which an up-facing hit is taken for ground, for a field fitted on a grid of
/// voxel `fitted_voxel_m` (before any resampling).
pub fn film_height_m(fitted_voxel_m: f64) -> f64 {
    FILM_HEIGHT_VOXELS * fitted_voxel_m
}

/// The normal's difference step for a field whose normals the shading term did (`true`) or
/// did not fit.
pub fn normal_step_voxels(shading: bool) -> f64 {
    if shading {
        NORMAL_STEP_SHADING
    } else {
        NORMAL_STEP_SHADOWS
    }
}

/// The rendered maps, row-major, `width * height` pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct Maps {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Camera z-depth, metres; 0 where no surface.
    pub depth_m: Vec<f32>,
    /// Unit normal, camera frame; zero where no surface.
    pub normal_cam: Vec<[f32; 3]>,
    /// How firmly the shadows held each pixel's surface, 0 to 1 (the reconstruction's
    /// `confidence.png`), written as `depth.exr`'s channel `confidence` when known.
    pub confidence: Option<Vec<f32>>,
}

/// Renders depth and normal maps of the rig's camera view of `field`, the normals by central
/// differences `normal_step_m` either side: a multiple of the voxel of the grid that was
/// fitted ([`normal_step_voxels`]), which is not that of `field` when it was resampled.
/// Up-facing hits within `film_height_m` of the ground clip are passed through
/// ([`film_height_m`]; 0 renders every hit).
pub fn render_maps(field: &Field, rig: &Rig, normal_step_m: f64, film_height_m: f64) -> Maps {
    let cam = &rig.camera;
    let (w, h) = (cam.width, cam.height);
    let origin_w = rig.camera_center_world().coords;
    let (lo, hi) = field.grid.extent();
    let skip = EmptySpace::new(field.grid);
    let pixels: Vec<(f32, [f32; 3])> = (0..(w as usize * h as usize))
        .into_par_iter()
        .map(|i| {
            let (u, v) = ((i % w as usize) as f64, (i / w as usize) as f64);
            let Some(d_cam) = cam.pixel_ray(u, v) else { return (0.0, [0.0; 3]) };
            let d_w = rig.cam_from_world.inverse_transform_vector(&d_cam);
            let film = |x_w: &Vector3<f64>| {
                film_height_m > 0.0
                    && above_ground(field, rig, x_w, &d_cam)
                        .is_some_and(|(h, up)| is_film(field, x_w, normal_step_m, h, up, film_height_m))
            };
            match trace(field, &skip, &origin_w, &d_w, lo, hi, film) {
                Some(x_w) => {
                    let x_cam = rig.cam_from_world * Point3::from(x_w);
                    let g_w = smooth_gradient(field, &x_w, normal_step_m);
                    let mut n_cam = rig.cam_from_world.rotation * g_w;
                    let len = n_cam.norm();
                    if len > 0.0 && len.is_finite() {
                        n_cam /= len;
                        if n_cam.dot(&d_cam) > 0.0 {
                            n_cam = -n_cam;
                        }
                    } else {
                        n_cam = -d_cam;
                    }
                    (x_cam.z as f32, [n_cam.x as f32, n_cam.y as f32, n_cam.z as f32])
                }
                None => (0.0, [0.0; 3]),
            }
        })
        .collect();
    Maps {
        width: w,
        height: h,
        depth_m: pixels.iter().map(|p| p.0).collect(),
        normal_cam: pixels.iter().map(|p| p.1).collect(),
        confidence: None,
    }
}

/// Height of `x_w` above the ground (metres) and the ground's unit normal there, world frame:
/// the clip plane's, or on a known surface that of the surface point on the same camera ray
/// (`d_cam`); `None` without a ground.
fn above_ground(
    field: &Field,
    rig: &Rig,
    x_w: &Vector3<f64>,
    d_cam: &Vector3<f64>,
) -> Option<(f64, Vector3<f64>)> {
    if let Some((h, n)) = field.height([x_w.x, x_w.y, x_w.z]) {
        return Some((h, Vector3::from(n)));
    }
    let (g_cam, n_cam) = rig.ground.surface()?.along_ray(d_cam)?;
    let x_cam = rig.cam_from_world * Point3::from(*x_w);
    Some(((x_cam.coords - g_cam).dot(&n_cam), rig.cam_from_world.inverse_transform_vector(&n_cam)))
}

/// Whether a hit `x_w` at height `h` over ground of normal `up` is a skin on the ground: at
/// most `max_height_m` above it, its normal within [`FILM_MIN_COS`] of the ground's.
fn is_film(
    field: &Field,
    x_w: &Vector3<f64>,
    normal_step_m: f64,
    h: f64,
    up: Vector3<f64>,
    max_height_m: f64,
) -> bool {
    if h > max_height_m {
        return false;
    }
    let g = smooth_gradient(field, x_w, normal_step_m);
    let len = g.norm();
    len > 0.0 && g.dot(&up) / len >= FILM_MIN_COS
}

/// The field's gradient by central differences `step_m` either side. The trilinear
/// gradient is constant per cell face and jumps between cells, which shows as voxel-sized
/// facets in the normal map; the difference is continuous and, where the field is smooth,
/// agrees with it to second order. Measured normal MAE on shadows-only fields, trilinear ->
/// one voxel: DeepShadow sine_surface 10.1 -> 7.4 deg, fixtures/chair 16.1 -> 15.3 deg (1.5
/// or 2 voxels smooth the sine further but cost the chair's thin legs: 17.7 / 20.9 deg).
fn smooth_gradient(field: &Field, x: &Vector3<f64>, step_m: f64) -> Vector3<f64> {
    let h = step_m;
    let mut g = Vector3::zeros();
    for a in 0..3 {
        let (mut p, mut q) = ([x.x, x.y, x.z], [x.x, x.y, x.z]);
        p[a] += h;
        q[a] -= h;
        g[a] = (field.eval(p) as f64 - field.eval(q) as f64) / (2.0 * h);
    }
    if g.iter().all(|v| v.is_finite()) && g.norm() > 0.0 {
        g
    } else {
        let (_, gr) = field.eval_grad([x.x, x.y, x.z]);
        Vector3::new(gr[0] as f64, gr[1] as f64, gr[2] as f64)
    }
}

/// Parameters where the ray enters and leaves the box, from the origin on; `None` when it
/// misses.
fn ray_box(o: &Vector3<f64>, d: &Vector3<f64>, lo: [f64; 3], hi: [f64; 3]) -> Option<(f64, f64)> {
    crate::geom::ray_box([o.x, o.y, o.z], [d.x, d.y, d.z], lo, hi)
        .map(|(t0, t1)| (t0.max(0.0), t1))
        .filter(|(t0, t1)| t0 <= t1)
}

/// Blocks where the field is `+truncation` throughout: the block and its seven neighbours
/// toward +x, +y, +z (which the interpolation stencils of its points reach) are absent and
/// outside. Rays jump across them.
struct EmptySpace {
    nb: [usize; 3],
    empty: Vec<bool>,
    origin: [f64; 3],
    block_m: f64,
}

impl EmptySpace {
    fn new(grid: &SdfGrid) -> Self {
        let nb = grid.blocks();
        let outside = |x: usize, y: usize, z: usize| {
            x >= nb[0]
                || y >= nb[1]
                || z >= nb[2]
                || grid.block_table[x + nb[0] * (y + nb[1] * z)] == ABSENT_OUTSIDE
        };
        let empty = (0..grid.block_table.len())
            .map(|b| {
                let (x, y, z) = (b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1]));
                (0..8).all(|c| outside(x + (c & 1), y + ((c >> 1) & 1), z + ((c >> 2) & 1)))
            })
            .collect();
        EmptySpace { nb, empty, origin: grid.origin, block_m: grid.voxel * BLOCK as f64 }
    }

    /// Where the ray leaves the empty block holding `p`; `None` when that block is not empty.
    fn exit(&self, p: &Vector3<f64>, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<f64> {
        let mut b = [0usize; 3];
        for a in 0..3 {
            let g = (p[a] - self.origin[a]) / self.block_m;
            if g.is_nan() || g < 0.0 {
                return None;
            }
            b[a] = (g as usize).min(self.nb[a] - 1);
        }
        if !self.empty[b[0] + self.nb[0] * (b[1] + self.nb[1] * b[2])] {
            return None;
        }
        let mut t_exit = f64::INFINITY;
        for a in 0..3 {
            if d[a].abs() > 1e-300 {
                let face = self.origin[a] + self.block_m * (b[a] + usize::from(d[a] > 0.0)) as f64;
                t_exit = t_exit.min((face - o[a]) / d[a]);
            }
        }
        Some(t_exit)
    }
}

/// First point where the ray enters `g < 0` inside the box, passing through the parts where
/// `pass(point)` holds.
fn trace(
    field: &Field,
    skip: &EmptySpace,
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    lo: [f64; 3],
    hi: [f64; 3],
    pass: impl Fn(&Vector3<f64>) -> bool,
) -> Option<Vector3<f64>> {
    let (t0, t1) = ray_box(o, d, lo, hi)?;
    let at = |t: f64| {
        let p = o + d * t;
        field.eval([p.x, p.y, p.z]) as f64
    };
    let voxel = field.grid.voxel;
    let min_step = MIN_STEP_VOXELS * voxel;
    // `t_pos`: the last parameter known to be outside (g > 0).
    let (mut t, mut t_pos) = (t0, t0);
    while t <= t1 {
        if let Some(te) = skip.exit(&(o + d * t), o, d) {
            if te > t {
                // The field is +truncation up to the block's face: no evaluation needed.
                t_pos = t;
                t = te + 1e-6 * voxel;
                continue;
            }
        }
        let g = at(t);
        if g < 0.0 {
            let hit = if t == t0 {
                o + d * t0
            } else {
                let (mut a, mut b) = (t_pos, t);
                for _ in 0..BISECTIONS {
                    let m = 0.5 * (a + b);
                    if at(m) < 0.0 {
                        b = m;
                    } else {
                        a = m;
                    }
                }
                o + d * (0.5 * (a + b))
            };
            if !pass(&hit) {
                return Some(hit);
            }
            // Through the skin, then on as before.
            while t < t1 && at(t) < 0.0 {
                t = (t + min_step).min(t1);
            }
            if at(t) < 0.0 {
                break;
            }
            t_pos = t;
            continue;
        }
        if t == t1 {
            break;
        }
        t_pos = t;
        t = (t + (TRACE_FACTOR * g).max(min_step)).min(t1);
    }
    None
}

/// Writes `depth.exr` (channel `Z`, and `confidence` when the maps have it), `normal.exr`
/// (`R`, `G`, `B` = x, y, z) and the previews `depth.png` and `normal.png` into `dir`; returns
/// the paths written.
pub fn write_maps(maps: &Maps, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let (w, h) = (maps.width, maps.height);
    let depth = dir.join("depth.exr");
    match maps.confidence.as_deref().filter(|c| c.len() == maps.depth_m.len()) {
        Some(c) => write_exr(&depth, w, h, &["Z", "confidence"], &[&maps.depth_m, c])?,
        None => write_exr(&depth, w, h, &["Z"], &[&maps.depth_m])?,
    }
    let chan = |a: usize| maps.normal_cam.iter().map(|n| n[a]).collect::<Vec<f32>>();
    let (nx, ny, nz) = (chan(0), chan(1), chan(2));
    let normal = dir.join("normal.exr");
    write_exr(&normal, w, h, &["R", "G", "B"], &[&nx, &ny, &nz])?;
    let depth_png = dir.join("depth.png");
    let (pw, ph, rgb) = depth_preview(maps);
    write_png8(&depth_png, pw, ph, 3, &rgb)?;
    let normal_png = dir.join("normal.png");
    write_png8(&normal_png, w, h, 3, &normal_preview(maps))?;
    Ok(vec![depth, normal, depth_png, normal_png])
}

/// Normals as RGB: `(n + 1) / 2` per channel; black where no surface.
pub fn normal_preview(maps: &Maps) -> Vec<u8> {
    maps.normal_cam
        .iter()
        .zip(&maps.depth_m)
        .flat_map(|(n, &d)| {
            if d > 0.0 {
                n.map(|v| ((v.clamp(-1.0, 1.0) + 1.0) * 0.5 * 255.0).round() as u8)
            } else {
                [0; 3]
            }
        })
        .collect()
}

/// Turbo colour map (Mikhailov 2019, polynomial fit), `t` in [0, 1].
fn turbo(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let (t2, t3, t4, t5) = (t * t, t * t * t, t.powi(4), t.powi(5));
    let r = 0.13572138 + 4.61539260 * t - 42.66032258 * t2 + 132.13108234 * t3 - 152.94239396 * t4
        + 59.28637943 * t5;
    let g =
        0.09140261 + 2.19418839 * t + 4.84296658 * t2 - 14.18503333 * t3 + 4.27729857 * t4 + 2.82956604 * t5;
    let b = 0.10667330 + 12.64194608 * t - 60.58204836 * t2 + 110.36276771 * t3 - 89.90310912 * t4
        + 27.34824973 * t5;
    [r, g, b].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// 5 x 7 glyphs (rows top to bottom, bit 4 = leftmost column) for the scale-bar labels.
fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        'm' => [0, 0, 0x1A, 0x15, 0x15, 0x11, 0x11],
        _ => [0; 7],
    }
}

/// Draws `text` with its top-left corner at (x, y), glyphs scaled by `s`, in white.
fn draw_text(rgb: &mut [u8], w: usize, h: usize, x: usize, y: usize, s: usize, text: &str) {
    for (ci, c) in text.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (0x10 >> col) == 0 {
                    continue;
                }
                for dy in 0..s {
                    for dx in 0..s {
                        let (px, py) = (x + (ci * 6 + col) * s + dx, y + row * s + dy);
                        if px < w && py < h {
                            rgb[3 * (py * w + px)..3 * (py * w + px) + 3].copy_from_slice(&[255; 3]);
                        }
                    }
                }
            }
        }
    }
}

/// The depth preview: turbo colour map from the nearest (0) to the farthest (1) surface
/// depth, black where no surface, above a strip with the colour bar and its end values in
/// metres. Returns (width, height, RGB bytes).
pub fn depth_preview(maps: &Maps) -> (u32, u32, Vec<u8>) {
    let (w, h) = (maps.width as usize, maps.height as usize);
    let valid = maps.depth_m.iter().filter(|&&d| d > 0.0);
    let (dmin, dmax) = valid.fold((f64::INFINITY, 0.0f64), |(a, b), &d| (a.min(d as f64), b.max(d as f64)));
    let span = if dmax > dmin { dmax - dmin } else { 1.0 };
    // Glyph scale grows with the image so the labels stay readable.
    let s = (w / 320).clamp(1, 4);
    let strip = 18 * s;
    let hh = h + strip;
    let mut rgb = vec![0u8; w * hh * 3];
    for (i, &d) in maps.depth_m.iter().enumerate() {
        if d > 0.0 {
            rgb[3 * i..3 * i + 3].copy_from_slice(&turbo((d as f64 - dmin) / span));
        }
    }
    let margin = 4 * s;
    let label_w = |t: &str| t.chars().count() * 6 * s;
    if w > 2 * margin {
        let (x0, x1) = (margin, w - margin);
        for y in h + 2 * s..h + 7 * s {
            for x in x0..x1 {
                let c = turbo((x - x0) as f64 / (x1 - x0 - 1).max(1) as f64);
                rgb[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&c);
            }
        }
        if dmin.is_finite() {
            // Drop the unit, then the far label, when the image is too narrow for both.
            let fits = |a: &str, b: &str| label_w(a) + 6 * s + label_w(b) <= x1 - x0;
            let (a, b) = [
                (format!("{dmin:.3} m"), format!("{dmax:.3} m")),
                (format!("{dmin:.3}"), format!("{dmax:.3}")),
            ]
            .into_iter()
            .find(|(a, b)| fits(a, b))
            .unwrap_or_else(|| (format!("{dmin:.3}"), String::new()));
            draw_text(&mut rgb, w, hh, x0, h + 9 * s, s, &a);
            if !b.is_empty() {
                draw_text(&mut rgb, w, hh, x1 - label_w(&b), h + 9 * s, s, &b);
            }
        }
    }
    (w as u32, hh as u32, rgb)
}
