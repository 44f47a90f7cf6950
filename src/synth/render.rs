//! The ray tracer: primary rays through the lens, the table plane and a triangle BVH, shadow
//! rays toward point or directional lights, and ambient occlusion under a uniform sky.
//!
//! Radiometry (linear, before exposure), for a Lambertian point of albedo `rho`, unit normal
//! `n` facing the camera:
//!
//! ```text
//! point light (intensity I, W/sr) at distance d, direction l:  L = rho / pi * I * max(n.l, 0) / d^2 * V
//! directional light (irradiance E at normal incidence):        L = rho / pi * E * max(n.l, 0) * V
//! uniform sky of radiance L_sky:                                L = rho * L_sky * A
//! ```
//!
//! The object may carry an [`ObjectMaterial`]: a [`Texture`] that scales its albedo point by
//! point (`rho(p)`, in the lamp and sky terms alike), and a gloss `K` that adds a normalised
//! Blinn-Phong lobe to the lamp terms only ([`Material::brdf`]): `rho / pi` above becomes
//!
//! ```text
//! f(n, l, v) = rho(p) / pi + K * rho_mean * (e + 8) / (8 pi) * max(n.h, 0)^e,  h = normalize(l + v)
//! ```
//!
//! with `e` = [`BLINN_EXPONENT`], `v` toward the camera and `rho_mean` the object's mean albedo
//! ([`ObjectMaterial::mean_albedo`]). The sky term stays diffuse.
//!
//! `V` is the visibility of the light (1 or 0; the fraction of a spherical light's disc for
//! soft shadows), `A` the cosine-weighted fraction of the hemisphere not blocked by the scene
//! (the table blocks everything below z = 0). Each pixel averages `spp_side^2` stratified
//! samples (a box filter over the pixel); each sample's ray is the exact inverse of the lens
//! model at the sample position (`CameraModel::pixel_ray`, Newton undistortion). Inter-
//! reflections are not simulated.
//!
//! Determinism: every random number comes from a counter-based generator keyed by
//! `(seed, stream, pixel)`, and every pixel is computed by one thread in a fixed order, so the
//! output does not depend on the number of threads.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::scenes::BoardLayout;
use crate::bvh::{Bvh, Triangle};
use crate::geom::{CameraModel, Pose};
use crate::mesh::Mesh;

type V3 = Vector3<f64>;

/// Shadow and occlusion rays start this far off the surface along its normal, metres:
/// far above f64 round-off at rig scale (1e-16 * 0.5 m) and far below a pixel's footprint
/// (about 1e-3 m at 256 px wide).
pub const SURFACE_EPS_M: f64 = 1e-7;

/// Triangle tag of object triangles (pins and others get other tags).
pub const TAG_OBJECT: u32 = 0;
/// Triangle tag of calibration pins.
pub const TAG_PIN: u32 = 1;
/// Triangle tag of a bumpy ground over the table (`--ground-bumps`): shaded with the board's
/// print and counted as ground, as the table plane is.
pub const TAG_GROUND: u32 = 2;

/// Exponent of the Blinn-Phong lobe of glossy objects.
pub const BLINN_EXPONENT: i32 = 40;

/// Lower and upper end of the [`Texture::Mottled`] albedo factor.
pub const MOTTLED_RANGE: [f64; 2] = [0.35, 1.0];

/// The sines of [`Texture::Mottled`]: (direction, not normalised; wavelength, metres; phase,
/// radians; weight). The weights sum to 1, so the sum lies in [-1, 1].
pub const MOTTLED_TERMS: [([f64; 3], f64, f64, f64); 4] = [
    ([1.0, 0.3, 0.2], 0.011, 0.0, 0.3),
    ([-0.4, 1.0, 0.5], 0.017, 1.3, 0.25),
    ([0.2, -0.6, 1.0], 0.023, 2.1, 0.25),
    ([0.7, 0.7, -0.3], 0.029, 4.4, 0.2),
];

