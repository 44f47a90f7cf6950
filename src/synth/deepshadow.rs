//! Renders a scene in DeepShadow's geometry and writes it in DeepShadow's folder format, so
//! that `umbra import deepshadow` reads it exactly as it reads the published scenes
//! (`eval::deepshadow` documents the format and its frames).
//!
//! Geometry, as in DeepShadow's scenes: a pinhole camera (`focal_px`, principal point at the
//! sensor centre) at board-frame (0, 0, [`CAMERA_HEIGHT`]) looking straight down, so
//! `X_cam = diag(1, -1, -1) X_board + (0, 0, CAMERA_HEIGHT)`; DeepShadow's world frame is the
//! board frame moved down by `CAMERA_HEIGHT - 1` (its camera sits at world z = 1). Point lights
//! at distances `distance` from the board origin, elevations `elevation_deg` above the floor,
//! azimuths evenly spread with a random turn per light.
//!
//! Pixel values: linear (DeepShadow's images are linear, see `eval::deepshadow::import`), one
//! intensity for every light with inverse-square falloff,
//! `value = Q(k * rho / pi * I cos / d^2)`, `k` mapping the 99.5th percentile over all images
//! to 0.9, `Q` rounding to 8 bits after Gaussian noise of `noise` steps. Shadow masks are the
//! lit fraction of `spp_side^2` stratified samples per pixel (anti-aliased, as DeepShadow's),
//! where a sample is lit when its surface faces the light and nothing blocks the segment.
//! Depth, normals and the silhouette come from one ray through each pixel centre; the
//! silhouette holds the object's triangles, not the floor.

use std::path::Path;

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde_json::json;

use super::render::{truth_maps, LightSource, Rng, View, World, SURFACE_EPS_M, TAG_OBJECT};
use super::scenes::BoardLayout;
use super::valset::ValScene;
use super::SynthError;
use crate::capture::image_io::{write_exr, write_png8};
use crate::geom::CameraModel;
use crate::io::write_atomic;

type V3 = Vector3<f64>;

/// Height of the camera above the floor, DeepShadow units (cactus's floor lies at depth 8.2).
pub const CAMERA_HEIGHT: f64 = 8.0;
/// Albedo of the scene's triangles and of the floor.
const SCENE_ALBEDO: f64 = 0.6;
const FLOOR_ALBEDO: f64 = 0.5;

/// What to render.
#[derive(Clone, Debug, PartialEq)]
pub struct DeepShadowOptions {
    /// The scene.
    pub scene: ValScene,
    /// Image side, px (square images, as DeepShadow's).
    pub size: u32,
    /// Focal length, px (DeepShadow's scenes: 177.7 at 128 px).
    pub focal_px: f64,
    /// Number of lights (DeepShadow: 16 to 20).
    pub lights: usize,
    /// Light elevations above the floor, degrees, lowest and highest.
    pub elevation_deg: [f64; 2],
    /// Light distances from the board origin, lowest and highest.
    pub distance: [f64; 2],
    /// Seed of the scene, the lights and the noise.
    pub seed: u64,
    /// Noise standard deviation, 8-bit steps.
    pub noise: f64,
    /// Samples per pixel side of the shadow masks and images.
    pub spp_side: u32,
}

impl Default for DeepShadowOptions {
    fn default() -> Self {
        DeepShadowOptions {
            scene: ValScene::Blob,
            size: 128,
            focal_px: 177.7,
            lights: 18,
            elevation_deg: [10.0, 56.0],
            distance: [10.0, 40.0],
            seed: 1,
            noise: 1.0,
            spp_side: 3,
        }
    }
}

/// Board frame to DeepShadow's world frame (see the module doc).
fn board_to_world(p: &V3) -> [f64; 3] {
    [p.x, p.y, p.z - (CAMERA_HEIGHT - 1.0)]
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io { path: path.to_path_buf(), source }
}

/// The light positions (board frame) of `o`.
pub fn light_positions(o: &DeepShadowOptions) -> Vec<V3> {
    let mut rng = Rng::new(o.seed, 0xd5, 0);
    let n = o.lights.max(1);
    (0..n)
        .map(|i| {
            // Azimuths spread evenly with a random turn; elevations and distances stratified
            // over their ranges in a shuffled order, so that each range is covered.
            let az = 2.0 * std::f64::consts::PI * (i as f64 + 0.5 * rng.uniform()) / n as f64;
            let k = (i * 7 + 3) % n;
            let t = (k as f64 + rng.uniform()) / n as f64;
            let el = (o.elevation_deg[0] + (o.elevation_deg[1] - o.elevation_deg[0]) * t).to_radians();
            let d = o.distance[0] + (o.distance[1] - o.distance[0]) * rng.uniform();
            V3::new(d * el.cos() * az.cos(), d * el.cos() * az.sin(), d * el.sin())
        })
        .collect()
}

