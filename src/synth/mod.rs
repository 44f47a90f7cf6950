//! The synthetic rig: renders a complete capture folder (`docs/capture-format.md`) with exact
//! ground truth, so every later stage can be tested and benchmarked against known answers.
//!
//! The scene mimics `rig-chair` (rendered by an independent Mitsuba path): a 9 x 6 board of
//! 20 mm squares printed on a table (the plane z = 0 of the board frame, see [`scenes`]), an
//! object standing on it, calibration pins for `lightcal/`, a fixed camera at 45 degrees
//! elevation 0.45 m from the object, and lights on a ring around the object at elevations
//! 20-75 degrees and distances 0.3-0.6 m.
//!
//! Exposure and pixel values (all images greyscale):
//!
//! ```text
//! lights/, lightcal/, dark:  value = Q(exposure_lights * (direct_i + L_sky * rho * A))
//! ground, scene, calib/:     value = Q(exposure_ground * rho * A)      (unit sky, no lamp)
//! Q(x) = clip(round(M * srgb(x) + N(0, sigma * M / 255)))  with M = 255 or 65535
//! ```
//!
//! `exposure_lights` maps the largest 99.9th percentile over the `lights/` images to 0.8;
//! `L_sky` makes a white square under the sky alone `ambient` times the median lit white at
//! the object's foot; `exposure_ground` makes white squares 0.75 under the unit sky.
//!
//! The object is Lambertian of albedo [`scenes::OBJECT_ALBEDO`] unless `--texture` varies the
//! albedo over its surface or `--gloss` adds a specular lobe (see [`render`]); the board, the
//! table and the pins are always Lambertian. Both options are recorded in `gt/truth.json`
//! (`object_material`) and the header of `capture.toml`.
//!
//! Ground truth (`gt/`) comes from one ray through each pixel centre: camera z-depth, the
//! camera-frame normal facing the camera, the object mask, and per light 255 where the seen
//! point faces the light (n.l > 0) and nothing blocks the segment to it.
//!
//! This file holds the options, the camera and [`synthesize`], which renders and writes each
//! folder; [`lights`] places the lamps, [`calib_views`] poses the board for `calib/`, and
//! [`writer`] encodes the photos and writes `capture.toml` and `gt/truth.json`.

pub mod deepshadow;
pub mod groups;
pub mod render;
pub mod scenes;
pub mod spheres;
pub use spheres::DEFAULT_SPHERE_RADIUS_M;
pub mod valset;

mod calib_views;
mod lights;
mod writer;

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector2, Vector3};
use thiserror::Error;

use crate::capture::image_io::{write_exr, write_png8_best};
use crate::capture::truth::{BoundSphere, PinTruth};
use crate::geom::{pose_from_rt, CameraModel, Pose};
use crate::mesh::{Mesh, MeshError};

use render::{LightSource, Rendered, Streams, View, World, TAG_OBJECT, TAG_PIN};
pub use render::{ObjectMaterial, Texture};
use scenes::{BoardLayout, SceneKind};

use calib_views::{calib_views, harden};
use lights::place_lights;
use writer::{capture_config, truth_json, Writer};

type V3 = Vector3<f64>;