/// An albedo pattern over the object's surface.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Texture {
    /// Uniform albedo.
    #[default]
    None,
    /// Smooth blotches: the albedo times a factor between 0.35 and 1 (`MOTTLED_RANGE`), a
    /// weighted sum of four sines of the board-frame point (`MOTTLED_TERMS`) mapped into that
    /// range.
    Mottled,
}

impl Texture {
    /// The name on the command line and in `gt/truth.json`.
    pub fn name(&self) -> &'static str {
        match self {
            Texture::None => "none",
            Texture::Mottled => "mottled",
        }
    }

    /// The albedo factor at the board-frame point `p`.
    pub fn factor(&self, p: &V3) -> f64 {
        match self {
            Texture::None => 1.0,
            Texture::Mottled => {
                let s: f64 = MOTTLED_TERMS
                    .iter()
                    .map(|(d, wavelength, phase, weight)| {
                        let d = V3::from(*d).normalize();
                        weight * (2.0 * std::f64::consts::PI * d.dot(p) / wavelength + phase).sin()
                    })
                    .sum();
                let [lo, hi] = MOTTLED_RANGE;
                lo + (hi - lo) * 0.5 * (1.0 + s.clamp(-1.0, 1.0))
            }
        }
    }

    /// The mean of [`Texture::factor`] over space (each sine averages to zero).
    pub fn mean_factor(&self) -> f64 {
        match self {
            Texture::None => 1.0,
            Texture::Mottled => 0.5 * (MOTTLED_RANGE[0] + MOTTLED_RANGE[1]),
        }
    }
}

/// How the object's triangles ([`TAG_OBJECT`]) reflect, on top of their base albedo.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ObjectMaterial {
    /// Albedo pattern.
    pub texture: Texture,
    /// Weight `K` of the specular lobe relative to the mean albedo (0: Lambertian).
    pub gloss: f64,
}

impl ObjectMaterial {
    /// True for a uniform Lambertian object.
    pub fn is_plain(&self) -> bool {
        self.texture == Texture::None && self.gloss == 0.0
    }

    /// The object's mean albedo for the base albedo `albedo`: `albedo` times the texture's
    /// mean factor.
    pub fn mean_albedo(&self, albedo: f64) -> f64 {
        albedo * self.texture.mean_factor()
    }

    /// The material at the board-frame point `p` of a triangle of base albedo `albedo`.
    pub fn at(&self, albedo: f64, p: &V3) -> Material {
        Material { albedo: albedo * self.texture.factor(p), specular: self.gloss * self.mean_albedo(albedo) }
    }
}

/// Reflectance of one surface point: Lambertian plus an optional Blinn-Phong lobe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Diffuse albedo.
    pub albedo: f64,
    /// Albedo-like weight of the specular lobe (`K * rho_mean`; 0: none).
    pub specular: f64,
}

impl Material {
    /// A Lambertian material.
    pub fn lambertian(albedo: f64) -> Self {
        Material { albedo, specular: 0.0 }
    }

    /// BRDF for unit normal `n`, unit direction `l` toward the light and unit direction `v`
    /// toward the viewer: `albedo / pi + specular * (e + 8) / (8 pi) * max(n.h, 0)^e`.
    #[inline]
    pub fn brdf(&self, n: &V3, l: &V3, v: &V3) -> f64 {
        let diffuse = self.albedo / std::f64::consts::PI;
        if self.specular == 0.0 {
            return diffuse;
        }
        let e = BLINN_EXPONENT as f64;
        let cos_h = n.dot(&(l + v).normalize()).max(0.0);
        diffuse + self.specular * (e + 8.0) / (8.0 * std::f64::consts::PI) * cos_h.powi(BLINN_EXPONENT)
    }
}

/// A counter-based random generator (SplitMix64 on a keyed state).
#[derive(Clone, Debug)]
pub struct Rng(u64);

fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Rng {
    /// The stream for `(seed, stream, pixel)`.
    pub fn new(seed: u64, stream: u64, pixel: u64) -> Self {
        Rng(mix64(seed ^ mix64(stream.wrapping_add(0x9e37_79b9_7f4a_7c15) ^ mix64(pixel))))
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        mix64(self.0)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal (Box-Muller).
    pub fn gaussian(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// A light, board frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LightSource {
    /// Isotropic point light.
    Point {
        /// Position, board frame, metres.
        pos: V3,
        /// Intensity, W/sr.
        intensity: f64,
        /// Radius of the emitting sphere (0: hard shadows), metres.
        radius: f64,
    },
    /// Light at infinity.
    Directional {
        /// Unit vector toward the light, board frame.
        dir: V3,
        /// Irradiance at normal incidence.
        irradiance: f64,
        /// Angular radius of the source (0: hard shadows), radians.
        angular_radius: f64,
    },
}

impl LightSource {
    /// Unit direction from `p` toward the light's centre and the distance to it.
    pub fn toward(&self, p: &V3) -> (V3, f64) {
        match self {
            LightSource::Point { pos, .. } => {
                let d = pos - p;
                let n = d.norm();
                (d / n, n)
            }
            LightSource::Directional { dir, .. } => (*dir, f64::INFINITY),
        }
    }
}

/// Surface seen by a ray.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    /// The table plane z = 0 (board print or table).
    Table,
    /// A triangle with this tag.
    Mesh(u32),
}

/// A ray hit, board frame.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter (distance, for a unit direction).
    pub t: f64,
    /// Point, board frame.
    pub p: V3,
    /// Unit geometric normal turned toward the ray origin (surfaces are two-sided).
    pub n: V3,
    /// Reflectance at the point.
    pub material: Material,
    /// What was hit.
    pub surface: Surface,
}

/// The scene: the table plane z = 0 with the board printed on it, and triangles.
#[derive(Clone, Debug)]
pub struct World {
    /// The print.
    pub board: BoardLayout,
    /// Object and pin triangles.
    pub bvh: Bvh,
    /// How the triangles tagged [`TAG_OBJECT`] reflect.
    pub object_material: ObjectMaterial,
}

impl World {
    /// Builds the BVH from tagged meshes `(mesh, albedo, tag)`; degenerate triangles are skipped.
    /// Every triangle is Lambertian (see [`World::with_object_material`]).
    pub fn new(board: BoardLayout, meshes: &[(&Mesh, f64, u32)]) -> Self {
        let mut tris = Vec::new();
        for (m, albedo, tag) in meshes {
            for t in &m.triangles {
                let [a, b, c] = t.map(|i| V3::from(m.positions[i as usize]));
                tris.extend(Triangle::new(a, b, c, *albedo, *tag));
            }
        }
        World { board, bvh: Bvh::new(tris), object_material: ObjectMaterial::default() }
    }

    /// The same world with the object's triangles reflecting as `m`.
    pub fn with_object_material(self, m: ObjectMaterial) -> Self {
        World { object_material: m, ..self }
    }

    /// Nearest hit of the ray `o + t d`, `t > 0`.
    pub fn trace(&self, o: &V3, d: &V3) -> Option<Hit> {
        // The table is the plane z = 0, seen from above only (the camera is above it).
        let t_plane = if d.z < 0.0 && o.z > 0.0 { -o.z / d.z } else { f64::INFINITY };
        if let Some((t, tri)) = self.bvh.closest(o, d, 0.0, t_plane) {
            let n = if tri.normal.dot(d) > 0.0 { -tri.normal } else { tri.normal };
            let p = o + d * t;
            let material = if tri.tag == TAG_OBJECT {
                self.object_material.at(tri.albedo, &p)
            } else if tri.tag == TAG_GROUND {
                Material::lambertian(self.board.albedo(p.x, p.y))
            } else {
                Material::lambertian(tri.albedo)
            };
            let surface = if tri.tag == TAG_GROUND { Surface::Table } else { Surface::Mesh(tri.tag) };
            return Some(Hit { t, p, n, material, surface });
        }
        if t_plane.is_finite() {
            let p = o + d * t_plane;
            let p = V3::new(p.x, p.y, 0.0);
            return Some(Hit {
                t: t_plane,
                p,
                n: V3::z(),
                material: Material::lambertian(self.board.albedo(p.x, p.y)),
                surface: Surface::Table,
            });
        }
        None
    }