/// Renders `o` and writes DeepShadow's files into `dir` (created if absent): `params.json`,
/// `all_object_lights.txt`, `all_files.txt`, and in `0/` the images, shadow masks, depth,
/// normals and silhouette. Returns the number of lights.
pub fn write_deepshadow(o: &DeepShadowOptions, dir: &Path) -> Result<usize, SynthError> {
    if o.size < 16 || o.lights == 0 || o.spp_side == 0 || !o.focal_px.is_finite() || o.focal_px <= 0.0 {
        return Err(SynthError::Invalid(format!(
            "DeepShadow layout: needs size >= 16, at least one light, spp >= 1 and a positive focal length (got {o:?})"
        )));
    }
    if o.elevation_deg[0] > o.elevation_deg[1] || o.distance[0] > o.distance[1] || o.distance[0] <= 0.0 {
        return Err(SynthError::Invalid("DeepShadow layout: a range is reversed or not positive".into()));
    }
    let name = format!("{:?}", o.scene).to_lowercase();
    let mesh = o.scene.mesh(o.seed);
    // A uniform floor: every part of the print and the table has the floor's albedo.
    let floor = BoardLayout {
        albedo_black: FLOOR_ALBEDO,
        albedo_white: FLOOR_ALBEDO,
        albedo_margin: FLOOR_ALBEDO,
        albedo_table: FLOOR_ALBEDO,
        ..BoardLayout::default()
    };
    let world = World::new(floor, &[(&mesh, SCENE_ALBEDO, TAG_OBJECT)]);
    let (w, h) = (o.size, o.size);
    let c = (o.size as f64 - 1.0) / 2.0;
    let camera = CameraModel::pinhole(w, h, o.focal_px, o.focal_px, c, c);
    let cam_from_board = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, CAMERA_HEIGHT),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(
            &V3::x_axis(),
            std::f64::consts::PI,
        )),
    );
    let view = View { camera: camera.clone(), cam_from_board };
    let lights_board = light_positions(o);
    let lights: Vec<LightSource> =
        lights_board.iter().map(|p| LightSource::Point { pos: *p, intensity: 1.0, radius: 0.0 }).collect();

    let truth = truth_maps(&world, &view, &lights).map_err(|(u, v)| {
        SynthError::Invalid(format!("DeepShadow layout: no ray through pixel ({u}, {v})"))
    })?;
    let (irradiance, lit) = shade(&world, &view, &lights, o.spp_side);

    let d0 = dir.join("0");
    std::fs::create_dir_all(&d0).map_err(io(&d0))?;
    let names: Vec<String> = (0..lights.len()).map(|i| format!("{name}_0_{i}")).collect();
    let mut all: Vec<f32> = irradiance.iter().flatten().copied().collect();
    all.sort_by(f32::total_cmp);
    let p995 = all[((all.len() - 1) as f64 * 0.995) as usize].max(1e-12);
    let k = 0.9 / p995 as f64;
    for (i, n) in names.iter().enumerate() {
        let mut rng = Rng::new(o.seed, 0xd6, i as u64);
        let img: Vec<u8> = irradiance[i]
            .iter()
            .map(|&e| (255.0 * k * e as f64 + o.noise * rng.gaussian()).round().clamp(0.0, 255.0) as u8)
            .collect();
        let grey3: Vec<u8> = img.iter().flat_map(|&v| [v, v, v]).collect();
        let p = d0.join(format!("{n}_img.png"));
        write_png8(&p, w, h, 3, &grey3).map_err(io(&p))?;
        let mask: Vec<u8> = lit[i].iter().flat_map(|&f| [(255.0 * f).round() as u8; 3]).collect();
        let p = d0.join(format!("{n}_shadow1.png"));
        write_png8(&p, w, h, 3, &mask).map_err(io(&p))?;
    }
    let prefix = format!("{name}_0");
    let depth: Vec<f32> = truth.depth_m.iter().map(|&d| if d.is_finite() { d } else { 0.0 }).collect();
    let p = d0.join(format!("{prefix}_depth.exr"));
    write_exr(&p, w, h, &["B", "G", "R"], &[&depth, &depth, &depth]).map_err(io(&p))?;
    // OpenCV camera normals -> OpenGL camera (flip y and z), stored as (n + 1) / 2.
    let normal: Vec<u8> = truth
        .normal_cam
        .chunks(3)
        .flat_map(|n| {
            let gl = [n[0], -n[1], -n[2]];
            gl.map(|v| (255.0 * 0.5 * (v + 1.0)).round().clamp(0.0, 255.0) as u8)
        })
        .collect();
    let p = d0.join(format!("{prefix}_normal.png"));
    write_png8(&p, w, h, 3, &normal).map_err(io(&p))?;
    let sil: Vec<u8> = truth.mask.iter().flat_map(|&m| [m; 3]).collect();
    let p = d0.join(format!("{prefix}_silhouette.png"));
    write_png8(&p, w, h, 3, &sil).map_err(io(&p))?;

    let lines: String = names
        .iter()
        .zip(&lights_board)
        .map(|(n, p)| {
            let q = board_to_world(p);
            format!("{n} {} {} {}\n", q[0], q[1], q[2])
        })
        .collect();
    let p = dir.join("all_object_lights.txt");
    write_atomic(&p, lines.as_bytes()).map_err(io(&p))?;
    let p = dir.join("all_files.txt");
    write_atomic(&p, names.join("\n").as_bytes()).map_err(io(&p))?;
    let params = json!({
        "focal_length": o.focal_px,
        "cam_location_x": 0.0,
        "cam_location_y": 0.0,
        "cam_location_z": 1.0,
        "generator": format!(
            "umbra synth {name} --layout deepshadow --size {} --lights {} --seed {} --elevation {},{} --light-distance {},{}",
            o.size, o.lights, o.seed, o.elevation_deg[0], o.elevation_deg[1], o.distance[0], o.distance[1]
        ),
    });
    let p = dir.join("params.json");
    let text = serde_json::to_string_pretty(&params).map_err(|e| SynthError::Invalid(e.to_string()))?;
    write_atomic(&p, text.as_bytes()).map_err(io(&p))?;
    Ok(lights.len())
}

