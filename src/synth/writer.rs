//! What the synthetic rig writes besides rendering: photos encoded with noise and
//! quantisation ([`Writer`]), the `capture.toml` config and `gt/truth.json`.

use serde_json::json;

use crate::capture::config::{
    BoardSpec, CameraSpec, CaptureConfig, Encoding, Frame, GroundKind, GroundSpec, LightKind, LightMethod,
    LightsSpec, ObjectSpec, PinSpec, SphereSpec,
};
use crate::capture::image_io::{linear_to_srgb, write_png16_best};
use crate::capture::truth::{GroundTruth, PoseTruth};
use crate::geom::pose_to_rt;

use super::calib_views::CalibView;
use super::lights::PlacedLight;
use super::*;

/// Encodes linear images into photos.
pub(super) struct Writer {
    pub(super) w: u32,
    pub(super) h: u32,
    pub(super) bits: u8,
    pub(super) sigma: f64,
    pub(super) seed: u64,
}

impl Writer {
    /// Writes photos in parallel (noise and PNG encoding); returns how many.
    pub(super) fn batch<'a>(
        &self,
        jobs: impl IntoIterator<Item = (PathBuf, &'a [f32], f64, u64)>,
    ) -> Result<usize, SynthError> {
        use rayon::prelude::*;
        let jobs: Vec<_> = jobs.into_iter().collect();
        jobs.par_iter().map(|(p, img, e, s)| self.photo(p, img, *e, *s)).collect::<Result<Vec<()>, _>>()?;
        Ok(jobs.len())
    }

    fn photo(&self, path: &Path, linear: &[f32], exposure: f64, stream: u64) -> Result<(), SynthError> {
        let max = if self.bits == 16 { 65535.0 } else { 255.0 };
        let sigma = self.sigma * max / 255.0;
        let values: Vec<f64> = linear
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let x = max * linear_to_srgb((exposure * v as f64) as f32) as f64;
                let noise = if sigma > 0.0 {
                    sigma * render::Rng::new(self.seed, stream, i as u64).gaussian()
                } else {
                    0.0
                };
                (x + noise).round().clamp(0.0, max)
            })
            .collect();
        let res = if self.bits == 16 {
            let d: Vec<u16> = values.iter().map(|&v| v as u16).collect();
            write_png16_best(path, self.w, self.h, 1, &d)
        } else {
            let d: Vec<u8> = values.iter().map(|&v| v as u8).collect();
            write_png8_best(path, self.w, self.h, 1, &d)
        };
        res.map_err(|source| SynthError::Io { path: path.to_path_buf(), source })
    }
}

/// Largest error of project(pixel_ray(u, v)) against (u, v) on a grid of pixels.
fn lens_round_trip_px(c: &CameraModel) -> f64 {
    let mut worst = 0.0f64;
    for v in (0..c.height).step_by(7) {
        for u in (0..c.width).step_by(7) {
            if let Some(q) = c.pixel_ray(u as f64, v as f64).and_then(|r| c.project(&Point3::from(r))) {
                worst = worst.max((q - Vector2::new(u as f64, v as f64)).norm());
            }
        }
    }
    worst
}

pub(super) fn capture_config(
    o: &SynthOptions,
    view: &View,
    bound: &BoundSphere,
    pins: &[PinTruth],
    lights: &[LightSource],
    balls: &[super::spheres::PlacedBall],
) -> CaptureConfig {
    let c = &view.camera;
    let camera = o.given_camera.then_some(CameraSpec {
        width: c.width,
        height: c.height,
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
        dist: c.dist,
    });
    let cam_lights = lights_camera(view, lights);
    let kind = if o.directional { LightKind::Directional } else { LightKind::Point };
    let lights = LightsSpec {
        kind,
        method: if o.given_lights {
            LightMethod::Given
        } else if balls.is_empty() {
            LightMethod::Pins
        } else {
            LightMethod::Spheres
        },
        frame: Frame::Camera,
        positions: (o.given_lights && !o.directional).then(|| cam_lights.clone()),
        directions: (o.given_lights && o.directional).then_some(cam_lights),
        pins: pins.iter().map(PinSpec::from).collect(),
        spheres: if o.given_lights {
            Vec::new()
        } else {
            balls
                .iter()
                .map(|b| SphereSpec {
                    radius_m: Some(b.ball.radius_m),
                    centre_px: None,
                    radius_px: None,
                    at: Some(b.at),
                })
                .collect()
        },
        groups: None,
    };
    CaptureConfig {
        encoding: Encoding::Srgb,
        board: Some(BoardSpec { inner_corners: [9, 6], square: 0.02 }),
        camera,
        lights,
        object: Some(ObjectSpec { center: bound.center, radius: bound.radius }),
        ground: GroundSpec {
            kind: if o.ground_bumps_mm > 0.0 { GroundKind::Mesh } else { GroundKind::Board },
            file: (o.ground_bumps_mm > 0.0).then(|| super::GROUND_MESH_FILE.into()),
            r: None,
            t: None,
        },
    }
}