    /// True when something blocks `o + t d` for `0 < t < t_max` (the table blocks downward rays).
    pub fn occluded(&self, o: &V3, d: &V3, t_max: f64) -> bool {
        if d.z < 0.0 && o.z > 0.0 && -o.z / d.z < t_max {
            return true;
        }
        self.bvh.any_hit(o, d, 0.0, t_max)
    }

    /// The light `light` brings to the surface point `hit`, and the unit direction toward
    /// it: `(I cos / d^2, l)` for a point light, `(E cos, l)` for a directional one, 0 where
    /// the point is shadowed or faces away; for an extended light sampled by `rng`, one sample
    /// of the disc, whose mean is the visible fraction times the unshadowed term.
    fn light_sample(&self, hit: &Hit, light: &LightSource, rng: Option<&mut Rng>) -> (f64, V3) {
        let o = hit.p + hit.n * SURFACE_EPS_M;
        let (l, dist) = match (light, rng) {
            (LightSource::Point { pos, radius, .. }, Some(rng)) if *radius > 0.0 => {
                let (c, _) = light.toward(&o);
                let q = pos + disc_point(&c, *radius, rng);
                let d = q - o;
                let n = d.norm();
                (d / n, n)
            }
            (LightSource::Directional { dir, angular_radius, .. }, Some(rng)) if *angular_radius > 0.0 => {
                ((dir + disc_point(dir, angular_radius.tan(), rng)).normalize(), f64::INFINITY)
            }
            _ => light.toward(&o),
        };
        let cos = hit.n.dot(&l);
        if cos <= 0.0 || self.occluded(&o, &l, dist) {
            return (0.0, l);
        }
        let e = match light {
            LightSource::Point { intensity, .. } => intensity * cos / (dist * dist),
            LightSource::Directional { irradiance, .. } => irradiance * cos,
        };
        (e, l)
    }
}

/// A uniform point on the disc of radius `r` perpendicular to unit `axis`.
fn disc_point(axis: &V3, r: f64, rng: &mut Rng) -> V3 {
    let (a, b) = orthonormal_basis(axis);
    let rho = r * rng.uniform().sqrt();
    let phi = 2.0 * std::f64::consts::PI * rng.uniform();
    a * (rho * phi.cos()) + b * (rho * phi.sin())
}

/// Two unit vectors completing `n` to an orthonormal basis (Duff et al. 2017).
fn orthonormal_basis(n: &V3) -> (V3, V3) {
    let sign = 1f64.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (V3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x), V3::new(b, sign + n.y * n.y * a, -n.y))
}

/// The cosine-weighted direction about `n` for two uniform numbers in [0, 1).
fn cosine_dir(n: &V3, u1: f64, u2: f64) -> V3 {
    let (a, b) = orthonormal_basis(n);
    let r = u1.sqrt();
    let phi = 2.0 * std::f64::consts::PI * u2;
    let z = (1.0 - r * r).max(0.0).sqrt();
    a * (r * phi.cos()) + b * (r * phi.sin()) + n * z
}

/// One camera placement.
#[derive(Clone, Debug)]
pub struct View {
    /// Intrinsics and lens.
    pub camera: CameraModel,
    /// Board to camera.
    pub cam_from_board: Pose,
}

/// A view ready for ray generation: the camera centre and camera-to-board rotation, once.
struct RayGen<'a> {
    camera: &'a CameraModel,
    origin: V3,
    board_from_cam: nalgebra::Matrix3<f64>,
}

impl<'a> RayGen<'a> {
    fn new(view: &'a View) -> Self {
        let inv = view.cam_from_board.inverse();
        RayGen {
            camera: &view.camera,
            origin: inv.translation.vector,
            board_from_cam: inv.rotation.to_rotation_matrix().into_inner(),
        }
    }

    /// Camera centre and ray direction (board frame) through pixel position (u, v).
    #[inline]
    fn ray(&self, u: f64, v: f64) -> Option<(V3, V3)> {
        let d_cam = self.camera.pixel_ray(u, v)?;
        Some((self.origin, self.board_from_cam * d_cam))
    }
}