type Images = Vec<Vec<f32>>;

/// Per light: the mean over `spp_side^2` stratified samples per pixel of the reflected
/// radiance `rho / pi * cos / d^2` (unit intensity, 0 where shadowed), and the lit fraction
/// of the samples.
fn shade(world: &World, view: &View, lights: &[LightSource], spp_side: u32) -> (Images, Images) {
    let (w, h) = (view.camera.width as usize, view.camera.height as usize);
    let inv = view.cam_from_board.inverse();
    let origin = inv.translation.vector;
    let rows: Vec<(Vec<f32>, Vec<f32>)> = (0..h)
        .into_par_iter()
        .map(|y| {
            let nl = lights.len();
            let (mut rad, mut lit) = (vec![0f32; nl * w], vec![0f32; nl * w]);
            let n = spp_side as f64;
            for x in 0..w {
                for sy in 0..spp_side {
                    for sx in 0..spp_side {
                        let u = x as f64 - 0.5 + (sx as f64 + 0.5) / n;
                        let v = y as f64 - 0.5 + (sy as f64 + 0.5) / n;
                        let Some(d_cam) = view.camera.pixel_ray(u, v) else { continue };
                        let d = inv.rotation * d_cam;
                        let Some(hit) = world.trace(&origin, &d) else { continue };
                        let o = hit.p + hit.n * SURFACE_EPS_M;
                        for (i, light) in lights.iter().enumerate() {
                            let (l, dist) = light.toward(&o);
                            let cos = hit.n.dot(&l);
                            if cos <= 0.0 || world.occluded(&o, &l, dist) {
                                continue;
                            }
                            lit[i * w + x] += 1.0;
                            let albedo = hit.material.albedo;
                            rad[i * w + x] += (albedo / std::f64::consts::PI * cos / (dist * dist)) as f32;
                        }
                    }
                }
            }
            let s = 1.0 / (n * n) as f32;
            rad.iter_mut().chain(lit.iter_mut()).for_each(|v| *v *= s);
            (rad, lit)
        })
        .collect();
    let nl = lights.len();
    let mut rad = vec![vec![0f32; w * h]; nl];
    let mut lit = vec![vec![0f32; w * h]; nl];
    for (y, (r, l)) in rows.iter().enumerate() {
        for i in 0..nl {
            rad[i][y * w..(y + 1) * w].copy_from_slice(&r[i * w..(i + 1) * w]);
            lit[i][y * w..(y + 1) * w].copy_from_slice(&l[i * w..(i + 1) * w]);
        }
    }
    (rad, lit)
}