fn lights_camera(view: &View, lights: &[LightSource]) -> Vec<[f64; 3]> {
    lights
        .iter()
        .map(|l| {
            let v = match l {
                LightSource::Point { pos, .. } => (view.cam_from_board * Point3::from(*pos)).coords,
                LightSource::Directional { dir, .. } => view.cam_from_board.rotation * dir,
            };
            [v.x, v.y, v.z]
        })
        .collect()
}

pub(super) fn truth_json(
    o: &SynthOptions,
    board: &BoardLayout,
    view: &View,
    object: &Mesh,
    bound: &BoundSphere,
    pins: &[PinTruth],
    placed: &[PlacedLight],
    lights: &[LightSource],
    calib: &[CalibView],
    exposure: f64,
    exposure_ground: f64,
    sky_radiance: f64,
    typical_lit_white: f64,
) -> serde_json::Value {
    let c = &view.camera;
    let (r, t) = pose_to_rt(&view.cam_from_board);
    let lights_board: Vec<[f64; 3]> = lights
        .iter()
        .map(|l| match l {
            LightSource::Point { pos, .. } => [pos.x, pos.y, pos.z],
            LightSource::Directional { dir, .. } => [dir.x, dir.y, dir.z],
        })
        .collect();
    let truth = GroundTruth {
        k: [[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]],
        dist: c.dist,
        width: c.width,
        height: c.height,
        r: Some(r),
        t: Some(t),
        lights_camera: lights_camera(view, lights),
        lights_board: Some(lights_board),
        light_kind: if o.directional { LightKind::Directional } else { LightKind::Point },
        pins: pins.to_vec(),
        object_bound: Some(bound.clone()),
        calib_poses: Some(
            calib
                .iter()
                .map(|v| {
                    let (r, t) = pose_to_rt(&v.pose);
                    PoseTruth { r, t }
                })
                .collect(),
        ),
    };
    let mut j = serde_json::to_value(&truth).unwrap_or_default();
    let names = image_names(calib.len());
    if let Some(poses) = j.get_mut("calib_poses").and_then(|p| p.as_array_mut()) {
        for (k, p) in poses.iter_mut().enumerate() {
            if let Some(m) = p.as_object_mut() {
                m.insert("file".into(), json!(format!("calib/{}", names[k])));
                m.insert("distance_m".into(), json!(calib[k].distance));
                m.insert("tilt_deg".into(), json!(calib[k].tilt_deg));
                m.insert("roll_deg".into(), json!(calib[k].roll_deg));
            }
        }
    }
    let cam_centre = view.cam_from_board.inverse().translation.vector;
    let (lo, hi) = object.bounds().unwrap_or_default();
    let [nx, ny] = board.inner_corners;
    let extra = json!({
        "camera_centre_board": [cam_centre.x, cam_centre.y, cam_centre.z],
        "board": {
            "inner_corners": board.inner_corners,
            "square": board.square,
            "margin": board.margin,
            "square_rule": format!(
                "square (a,b) = [a*s,(a+1)*s] x [b*s,(b+1)*s], a=-1..{}, b=-1..{}, black iff a+b even; origin = inner corner next to the black corner square (-1,-1)",
                nx - 1, ny - 1),
            "albedo_black": board.albedo_black,
            "albedo_white": board.albedo_white,
            "albedo_margin": board.albedo_margin,
            "table_albedo": board.albedo_table,
        },
        "objects": [{
            "type": o.scene.name(),
            "bbox_min": lo,
            "bbox_max": hi,
            "vertices": object.positions.len(),
            "faces": object.triangles.len(),
            "albedo": scenes::OBJECT_ALBEDO,
        }],
        "object_albedo": [scenes::OBJECT_ALBEDO],
        "pin_albedo": scenes::PIN_ALBEDO,
        "lights_info": placed.iter().map(|l| json!({
            "distance_from_object_centre": l.distance,
            "elevation_deg": l.elevation_deg,
            "azimuth_deg": l.azimuth_deg,
        })).collect::<Vec<_>>(),
        "pin_tip_shadows_usable": placed.iter().map(|l| l.usable_pins).collect::<Vec<_>>(),
        "lights_rotated_for_pins_deg": placed.iter().map(|l| l.rotated_deg).collect::<Vec<_>>(),
        "radiometry": {
            "light_intensity_W_per_sr": LIGHT_INTENSITY,
            "directional_irradiance": "intensity / distance^2 of the light's placement",
            "light_radius_m": o.light_radius,
            "exposure_lights": exposure,
            "ambient": "uniform sky with occlusion (radiance ambient_radiance, x exposure_lights) in lights/, lightcal/, dark",
            "ambient_radiance": sky_radiance,
            "ambient_fraction": o.ambient,
            "typical_lit_white": typical_lit_white * exposure,
            "exposure_ground_calib": exposure_ground,
            "ground_calib_light": "uniform sky with occlusion, radiance 1 (x exposure_ground_calib), no lamp",
            "pixel_value": if o.bits == 16 {
                "16-bit = clip(round(65535*srgb(exposure*radiance) + N(0, sigma*257)))"
            } else {
                "8-bit = clip(round(255*srgb(exposure*radiance) + N(0, sigma)))"
            },
            "noise_sigma_8bit": o.noise_sigma,
        },
        "images": {"format": "png", "bits": o.bits, "channels": "greyscale (1 channel)", "encoding": "srgb"},
        "lens": {
            "model": if c.is_pinhole() { "pinhole, no distortion" } else { "opencv5 (k1 k2 p1 p2 k3)" },
            "method": "each sample's ray is the Newton inverse of the distortion at the sample position",
            "undistort_roundtrip_max_px": lens_round_trip_px(c),
        },
        "gt_files": {
            "depth.exr": "float32, one channel 'Y': camera z-depth in metres, every pixel (one ray through the pixel centre's ideal point)",
            "normal.exr": "float32, channels R,G,B = x,y,z of the unit normal in the OpenCV camera frame, oriented toward the camera",
            "mask.png": "255 where an object is seen",
            "shadow/NNN.png": "255 where the seen point is unoccluded toward light NNN and faces it (n.l > 0)",
            "mesh.obj": "all objects, board frame, metres, outward winding",
        },
        "render": {
            "renderer": concat!("umbra synth ", env!("CARGO_PKG_VERSION"), " (CPU ray tracer, f64, BVH)"),
            "integrator": "direct light + sky occlusion, no interreflection",
            "spp_lights": side(o.spp).pow(2),
            "spp_ambient_ground_calib": side(o.spp_ambient).pow(2),
            "sampler": "stratified (jittered grid)",
            "rfilter": "box",
            "materials": "Lambertian; objects and pins two-sided; face normals (flat triangles)",
        },
        "scene_config": {
            "name": o.scene.name(),
            "seed": o.seed,
            "image": {"width": c.width, "height": c.height, "format": "png", "bits": o.bits},
            "camera": {
                "fx": c.fx, "cx": c.cx, "cy": c.cy, "dist": c.dist,
                "elevation_deg": CAMERA_ELEVATION_DEG, "azimuth_deg": CAMERA_AZIMUTH_DEG,
                "distance": CAMERA_DISTANCE_M, "target_z": CAMERA_TARGET_Z_M, "roll_deg": CAMERA_ROLL_DEG,
            },
            "lights": {
                "count": o.lights,
                "kind": if o.directional { "directional" } else { "point" },
                "elevation_deg": o.light_elevation_deg,
                "distance": o.light_distance_m,
                "azimuth_offset_deg": LIGHT_AZIMUTH_OFFSET_DEG,
                "azimuth_jitter_deg": LIGHT_AZIMUTH_JITTER_DEG,
                "distance_jitter": LIGHT_DISTANCE_JITTER_M,
            },
            "calib": {"count": o.calib_views},
            "capture_toml": {"camera": o.given_camera, "lights_method": if o.given_lights { "given" } else { "pins" }, "given_frame": "camera"},
            "exposure": {"peak": PEAK_LIT, "ambient_fraction": o.ambient, "ground_white": GROUND_WHITE, "noise_sigma_8bit": o.noise_sigma},
        },
    });
    // Only when set, so the truth of every capture made without them stays as it was.
    if o.calib_blur_px > 0.0 || o.calib_occluder_px > 0.0 {
        if let Some(c) = j.pointer_mut("/scene_config/calib").and_then(|c| c.as_object_mut()) {
            c.insert("blur_sigma_px".into(), json!(o.calib_blur_px));
            c.insert("occluder_radius_px".into(), json!(o.calib_occluder_px));
        }
    }
    // The bumpy table of `--ground-bumps` (only then, as above): `ground.obj` is the very mesh
    // rendered, so the truth of the ground is that file; the height field's parameters beside it.
    if o.ground_bumps_mm > 0.0 {
        if let Some(m) = j.as_object_mut() {
            m.insert(
                "ground".into(),
                json!({
                    "kind": "mesh",
                    "file": super::GROUND_MESH_FILE,
                    "depth_file": super::GROUND_DEPTH_FILE,
                    "bump_height_m": o.ground_bumps_mm * 1e-3,
                    "seed": o.seed,
                    "ramp_m": scenes::BUMP_RAMP_M,
                    "reach_m": scenes::BUMP_REACH_M,
                    "skirt_m": scenes::BUMP_SKIRT_M,
                    "model": "board-frame height field z = bump_height_m * f(x, y) * window(x, y): f six sines of random direction, wavelength 40-90 mm and phase (seed), scaled into [0, 1]; window 0 over the printed squares and under the object's foot, rising over ramp_m, back to 0 over the last ramp_m of the squares plus reach_m; flat out to skirt_m",
                }),
            );
        }
    }
    if let (Some(m), serde_json::Value::Object(e)) = (j.as_object_mut(), extra) {
        m.extend(e);
        let material = o.object_material();
        if !material.is_plain() {
            m.insert("object_material".into(), material_json(&material, scenes::OBJECT_ALBEDO));
            if let Some(r) = m.get_mut("render").and_then(|r| r.as_object_mut()) {
                r.insert(
                    "materials".into(),
                    json!("object: see object_material; board, table and pins Lambertian; objects and pins two-sided; face normals (flat triangles)"),
                );
            }
        }
    }
    j
}