/// Errors of the synthetic rig.
#[derive(Debug, Error)]
pub enum SynthError {
    /// An option out of range, or a scene that cannot be rendered.
    #[error("{0}")]
    Invalid(String),
    /// The OBJ scene could not be read.
    #[error(transparent)]
    Mesh(#[from] MeshError),
    /// Writing an output file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
}

/// Everything `umbra synth` can set.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthOptions {
    /// What stands on the board.
    pub scene: SceneKind,
    /// Use OBJ coordinates as they are (board frame, metres) instead of fitting the object in.
    pub keep_obj_coords: bool,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Number of light settings.
    pub lights: usize,
    /// Seed of every random choice (light jitter, samples, noise).
    pub seed: u64,
    /// Lens distortion `k1 k2 p1 p2 k3`.
    pub distortion: [f64; 5],
    /// Sensor noise standard deviation, in 8-bit steps.
    pub noise_sigma: f64,
    /// Sky light in `lights/`: a white square under the sky alone, as a fraction of a lit one.
    pub ambient: f64,
    /// 8 or 16 bits per sample.
    pub bits: u8,
    /// Number of `calib/` photos.
    pub calib_views: usize,
    /// Gaussian blur of the `calib/` photos (a stand-in for defocus), sigma in pixels; 0: sharp.
    pub calib_blur_px: f64,
    /// Radius of a flat grey disc over a random point of the board in each `calib/` photo
    /// (a partly hidden board), pixels; 0: none.
    pub calib_occluder_px: f64,
    /// Radius of the lights (0: hard shadows), metres.
    pub light_radius: f64,
    /// Directional lights instead of point lights.
    pub directional: bool,
    /// Write the true intrinsics into `capture.toml`.
    pub given_camera: bool,
    /// Write the true lights (camera frame) into `capture.toml`.
    pub given_lights: bool,
    /// Elevation range of the light ring over the board, degrees (rig-chair's: 20-75).
    pub light_elevation_deg: [f64; 2],
    /// Distance range of the lights from the object centre, metres (rig-chair's: 0.3-0.6).
    pub light_distance_m: [f64; 2],
    /// Samples per pixel of `lights/`, `lightcal/` and `dark` (rounded to a square).
    pub spp: u32,
    /// Samples per pixel of `ground`, `scene` and `calib/` (rounded to a square).
    pub spp_ambient: u32,
    /// Albedo pattern over the object's surface.
    pub texture: Texture,
    /// Weight of the object's Blinn-Phong lobe relative to its mean albedo (0: Lambertian).
    pub gloss: f64,
    /// Mirror balls on the table in `lightcal/` (0: none); with any, `capture.toml` says
    /// `[lights] method = "spheres"` (see [`spheres`]).
    pub spheres: usize,
    /// Radius of the mirror balls, metres.
    pub sphere_radius_m: f64,
    /// Peak height of a smooth bumpy ground around the object ([`scenes::bump_mesh`]),
    /// millimetres; 0: the flat board.
    pub ground_bumps_mm: f64,
}

impl SynthOptions {
    /// The object's material as these options set it.
    pub fn object_material(&self) -> ObjectMaterial {
        ObjectMaterial { texture: self.texture, gloss: self.gloss }
    }
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions {
            scene: SceneKind::Chair,
            keep_obj_coords: false,
            width: 512,
            height: 512,
            lights: 16,
            seed: 1,
            distortion: [0.0; 5],
            noise_sigma: 1.0,
            ambient: 0.02,
            bits: 8,
            calib_views: 12,
            calib_blur_px: 0.0,
            calib_occluder_px: 0.0,
            light_radius: 0.0,
            directional: false,
            given_camera: false,
            given_lights: false,
            light_elevation_deg: LIGHT_ELEVATION_DEG,
            light_distance_m: LIGHT_DISTANCE_M,
            spp: 16,
            spp_ambient: 64,
            texture: Texture::None,
            gloss: 0.0,
            spheres: 0,
            sphere_radius_m: DEFAULT_SPHERE_RADIUS_M,
            ground_bumps_mm: 0.0,
        }
    }
}

/// What was written.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthSummary {
    /// Image files written (photos and ground-truth maps).
    pub files: usize,
    /// Object triangles.
    pub triangles: usize,
    /// Exposure of the lamp-lit images.
    pub exposure_lights: f64,
}

// Random streams: one per output image (noise, light sampling), one per view (samples).
const STREAM_LIGHTS: u64 = 1;
const STREAM_LIGHTCAL: u64 = 10_000;
const STREAM_CALIB: u64 = 20_000;
const STREAM_DARK: u64 = 30_000;
const STREAM_GROUND: u64 = 30_001;
const STREAM_SCENE: u64 = 30_002;
const STREAM_SPHERES: u64 = 30_003;
const STREAM_LIGHT_JITTER: u64 = 40_000;
const STREAM_CALIB_POSES: u64 = 40_001;
const STREAM_CALIB_OCCLUDER: u64 = 40_002;
const STREAM_VIEW_FIXED: u64 = 50_000;
const STREAM_VIEW_FIXED_SKY: u64 = 50_001;
const STREAM_VIEW_CALIB: u64 = 60_000;
// Light-sampling streams sit far from the noise streams of the same image.
const LIGHT_SAMPLING_OFFSET: u64 = 1 << 32;