/// Random streams of one render: `view_stream` keys the sample positions and sky directions;
/// `light_streams[i]` keys the sampling of extended light `i`.
#[derive(Clone, Debug)]
pub struct Streams {
    /// Seed of the capture.
    pub seed: u64,
    /// Stream of the view's samples.
    pub view_stream: u64,
    /// One stream per light.
    pub light_streams: Vec<u64>,
}

/// Linear renders of one view: the direct light of each light (`direct[i]`, row-major) and,
/// when asked for, the sky term for unit sky radiance (`sky`, `rho * A`).
#[derive(Clone, Debug)]
pub struct Rendered {
    /// One image per light.
    pub direct: Vec<Vec<f32>>,
    /// Sky (ambient) image for unit sky radiance, if rendered.
    pub sky: Option<Vec<f32>>,
}

/// Renders `lights` (and the sky term when `with_sky`) from `view` with `spp_side^2`
/// stratified samples per pixel; the primary samples are shared by all lights.
pub fn render(
    world: &World,
    view: &View,
    lights: &[LightSource],
    with_sky: bool,
    spp_side: u32,
    streams: &Streams,
) -> Rendered {
    let (w, h) = (view.camera.width as usize, view.camera.height as usize);
    let nl = lights.len();
    let per_px = nl + usize::from(with_sky);
    let n_side = spp_side.max(1);
    let inv_n = 1.0 / n_side as f64;
    let inv_spp = 1.0 / (n_side * n_side) as f64;
    let gen = RayGen::new(view);
    // Without triangles nothing lies above the table, so the sky is unoccluded everywhere.
    let open_sky = world.bvh.is_empty();
    let rows: Vec<Vec<f32>> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut out = vec![0f32; w * per_px];
            let mut acc = vec![0f64; per_px];
            for x in 0..w {
                let pixel = (y * w + x) as u64;
                let mut rng = Rng::new(streams.seed, streams.view_stream, pixel);
                let mut light_rng: Vec<Rng> =
                    streams.light_streams.iter().map(|&s| Rng::new(streams.seed, s, pixel)).collect();
                acc.iter_mut().for_each(|a| *a = 0.0);
                for sy in 0..n_side {
                    for sx in 0..n_side {
                        let u = x as f64 - 0.5 + (sx as f64 + rng.uniform()) * inv_n;
                        let v = y as f64 - 0.5 + (sy as f64 + rng.uniform()) * inv_n;
                        // Drawn for every sample, hit or not, so views of the same scene with
                        // and without an object share their sky directions pixel by pixel.
                        let sky_rnd = (rng.uniform(), rng.uniform());
                        let Some((o, d)) = gen.ray(u, v) else { continue };
                        let Some(hit) = world.trace(&o, &d) else { continue };
                        let to_eye = -d.normalize();
                        for (i, light) in lights.iter().enumerate() {
                            let r = light_rng.get_mut(i);
                            let (e, l) = world.light_sample(&hit, light, r);
                            if e > 0.0 {
                                acc[i] += hit.material.brdf(&hit.n, &l, &to_eye) * e;
                            }
                        }
                        let albedo = hit.material.albedo;
                        if with_sky && open_sky {
                            acc[nl] += albedo;
                        } else if with_sky {
                            let dir = cosine_dir(&hit.n, sky_rnd.0, sky_rnd.1);
                            let o2 = hit.p + hit.n * SURFACE_EPS_M;
                            if !world.occluded(&o2, &dir, f64::INFINITY) {
                                acc[nl] += albedo;
                            }
                        }
                    }
                }
                for (i, a) in acc.iter().enumerate() {
                    out[i * w + x] = (a * inv_spp) as f32;
                }
            }
            out
        })
        .collect();
    let mut direct = vec![vec![0f32; w * h]; nl];
    let mut sky = with_sky.then(|| vec![0f32; w * h]);
    for (y, row) in rows.iter().enumerate() {
        for (i, img) in direct.iter_mut().enumerate() {
            img[y * w..(y + 1) * w].copy_from_slice(&row[i * w..(i + 1) * w]);
        }
        if let Some(s) = sky.as_mut() {
            s[y * w..(y + 1) * w].copy_from_slice(&row[nl * w..(nl + 1) * w]);
        }
    }
    Rendered { direct, sky }
}