/// `object_material` of `gt/truth.json`: the object's texture and gloss, for base albedo
/// `albedo` (written only when the object is not uniform Lambertian).
fn material_json(m: &ObjectMaterial, albedo: f64) -> serde_json::Value {
    let texture = match m.texture {
        Texture::None => json!({"kind": "none"}),
        Texture::Mottled => json!({
            "kind": "mottled",
            "rule": "albedo(p) = albedo * m(p), m(p) = lo + (hi - lo) * (1 + sum_i weight_i * sin(2 pi (unit(dir_i) . p) / wavelength_i + phase_i)) / 2, p the board-frame point in metres",
            "range": render::MOTTLED_RANGE,
            "terms": render::MOTTLED_TERMS.iter().map(|(d, wavelength, phase, weight)| json!({
                "dir": d, "wavelength_m": wavelength, "phase": phase, "weight": weight,
            })).collect::<Vec<_>>(),
        }),
    };
    json!({
        "applies_to": "object triangles only (board, table and pins stay uniform Lambertian)",
        "texture": texture,
        "albedo_base": albedo,
        "albedo_mean": m.mean_albedo(albedo),
        "gloss": m.gloss,
        "brdf": "albedo(p) / pi + gloss * albedo_mean * (e + 8) / (8 pi) * max(0, n.h)^e, h = normalize(l + v), l toward the light sample, v toward the camera; lamp terms only, the sky term is diffuse",
        "blinn_exponent": render::BLINN_EXPONENT,
        "specular_weight": m.gloss * m.mean_albedo(albedo),
    })
}