/// rig-chair's camera: 705 px focal length at 512 px wide, 45 degrees elevation, 0.45 m.
const FX_AT_512: f64 = 705.0;
const CAMERA_ELEVATION_DEG: f64 = 45.0;
const CAMERA_AZIMUTH_DEG: f64 = -100.0;
const CAMERA_DISTANCE_M: f64 = 0.45;
const CAMERA_ROLL_DEG: f64 = 1.0;
/// The camera aims this high above the object's foot, so a 4:3 frame holds the object's top
/// and the near edge of the board.
const CAMERA_TARGET_Z_M: f64 = 0.02;
/// Light ring (rig-chair's): elevation and distance ranges, azimuth offset and jitters.
const LIGHT_ELEVATION_DEG: [f64; 2] = [20.0, 75.0];
const LIGHT_DISTANCE_M: [f64; 2] = [0.3, 0.6];
const LIGHT_AZIMUTH_OFFSET_DEG: f64 = 8.0;
const LIGHT_AZIMUTH_JITTER_DEG: f64 = 6.0;
const LIGHT_DISTANCE_JITTER_M: f64 = 0.08;
const LIGHT_INTENSITY: f64 = 1.0;
/// Bound sphere radius over the farthest vertex (rig-chair's 20 per cent margin).
const BOUND_MARGIN: f64 = 1.2;
/// Exposure targets (rig-chair's).
const PEAK_LIT: f64 = 0.8;
const GROUND_WHITE: f64 = 0.75;
/// Pins whose tip shadow must land on the paper, inside the image, for `lightcal/` to be usable.
const MIN_USABLE_PIN_SHADOWS: usize = 2;
/// Pixels kept free around the paper in `calib/` views.
const CALIB_BORDER_PX: f64 = 3.0;