/// Exact per-pixel truth of one view, from one ray through each pixel centre.
#[derive(Clone, Debug)]
pub struct TruthMaps {
    /// Camera z-depth, metres (infinite where the ray leaves the scene).
    pub depth_m: Vec<f32>,
    /// Unit normals, camera frame, toward the camera; x, y, z interleaved.
    pub normal_cam: Vec<f32>,
    /// 255 where a triangle with tag [`TAG_OBJECT`] is seen.
    pub mask: Vec<u8>,
    /// Per light: 255 where the seen point faces the light (n.l > 0) and nothing blocks it.
    pub shadow: Vec<Vec<u8>>,
}

/// Computes [`TruthMaps`]; `Err((u, v))` names the first pixel whose ray cannot be found
/// (undistortion does not converge: distortion too strong for this image).
pub fn truth_maps(world: &World, view: &View, lights: &[LightSource]) -> Result<TruthMaps, (u32, u32)> {
    let (w, h) = (view.camera.width as usize, view.camera.height as usize);
    let rot = view.cam_from_board.rotation;
    let gen = RayGen::new(view);
    type Row = (Vec<f32>, Vec<f32>, Vec<u8>, Vec<Vec<u8>>);
    let rows: Vec<Result<Row, (u32, u32)>> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut depth = vec![f32::INFINITY; w];
            let mut normal = vec![0f32; 3 * w];
            let mut mask = vec![0u8; w];
            let mut shadow = vec![vec![0u8; w]; lights.len()];
            for x in 0..w {
                let (o, d) = gen.ray(x as f64, y as f64).ok_or((x as u32, y as u32))?;
                let Some(hit) = world.trace(&o, &d) else { continue };
                let p_cam = view.cam_from_board * nalgebra::Point3::from(hit.p);
                depth[x] = p_cam.z as f32;
                let n_cam = rot * hit.n;
                normal[3 * x..3 * x + 3].copy_from_slice(&[n_cam.x as f32, n_cam.y as f32, n_cam.z as f32]);
                if hit.surface == Surface::Mesh(TAG_OBJECT) {
                    mask[x] = 255;
                }
                for (i, light) in lights.iter().enumerate() {
                    if world.light_sample(&hit, light, None).0 > 0.0 {
                        shadow[i][x] = 255;
                    }
                }
            }
            Ok((depth, normal, mask, shadow))
        })
        .collect();
    let mut t = TruthMaps {
        depth_m: Vec::with_capacity(w * h),
        normal_cam: Vec::with_capacity(3 * w * h),
        mask: Vec::with_capacity(w * h),
        shadow: vec![Vec::with_capacity(w * h); lights.len()],
    };
    for r in rows {
        let (d, n, m, s) = r?;
        t.depth_m.extend(d);
        t.normal_cam.extend(n);
        t.mask.extend(m);
        for (dst, src) in t.shadow.iter_mut().zip(s) {
            dst.extend(src);
        }
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rng_streams_are_independent_and_repeatable() {
        let mut a = Rng::new(1, 2, 3);
        let mut b = Rng::new(1, 2, 3);
        let mut c = Rng::new(1, 2, 4);
        let xa: Vec<u64> = (0..4).map(|_| a.next_u64()).collect();
        let xb: Vec<u64> = (0..4).map(|_| b.next_u64()).collect();
        let xc: Vec<u64> = (0..4).map(|_| c.next_u64()).collect();
        assert_eq!(xa, xb);
        assert_ne!(xa, xc);
        let mut g = Rng::new(7, 0, 0);
        let n = 20000;
        let s: Vec<f64> = (0..n).map(|_| g.gaussian()).collect();
        let mean = s.iter().sum::<f64>() / n as f64;
        let var = s.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
        // Standard errors at n = 20000: mean 0.007, variance 0.01.
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "mean {mean} var {var}");
    }

    #[test]
    fn mottled_texture_is_smooth_and_in_range() {
        let t = Texture::Mottled;
        let [lo, hi] = MOTTLED_RANGE;
        let mut r = Rng::new(5, 5, 5);
        let (mut min, mut max, mut mean) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
        let n = 20000;
        for _ in 0..n {
            let p = V3::new(0.2 * r.uniform(), 0.2 * r.uniform(), 0.1 * r.uniform());
            let f = t.factor(&p);
            assert!((lo..=hi).contains(&f), "{f}");
            (min, max, mean) = (min.min(f), max.max(f), mean + f / n as f64);
            // Smooth: a 0.1 mm step changes the factor by far less than its range.
            let g = t.factor(&(p + V3::new(1e-4, -1e-4, 1e-4)));
            assert!((f - g).abs() < 0.05 * (hi - lo), "{f} {g}");
        }
        assert!(max - min > 0.6 * (hi - lo), "{min}..{max}");
        assert!((mean - t.mean_factor()).abs() < 0.02, "{mean}");
        assert_eq!(Texture::None.factor(&V3::new(0.1, 0.2, 0.3)), 1.0);
    }

    #[test]
    fn brdf_is_lambertian_without_gloss_and_peaks_at_the_mirror_direction() {
        let n = V3::z();
        let l = V3::new(0.6, 0.0, 0.8);
        let mirror = V3::new(-0.6, 0.0, 0.8);
        let plain = ObjectMaterial::default().at(0.6, &V3::zeros());
        assert_eq!(plain, Material::lambertian(0.6));
        assert_eq!(plain.brdf(&n, &l, &mirror), 0.6 / std::f64::consts::PI);
        let glossy = ObjectMaterial { gloss: 0.5, ..Default::default() }.at(0.6, &V3::zeros());
        let e = BLINN_EXPONENT as f64;
        let peak = 0.6 / std::f64::consts::PI + 0.5 * 0.6 * (e + 8.0) / (8.0 * std::f64::consts::PI);
        assert!((glossy.brdf(&n, &l, &mirror) - peak).abs() < 1e-12);
        // Viewed from the light (h = l, n.h = 0.8): the lobe has all but vanished.
        assert!(glossy.brdf(&n, &l, &l) < 0.6 / std::f64::consts::PI * 1.01);
        // The lobe's cosine-weighted integral over l is near 1 (Blinn-Phong normalisation):
        // for v = n, int (e+8)/(8 pi) (n.h)^e (n.l) dl over the hemisphere.
        let mut r = Rng::new(9, 9, 9);
        let m = 200_000;
        let mut s = 0.0;
        for _ in 0..m {
            // Uniform hemisphere directions: pdf 1 / (2 pi).
            let z = r.uniform();
            let phi = 2.0 * std::f64::consts::PI * r.uniform();
            let q = (1.0 - z * z).sqrt();
            let l = V3::new(q * phi.cos(), q * phi.sin(), z);
            let spec = glossy.brdf(&n, &l, &n) - glossy.albedo / std::f64::consts::PI;
            s += spec / glossy.specular * z * 2.0 * std::f64::consts::PI / m as f64;
        }
        assert!((s - 1.0).abs() < 0.15, "{s}");
    }

    #[test]
    fn cosine_directions_are_in_the_hemisphere() {
        let mut r = Rng::new(3, 3, 3);
        let n = V3::new(0.3, -0.5, 0.8).normalize();
        let mut mean_cos = 0.0;
        for _ in 0..10000 {
            let d = cosine_dir(&n, r.uniform(), r.uniform());
            assert!((d.norm() - 1.0).abs() < 1e-12 && d.dot(&n) >= 0.0);
            mean_cos += d.dot(&n) / 10000.0;
        }
        // E[cos] under a cosine-weighted hemisphere is 2/3; standard error 0.0024.
        assert!((mean_cos - 2.0 / 3.0).abs() < 0.01, "{mean_cos}");
    }
}