/// Renders a capture into `dir` (created if needed; existing files of the same names are
/// replaced).
pub fn synthesize(opts: &SynthOptions, dir: &Path) -> Result<SynthSummary, SynthError> {
    check_options(opts)?;
    let board = BoardLayout::default();
    let object = scenes::object_mesh(&opts.scene, opts.keep_obj_coords)?;
    let (lo, hi) = object.bounds().ok_or_else(|| SynthError::Invalid("the object mesh is empty".into()))?;
    let centre = (V3::from(lo) + V3::from(hi)) * 0.5;
    let radius =
        BOUND_MARGIN * object.positions.iter().map(|p| (V3::from(*p) - centre).norm()).fold(0.0, f64::max);

    let camera = camera_model(opts);
    let target = V3::new(centre.x, centre.y, CAMERA_TARGET_Z_M);
    let cam_centre = target + spherical(CAMERA_ELEVATION_DEG, CAMERA_AZIMUTH_DEG) * CAMERA_DISTANCE_M;
    let cam_from_board = look_at(&cam_centre, &target, &V3::z(), CAMERA_ROLL_DEG.to_radians());
    let view = View { camera: camera.clone(), cam_from_board };
    check_lens(&camera)?;
    if !paper_fits(&board, &view, 0.0) {
        tracing::warn!("the board is not fully inside the {} x {} image", camera.width, camera.height);
    }

    let pins: Vec<PinTruth> = pin_feet(&board)
        .into_iter()
        .map(|at| PinTruth { at, height: scenes::PIN_HEIGHT, radius: Some(scenes::PIN_RADIUS) })
        .collect();
    let placed = place_lights(opts, &centre, &board, &view, &pins);
    let lights: Vec<LightSource> = placed.iter().map(|p| p.source(opts, &centre)).collect();

    // The bumpy ground lies on the board in every photo of the fixed view (not in calib/,
    // whose board is moved around on its own).
    let bumps = (opts.ground_bumps_mm > 0.0)
        .then(|| scenes::bump_mesh(&object, &centre, &board, opts.ground_bumps_mm * 1e-3, opts.seed));
    let ground_refs: Vec<(&Mesh, f64, u32)> = bumps.iter().map(|m| (m, 1.0, render::TAG_GROUND)).collect();
    let mut object_refs = vec![(&object, scenes::OBJECT_ALBEDO, TAG_OBJECT)];
    object_refs.extend(ground_refs.iter().copied());
    let world_object = World::new(board.clone(), &object_refs).with_object_material(opts.object_material());
    let pin_meshes: Vec<Mesh> =
        pins.iter().map(|p| scenes::pin_mesh(p.at, p.height, scenes::PIN_RADIUS)).collect();
    let mut pin_refs: Vec<(&Mesh, f64, u32)> =
        pin_meshes.iter().map(|m| (m, scenes::PIN_ALBEDO, TAG_PIN)).collect();
    pin_refs.extend(ground_refs.iter().copied());
    let world_pins = World::new(board.clone(), &pin_refs);
    let world_board = World::new(board.clone(), &ground_refs);
    let world_calib = World::new(board.clone(), &[]);

    let spp_side = side(opts.spp);
    let spp_sky_side = side(opts.spp_ambient);
    let soft = opts.light_radius > 0.0;
    let light_streams = |base: u64| -> Vec<u64> {
        if soft {
            (0..lights.len() as u64).map(|i| LIGHT_SAMPLING_OFFSET + base + i).collect()
        } else {
            Vec::new()
        }
    };
    let streams = |view_stream: u64, light_base: u64| Streams {
        seed: opts.seed,
        view_stream,
        light_streams: light_streams(light_base),
    };

    // Sky level relative to the lamps: the median lit white at the object's foot.
    let foot = V3::new(centre.x, centre.y, 0.0);
    let mut lit_white: Vec<f64> = lights
        .iter()
        .map(|l| {
            let (d, dist) = l.toward(&foot);
            let e = match l {
                LightSource::Point { intensity, .. } => intensity / (dist * dist),
                LightSource::Directional { irradiance, .. } => *irradiance,
            };
            board.albedo_white / std::f64::consts::PI * e * d.z.max(0.0)
        })
        .collect();
    lit_white.sort_by(f64::total_cmp);
    let typical_lit_white = lit_white[lit_white.len() / 2];
    let sky_radiance = opts.ambient * typical_lit_white / board.albedo_white;

    let rendered = render::render(
        &world_object,
        &view,
        &lights,
        true,
        spp_side,
        &streams(STREAM_VIEW_FIXED, STREAM_LIGHTS),
    );
    let sky = rendered.sky.clone().unwrap_or_default();
    let lit: Vec<Vec<f32>> = combine(&rendered, sky_radiance);
    let peak = lit.iter().map(|img| percentile(img, 0.999)).fold(0.0, f64::max);
    if peak.is_nan() || peak <= 0.0 {
        return Err(SynthError::Invalid(
            "no light reaches the visible scene: every lights/ image is black".into(),
        ));
    }
    let exposure = PEAK_LIT / peak;
    let exposure_ground = GROUND_WHITE / board.albedo_white;

    let mkdir = |p: PathBuf| std::fs::create_dir_all(&p).map_err(|source| SynthError::Io { path: p, source });
    for sub in ["lights", "lightcal", "calib", "gt/shadow"] {
        mkdir(dir.join(sub))?;
    }
    let (w, h) = (camera.width, camera.height);
    let out = Writer { w, h, bits: opts.bits, sigma: opts.noise_sigma, seed: opts.seed };
    let names: Vec<String> = image_names(lights.len());
    let mut files = 0;
    let lights_dir = dir.join("lights");
    files += out.batch(
        lit.iter()
            .enumerate()
            .map(|(i, img)| (lights_dir.join(&names[i]), &img[..], exposure, STREAM_LIGHTS + i as u64)),
    )?;
    let cal = render::render(
        &world_pins,
        &view,
        &lights,
        true,
        spp_side,
        &streams(STREAM_VIEW_FIXED, STREAM_LIGHTCAL),
    );
    let mut cal = combine(&cal, sky_radiance);
    let balls = spheres::place_spheres(opts, &board, &view)?;
    let mirror: Vec<spheres::MirrorBall> = balls.iter().map(|b| b.ball).collect();
    if !mirror.is_empty() {
        for (img, l) in cal.iter_mut().zip(&lights) {
            let lamp = spheres::mirrored_lamp(l, &view);
            spheres::render_balls_over(&camera, &mirror, Some(&lamp), img, (1.0 / exposure) as f32);
        }
    }
    let lightcal_dir = dir.join("lightcal");
    files += out.batch(
        cal.iter()
            .enumerate()
            .map(|(i, img)| (lightcal_dir.join(&names[i]), &img[..], exposure, STREAM_LIGHTCAL + i as u64)),
    )?;
    let dark: Vec<f32> = sky.iter().map(|v| v * sky_radiance as f32).collect();
    let fixed_sky = |world: &World| {
        render::render(world, &view, &[], true, spp_sky_side, &streams(STREAM_VIEW_FIXED_SKY, 0))
            .sky
            .unwrap_or_default()
    };
    let (ground, scene) = (fixed_sky(&world_board), fixed_sky(&world_object));
    files += out.batch([
        (dir.join("dark.png"), &dark[..], exposure, STREAM_DARK),
        (dir.join("ground.png"), &ground[..], exposure_ground, STREAM_GROUND),
        (dir.join("scene.png"), &scene[..], exposure_ground, STREAM_SCENE),
    ])?;
    if !mirror.is_empty() {
        let mut ambient = ground.clone();
        spheres::render_balls_over(&camera, &mirror, None, &mut ambient, (1.0 / exposure_ground) as f32);
        let p = lightcal_dir.join(format!("{}.png", crate::capture::SPHERES_IMAGE_STEM));
        files += out.batch([(p, &ambient[..], exposure_ground, STREAM_SPHERES)])?;
    }

    let calib = calib_views(opts, &board, &camera);
    let calib_names = image_names(calib.len());
    let calib_imgs: Vec<Vec<f32>> = calib
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let v = View { camera: camera.clone(), cam_from_board: c.pose };
            let st = streams(STREAM_VIEW_CALIB + k as u64, 0);
            let mut img =
                render::render(&world_calib, &v, &[], true, spp_sky_side, &st).sky.unwrap_or_default();
            harden(opts, k, &v, &board, &mut img);
            img
        })
        .collect();
    let calib_dir = dir.join("calib");
    files += out.batch(calib_imgs.iter().enumerate().map(|(k, img)| {
        (calib_dir.join(&calib_names[k]), &img[..], exposure_ground, STREAM_CALIB + k as u64)
    }))?;

    let gt = render::truth_maps(&world_object, &view, &lights).map_err(|(u, v)| {
        SynthError::Invalid(format!(
            "the lens model cannot be inverted at pixel ({u}, {v}): distortion too strong"
        ))
    })?;
    let gt_dir = dir.join("gt");
    let io = |path: PathBuf| move |source| SynthError::Io { path, source };
    let p = gt_dir.join("depth.exr");
    write_exr(&p, w, h, &["Y"], &[&gt.depth_m]).map_err(io(p.clone()))?;
    let n = (w * h) as usize;
    let chan = |c: usize| -> Vec<f32> { (0..n).map(|i| gt.normal_cam[3 * i + c]).collect() };
    let (nr, ng, nb) = (chan(0), chan(1), chan(2));
    let p = gt_dir.join("normal.exr");
    write_exr(&p, w, h, &["R", "G", "B"], &[&nr, &ng, &nb]).map_err(io(p.clone()))?;
    let p = gt_dir.join("mask.png");
    write_png8_best(&p, w, h, 1, &gt.mask).map_err(io(p.clone()))?;
    for (i, s) in gt.shadow.iter().enumerate() {
        let p = gt_dir.join("shadow").join(&names[i]);
        write_png8_best(&p, w, h, 1, s).map_err(io(p.clone()))?;
    }
    files += 3 + gt.shadow.len();
    let p = gt_dir.join("mesh.obj");
    object.write_obj(&p).map_err(io(p.clone()))?;
    if let Some(m) = &bumps {
        // The known ground both ways: the mesh (board frame) and the empty scene's depth.
        let p = dir.join(GROUND_MESH_FILE);
        m.write_obj(&p).map_err(io(p.clone()))?;
        let empty = render::truth_maps(&world_board, &view, &[])
            .map_err(|(u, v)| SynthError::Invalid(format!("no camera ray at pixel ({u}, {v})")))?;
        let p = dir.join(GROUND_DEPTH_FILE);
        let depth: Vec<f32> = empty.depth_m.iter().map(|&z| if z.is_finite() { z } else { 0.0 }).collect();
        write_exr(&p, w, h, &["Z"], &[&depth]).map_err(io(p.clone()))?;
        files += 2;
    }

    let bound = BoundSphere { center: [centre.x, centre.y, centre.z], radius };
    let mut truth = truth_json(
        opts,
        &board,
        &view,
        &object,
        &bound,
        &pins,
        &placed,
        &lights,
        &calib,
        exposure,
        exposure_ground,
        sky_radiance,
        typical_lit_white,
    );
    if !balls.is_empty() && !opts.given_lights {
        truth["capture_toml"]["lights_method"] = serde_json::json!("spheres");
        truth["mirror_spheres"] = serde_json::json!(balls
            .iter()
            .map(|b| serde_json::json!({
                "at_board": b.at,
                "radius_m": b.ball.radius_m,
                "centre_cam": [b.ball.centre_cam.x, b.ball.centre_cam.y, b.ball.centre_cam.z],
            }))
            .collect::<Vec<_>>());
    }
    let p = gt_dir.join("truth.json");
    let text = serde_json::to_string_pretty(&truth).map_err(|e| SynthError::Invalid(e.to_string()))?;
    crate::io::write_atomic(&p, text.as_bytes()).map_err(io(p.clone()))?;

    let cfg = capture_config(opts, &view, &bound, &pins, &lights, &balls);
    let p = dir.join("capture.toml");
    let material = opts.object_material();
    let mut finish = String::new();
    if material.texture != Texture::None {
        finish += &format!(", texture {}", material.texture.name());
    }
    if material.gloss != 0.0 {
        finish += &format!(", gloss {}", material.gloss);
    }
    let text = format!(
        "# Synthetic capture rendered by `umbra synth` (scene {}, seed {}{finish}); truth in gt/.\n{}",
        opts.scene.name(),
        opts.seed,
        cfg.to_toml()
    );
    crate::io::write_atomic(&p, text.as_bytes()).map_err(io(p.clone()))?;
    Ok(SynthSummary { files, triangles: object.triangles.len(), exposure_lights: exposure })
}

/// The bumpy ground's mesh in a capture (`--ground-bumps`), board frame, metres.
pub const GROUND_MESH_FILE: &str = "ground.obj";
/// The bumpy ground's camera z-depth of the empty scene (`--ground-bumps`), metres.
pub const GROUND_DEPTH_FILE: &str = "ground_depth.exr";

fn check_options(o: &SynthOptions) -> Result<(), SynthError> {
    let bad = |m: String| Err(SynthError::Invalid(m));
    if !(o.ground_bumps_mm.is_finite() && (0.0..=50.0).contains(&o.ground_bumps_mm)) {
        return bad(format!("ground bumps {} mm: must be in [0, 50]", o.ground_bumps_mm));
    }
    if o.width < 16 || o.height < 16 || o.width > 16384 || o.height > 16384 {
        return bad(format!("image size {} x {}: each side must be 16..16384 pixels", o.width, o.height));
    }
    if o.lights == 0 || o.lights > 10_000 {
        return bad(format!("{} lights: need 1..10000", o.lights));
    }
    if o.bits != 8 && o.bits != 16 {
        return bad(format!("{} bits: use 8 or 16", o.bits));
    }
    if !(o.noise_sigma.is_finite() && o.noise_sigma >= 0.0) {
        return bad(format!("noise sigma {}: must be >= 0", o.noise_sigma));
    }
    if !(o.ambient.is_finite() && o.ambient >= 0.0) {
        return bad(format!("ambient {}: must be >= 0", o.ambient));
    }
    let [e0, e1] = o.light_elevation_deg;
    if !(e0.is_finite() && e1.is_finite() && e0 > 0.0 && e0 <= e1 && e1 < 90.0) {
        return bad(format!("light elevations {e0}..{e1} deg: need 0 < low <= high < 90"));
    }
    let [d0, d1] = o.light_distance_m;
    if !(d0.is_finite() && d1.is_finite() && d0 > 0.0 && d0 <= d1 && d1 <= 1e4) {
        return bad(format!("light distances {d0}..{d1} m: need 0 < near <= far <= 10 km"));
    }
    if !(o.light_radius.is_finite() && o.light_radius >= 0.0 && o.light_radius < d0) {
        return bad(format!("light radius {} m: must be in [0, {d0})", o.light_radius));
    }
    if !(o.calib_blur_px.is_finite() && (0.0..=100.0).contains(&o.calib_blur_px)) {
        return bad(format!("calib blur {} px: must be in [0, 100]", o.calib_blur_px));
    }
    if !(o.calib_occluder_px.is_finite() && o.calib_occluder_px >= 0.0) {
        return bad(format!("calib occluder radius {} px: must be >= 0", o.calib_occluder_px));
    }
    if o.distortion.iter().any(|d| !d.is_finite()) {
        return bad("distortion coefficients must be finite".into());
    }
    if !(o.sphere_radius_m.is_finite() && o.sphere_radius_m > 0.0 && o.sphere_radius_m <= 0.5) {
        return bad(format!("mirror ball radius {} m: must be in (0, 0.5]", o.sphere_radius_m));
    }
    if o.spheres > 16 {
        return bad(format!("{} mirror balls: at most 16", o.spheres));
    }
    if !(o.gloss.is_finite() && o.gloss >= 0.0) {
        return bad(format!("gloss {}: must be >= 0", o.gloss));
    }
    if o.calib_views > 1000 || o.spp == 0 || o.spp_ambient == 0 {
        return bad("calib views must be <= 1000 and samples per pixel >= 1".into());
    }
    Ok(())
}

/// Samples per pixel to the side of the stratification grid.
fn side(spp: u32) -> u32 {
    ((spp as f64).sqrt().round() as u32).max(1)
}

/// rig-chair's intrinsics scaled to the image width (its principal point sits 2.5 px right
/// and 2 px up of the centre at 512 px).
fn camera_model(o: &SynthOptions) -> CameraModel {
    let k = o.width as f64 / 512.0;
    CameraModel {
        width: o.width,
        height: o.height,
        fx: FX_AT_512 * k,
        fy: FX_AT_512 * k,
        cx: (o.width as f64 - 1.0) / 2.0 + 2.5 * k,
        cy: (o.height as f64 - 1.0) / 2.0 - 2.0 * k,
        dist: o.distortion,
    }
}

/// Every pixel centre's ray must exist (the lens model must be invertible on the image).
fn check_lens(c: &CameraModel) -> Result<(), SynthError> {
    let (w, h) = (c.width, c.height);
    for &(u, v) in &[
        (0, 0),
        (w - 1, 0),
        (0, h - 1),
        (w - 1, h - 1),
        (w / 2, 0),
        (0, h / 2),
        (w - 1, h / 2),
        (w / 2, h - 1),
    ] {
        if c.pixel_ray(u as f64, v as f64).is_none() {
            return Err(SynthError::Invalid(format!(
                "distortion {:?}: the lens model cannot be inverted at pixel ({u}, {v})",
                c.dist
            )));
        }
    }
    Ok(())
}

/// Unit vector at `elevation` above the xy plane and `azimuth` from +x toward +y, degrees.
fn spherical(elevation_deg: f64, azimuth_deg: f64) -> V3 {
    let (el, az) = (elevation_deg.to_radians(), azimuth_deg.to_radians());
    V3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
}

/// The pose of a camera at `c` looking at `target`, with `up` pointing up in the image (image
/// y = down is the negative of `up` projected off the axis), then turned by `roll` about the
/// optical axis.
pub fn look_at(c: &V3, target: &V3, up: &V3, roll: f64) -> Pose {
    let f = (target - c).normalize();
    let y0 = -(up - f * up.dot(&f)).normalize();
    let x0 = y0.cross(&f);
    let (s, co) = roll.sin_cos();
    let x = x0 * co + y0 * s;
    let y = y0 * co - x0 * s;
    let r = [[x.x, x.y, x.z], [y.x, y.y, y.z], [f.x, f.y, f.z]];
    let rot = nalgebra::Matrix3::new(x.x, x.y, x.z, y.x, y.y, y.z, f.x, f.y, f.z);
    let t = -(rot * c);
    pose_from_rt(&r, &[t.x, t.y, t.z])
}

/// rig-chair's pins: on the inner corners (0, 0), (nx-1, 0) and (nx-1, ny-1).
fn pin_feet(b: &BoardLayout) -> Vec<[f64; 2]> {
    let [nx, ny] = b.inner_corners;
    [(0, 0), (nx - 1, 0), (nx - 1, ny - 1)]
        .iter()
        .map(|&(i, j)| {
            let c = b.corner(i, j);
            [c.x, c.y]
        })
        .collect()
}

fn projects_inside(view: &View, p_board: &V3, border: f64) -> bool {
    let p_cam = view.cam_from_board * Point3::from(*p_board);
    view.camera.project(&p_cam).is_some_and(|q: Vector2<f64>| {
        q.x >= border
            && q.y >= border
            && q.x <= view.camera.width as f64 - 1.0 - border
            && q.y <= view.camera.height as f64 - 1.0 - border
    })
}

/// True when the whole paper (sampled along its edges) projects inside the image.
fn paper_fits(board: &BoardLayout, view: &View, border: f64) -> bool {
    let [x0, x1, y0, y1] = board.paper_rect();
    let k = 32;
    (0..=k).all(|i| {
        let f = i as f64 / k as f64;
        let (x, y) = (x0 + (x1 - x0) * f, y0 + (y1 - y0) * f);
        [V3::new(x, y0, 0.0), V3::new(x, y1, 0.0), V3::new(x0, y, 0.0), V3::new(x1, y, 0.0)]
            .iter()
            .all(|p| projects_inside(view, p, border))
    })
}

/// `direct_i + L_sky * sky` for each light.
fn combine(r: &Rendered, sky_radiance: f64) -> Vec<Vec<f32>> {
    let s = sky_radiance as f32;
    r.direct
        .iter()
        .map(|d| match &r.sky {
            Some(sky) => d.iter().zip(sky).map(|(a, b)| a + s * b).collect(),
            None => d.clone(),
        })
        .collect()
}

/// The `q` quantile of the values (nearest rank).
fn percentile(v: &[f32], q: f64) -> f64 {
    let mut s: Vec<f32> = v.to_vec();
    s.sort_by(f32::total_cmp);
    s.get(((s.len().saturating_sub(1)) as f64 * q).round() as usize).copied().unwrap_or(0.0) as f64
}

/// `000.png`, `001.png`, ... (at least three digits, so names sort the same either way).
fn image_names(n: usize) -> Vec<String> {
    let digits = n.saturating_sub(1).to_string().len().max(3);
    (0..n).map(|i| format!("{i:0digits$}.png")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_is_a_proper_rotation_facing_the_target() {
        let c = V3::new(0.02, -0.26, 0.32);
        let target = V3::new(0.08, 0.05, 0.0);
        let pose = look_at(&c, &target, &V3::z(), 0.3);
        let m = pose.rotation.to_rotation_matrix().into_inner();
        assert!((m.determinant() - 1.0).abs() < 1e-12);
        let p = pose * Point3::from(target);
        assert!(p.x.abs() < 1e-12 && p.y.abs() < 1e-12 && p.z > 0.0);
        assert!((pose * Point3::from(c)).coords.norm() < 1e-12);
    }

    #[test]
    fn names_sort_naturally_and_lexically() {
        assert_eq!(image_names(3), ["000.png", "001.png", "002.png"]);
        assert_eq!(image_names(1001)[1000], "1000.png");
    }
}
