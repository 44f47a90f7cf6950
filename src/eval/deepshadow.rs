//! Importer for the DeepShadow dataset (Karnieli et al., ECCV 2022): one scene folder becomes a
//! capture folder (`docs/capture-format.md`) with `gt/`.
//!
//! A scene holds `params.json` (`focal_length`, px), `all_object_lights.txt` (`<name> x y z`
//! per image: the point light in DeepShadow's world frame), and in `0/`: `<name>_img.png`,
//! `<name>_shadow1.png` (255 lit, 0 shadow, anti-aliased between), `<prefix>_depth.exr`
//! (camera z-depth in R G B), `<prefix>_normal.png` (RGB = (n + 1) / 2, OpenGL camera frame:
//! x right, y up, z toward the viewer) and `<prefix>_silhouette.png`.
//!
//! World to camera. DeepShadow's code (`utils.get_camera_extrinsics`) places the camera at
//! world (0, 0, 1) looking down -z with image y along -y, i.e.
//!
//! ```text
//! X_cam = diag(1, -1, -1) X_world + (0, 0, 1)      (OpenCV camera frame)
//! ```
//!
//! and the depths (7.5 to 8.8) are in the same units: the object sits at world z = -6.5 to -7.8
//! and every light (world z 1.7 to 11) lies behind the camera plane, which is why DeepShadow
//! reverses its scan order for them. This is verified, not assumed: casting rays from the
//! back-projected true depth toward the converted lights (with attached shadows from the true
//! normals) reproduces the given shadow masks on 97.6 % (cactus) and 96.0 % (sine_surface) of
//! the pixels, mean over the lights ([`cast_shadows`], test `tests/eval_deepshadow.rs`); lights
//! taken as camera-frame positions give 47 %, y left unflipped 67 to 78 %. Moving the
//! camera along world z (`h - z` for h = 1, 1.5, 2, 3, 4) peaks at h = 1 to 1.5, so the frame
//! and the units are DeepShadow's own; the depths are used as metres.
//!
//! Masks: `*_shadow1.png` is 255 where lit (the inverted reading agrees on 2 to 4 % only), the
//! capture format's convention, so it is copied as grey values.
//!
//! Principal point: Blender puts the optical axis through the centre of the sensor, which in
//! OpenCV's convention (top-left pixel centre at (0, 0)) is `((W - 1) / 2, (H - 1) / 2)`;
//! DeepShadow's and ShadowNeuS's code use `W / 2`. The data cannot tell them apart (shadow
//! agreement equal to 1e-4 for both; half a pixel turns rays by 0.16 degrees), so the importer
//! follows the renderer's convention: `(W - 1) / 2`.

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::metrics::{depth_valid, Map, NormalMap};
use super::{read_depth, EvalError};
use crate::capture::config::{
    CameraSpec, CaptureConfig, Encoding, Frame, GroundKind, GroundSpec, LightKind, LightMethod, LightsSpec,
    ObjectSpec,
};
use crate::capture::{image_io, GroundTruth};
use crate::geom::{natural_cmp, CameraModel};

/// One DeepShadow scene, as read from its folder.
#[derive(Clone, Debug, PartialEq)]
pub struct DeepShadowScene {
    /// The scene folder.
    pub root: PathBuf,
    /// Image names in natural order (the order of the capture's `lights/`).
    pub names: Vec<String>,
    /// Light positions, DeepShadow world frame, in `names` order.
    pub lights_world: Vec<[f64; 3]>,
    /// Focal length, px.
    pub focal_px: f64,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// `0/<prefix>_depth.exr`.
    pub depth: PathBuf,
    /// `0/<prefix>_normal.png`.
    pub normal: PathBuf,
    /// `0/<prefix>_silhouette.png`.
    pub silhouette: PathBuf,
}

/// Where the principal point goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PrincipalPoint {
    /// `((W - 1) / 2, (H - 1) / 2)`: the sensor centre in OpenCV's pixel convention.
    PixelCentre,
    /// `(W / 2, H / 2)`, as DeepShadow's code writes it.
    HalfSize,
}

/// DeepShadow world frame to OpenCV camera frame (see the module doc).
pub fn world_to_camera(p: [f64; 3]) -> [f64; 3] {
    [p[0], -p[1], 1.0 - p[2]]
}

fn bad(path: &Path, msg: impl Into<String>) -> EvalError {
    EvalError::BadFile { path: path.to_path_buf(), msg: msg.into() }
}

fn read_text(path: &Path) -> Result<String, EvalError> {
    std::fs::read_to_string(path).map_err(|source| EvalError::Io { path: path.to_path_buf(), source })
}

impl DeepShadowScene {
    /// Reads a scene folder and checks that every file it names exists.
    pub fn read(root: &Path) -> Result<Self, EvalError> {
        let params_path = root.join("params.json");
        let params: serde_json::Value =
            serde_json::from_str(&read_text(&params_path)?).map_err(|e| bad(&params_path, e.to_string()))?;
        let focal_px = params
            .get("focal_length")
            .and_then(serde_json::Value::as_f64)
            .filter(|f| f.is_finite() && *f > 0.0)
            .ok_or_else(|| bad(&params_path, "needs a positive `focal_length`"))?;
        let lights_path = root.join("all_object_lights.txt");
        let mut entries: Vec<(String, [f64; 3])> = Vec::new();
        for (ln, line) in read_text(&lights_path)?.lines().enumerate() {
            let f: Vec<&str> = line.split_whitespace().collect();
            if f.is_empty() {
                continue;
            }
            let xyz: Option<Vec<f64>> =
                f.get(1..4).map(|s| s.iter().filter_map(|v| v.parse().ok()).collect());
            match (f.len(), xyz) {
                (4, Some(v)) if v.len() == 3 && v.iter().all(|x: &f64| x.is_finite()) => {
                    entries.push((f[0].to_string(), [v[0], v[1], v[2]]))
                }
                _ => return Err(bad(&lights_path, format!("line {}: expected `<name> x y z`", ln + 1))),
            }
        }
        if entries.is_empty() {
            return Err(bad(&lights_path, "lists no images"));
        }
        entries.sort_by(|a, b| natural_cmp(&a.0, &b.0));
        let img_dir = root.join("0");
        for (name, _) in &entries {
            for suffix in ["_img.png", "_shadow1.png"] {
                let p = img_dir.join(format!("{name}{suffix}"));
                if !p.is_file() {
                    return Err(bad(&p, "not found (named in all_object_lights.txt)"));
                }
            }
        }
        let depth = find_suffix(&img_dir, "_depth.exr")?;
        let prefix = depth
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_suffix("_depth.exr"))
            .unwrap_or_default()
            .to_string();
        let normal = img_dir.join(format!("{prefix}_normal.png"));
        let silhouette = img_dir.join(format!("{prefix}_silhouette.png"));
        for p in [&normal, &silhouette] {
            if !p.is_file() {
                return Err(bad(p, "not found"));
            }
        }
        let first = img_dir.join(format!("{}_img.png", entries[0].0));
        let (width, height) = image_io::image_size(&first)?;
        Ok(DeepShadowScene {
            root: root.to_path_buf(),
            names: entries.iter().map(|e| e.0.clone()).collect(),
            lights_world: entries.iter().map(|e| e.1).collect(),
            focal_px,
            width,
            height,
            depth,
            normal,
            silhouette,
        })
    }

    /// The camera, with the principal point placed as `pp` says.
    pub fn camera(&self, pp: PrincipalPoint) -> CameraModel {
        let (w, h) = (self.width as f64, self.height as f64);
        let (cx, cy) = match pp {
            PrincipalPoint::PixelCentre => ((w - 1.0) / 2.0, (h - 1.0) / 2.0),
            PrincipalPoint::HalfSize => (w / 2.0, h / 2.0),
        };
        CameraModel::pinhole(self.width, self.height, self.focal_px, self.focal_px, cx, cy)
    }

    /// Light positions in the camera frame.
    pub fn lights_camera(&self) -> Vec<[f64; 3]> {
        self.lights_world.iter().map(|p| world_to_camera(*p)).collect()
    }

    /// `0/<name>_img.png`.
    pub fn image(&self, i: usize) -> PathBuf {
        self.root.join("0").join(format!("{}_img.png", self.names[i]))
    }

    /// `0/<name>_shadow1.png`.
    pub fn shadow(&self, i: usize) -> PathBuf {
        self.root.join("0").join(format!("{}_shadow1.png", self.names[i]))
    }

    /// The true depth (first channel of the RGB EXR).
    pub fn read_depth(&self) -> Result<Map, EvalError> {
        read_depth(&self.depth)
    }

    /// The true normals in the OpenCV camera frame (zero where the png holds no unit vector).
    pub fn read_normals(&self) -> Result<NormalMap, EvalError> {
        let img = image_io::load_linear(&self.normal, Encoding::Linear)?;
        if img.channels != 3 {
            return Err(bad(&self.normal, "expected an RGB normal map"));
        }
        let data = img
            .data
            .chunks(3)
            .map(|c| {
                // Decode (n + 1) / 2, then OpenGL camera (y up, z toward the viewer) -> OpenCV
                // (y down, z forward): flip y and z.
                let v = Vector3::new(2.0 * c[0] - 1.0, -(2.0 * c[1] - 1.0), -(2.0 * c[2] - 1.0));
                let len = v.norm();
                if len > 0.5 {
                    [v.x / len, v.y / len, v.z / len]
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        Ok(NormalMap { width: img.width, height: img.height, data })
    }

    /// A given shadow mask as values in [0, 1], 1 = lit.
    pub fn read_shadow(&self, i: usize) -> Result<Map, EvalError> {
        super::read_mask(&self.shadow(i))
    }
}

fn find_suffix(dir: &Path, suffix: &str) -> Result<PathBuf, EvalError> {
    let rd = std::fs::read_dir(dir).map_err(|source| EvalError::Io { path: dir.to_path_buf(), source })?;
    let mut found: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.ends_with(suffix)))
        .collect();
    found.sort();
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => Err(bad(dir, format!("no *{suffix} file"))),
        _ => Err(bad(dir, format!("more than one *{suffix} file"))),
    }
}

/// Settings of the depth-map shadow test.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CastOptions {
    /// March step, in pixel footprints at the start point's depth.
    pub step_px: f64,
    /// Skip this many pixel footprints next to the start point (its own surface).
    pub start_px: f64,
    /// A sample is occluded when it lies this many pixel footprints behind the depth map.
    pub bias_px: f64,
}

impl Default for CastOptions {
    fn default() -> Self {
        // Measured on the two fixture scenes (mean agreement over all lights): bias 0.25 px
        // gives 0.976 / 0.960 (cactus / sine_surface), 0.5 px 0.973 / 0.956, 2 px 0.94 / 0.93
        // (a larger bias lets rays slip under thin occluders); start 1..3 px changes < 0.2 %.
        CastOptions { step_px: 0.5, start_px: 2.0, bias_px: 0.25 }
    }
}

/// Lit (true) or shadowed per pixel, by marching from each pixel's surface point toward the
/// point light `light_cam` and testing the samples against the depth map (a surface hides all
/// behind it). With `normals` (camera frame), a surface turned away from the light is in its
/// own (attached) shadow too, as the renderer's masks record it. Pixels without depth are lit.
pub fn cast_shadows(
    camera: &CameraModel,
    depth: &Map,
    normals: Option<&NormalMap>,
    light_cam: [f64; 3],
    opts: &CastOptions,
) -> Vec<bool> {
    let (w, h) = (depth.width as usize, depth.height as usize);
    let light = Vector3::from(light_cam);
    let depth_at = |p: &Point3<f64>| -> Option<f64> {
        let uv = camera.project(p)?;
        let (u, v) = (uv.x.round(), uv.y.round());
        if u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64 {
            return None;
        }
        let d = depth.data[v as usize * w + u as usize];
        Some(if depth_valid(d) { d as f64 } else { f64::INFINITY })
    };
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            let d = depth.data[i];
            if !depth_valid(d) {
                return true;
            }
            let d = d as f64;
            let Some(n) = camera.pixel_to_normalized((i % w) as f64, (i / w) as f64) else { return true };
            let x = Vector3::new(n.x * d, n.y * d, d);
            let to_light = light - x;
            let len = to_light.norm();
            let dir = to_light / len.max(1e-300);
            if let Some(nm) = normals {
                let n = Vector3::from(nm.data[i].map(f64::from));
                if n.norm_squared() > 0.25 && n.dot(&dir) <= 0.0 {
                    return false;
                }
            }
            let footprint = d / camera.fx;
            let (step, bias) = (opts.step_px * footprint, opts.bias_px * footprint);
            let mut s = opts.start_px * footprint;
            while s < len {
                let p = Point3::from(x + dir * s);
                if p.z <= 1e-9 {
                    break;
                }
                let Some(dm) = depth_at(&p) else { break };
                if p.z > dm + bias {
                    return false;
                }
                // Keep the step about half a pixel in the image as the ray nears the camera.
                s += step * (p.z / d).min(1.0);
            }
            true
        })
        .collect()
}

/// Fraction of pixels where `lit` agrees with the soft mask `given` thresholded at 0.5.
pub fn agreement(lit: &[bool], given: &Map) -> f64 {
    let same = lit.iter().zip(&given.data).filter(|(l, g)| **l == (**g >= 0.5)).count();
    same as f64 / lit.len().max(1) as f64
}

/// What an import wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportReport {
    /// Lights imported.
    pub lights: usize,
    /// Image size.
    pub size: (u32, u32),
    /// Camera written.
    pub camera: CameraModel,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> EvalError + '_ {
    move |source| EvalError::Io { path: path.to_path_buf(), source }
}

fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// The bounding sphere of the back-projected depth map, 5 % larger: ShadowNeuS's loader
/// likewise scales each DeepShadow scene by its depth point cloud (to a sphere of radius 0.7
/// inside its unit bound), since the dataset ships no other bound.
fn depth_bound(depth: &[f32], w: u32, camera: &CameraModel) -> Option<ObjectSpec> {
    let pts: Vec<Vector3<f64>> = depth
        .iter()
        .enumerate()
        .filter(|(_, &z)| z.is_finite() && z > 0.0)
        .map(|(i, &z)| {
            let (u, v) = ((i % w as usize) as f64, (i / w as usize) as f64);
            let z = z as f64;
            Vector3::new((u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z)
        })
        .collect();
    if pts.is_empty() {
        return None;
    }
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    for p in &pts {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    let c = (lo + hi) / 2.0;
    let r = pts.iter().map(|p| (p - c).norm()).fold(0.0, f64::max);
    Some(ObjectSpec { center: [c.x, c.y, c.z], radius: 1.05 * r })
}

/// Writes the capture folder `out` from the scene folder `scene_dir`.
pub fn import(scene_dir: &Path, out: &Path) -> Result<ImportReport, EvalError> {
    let scene = DeepShadowScene::read(scene_dir)?;
    let camera = scene.camera(PrincipalPoint::PixelCentre);
    let (w, h) = (scene.width, scene.height);
    for sub in ["lights", "masks", "gt", "gt/shadow"] {
        let d = out.join(sub);
        std::fs::create_dir_all(&d).map_err(io_err(&d))?;
    }
    let lights_cam = scene.lights_camera();
    let depth = scene.read_depth()?;
    let bound =
        depth_bound(&depth.data, w, &camera).ok_or_else(|| bad(&scene.depth, "has no valid depth"))?;
    let config = CaptureConfig {
        // DeepShadow's `_img.png` files hold linear values: a per-pixel-albedo Lambertian fit
        // to the true geometry and lights leaves a median relative residual of 3.6 % (cactus)
        // and 9.5 % (sine_surface) read as linear, 23 % and 31 % decoded as sRGB.
        encoding: Encoding::Linear,
        board: None,
        camera: Some(CameraSpec {
            width: w,
            height: h,
            fx: camera.fx,
            fy: camera.fy,
            cx: camera.cx,
            cy: camera.cy,
            dist: [0.0; 5],
        }),
        lights: LightsSpec {
            kind: LightKind::Point,
            method: LightMethod::Given,
            frame: Frame::Camera,
            positions: Some(lights_cam.clone()),
            directions: None,
            pins: vec![],
            spheres: vec![],
            groups: None,
        },
        object: Some(bound),
        ground: GroundSpec { kind: GroundKind::None, file: None, r: None, t: None },
    };
    let toml_path = out.join("capture.toml");
    let text = format!(
        "# Imported by `umbra import deepshadow` from {}\n# (DeepShadow, Karnieli et al. 2022, Apache-2.0).\n{}",
        scene_dir.display(),
        config.to_toml()
    );
    // Parse what is about to be written, so an importer bug cannot produce an invalid capture.
    CaptureConfig::parse(&text, &toml_path)?;
    crate::io::write_atomic(&toml_path, text.as_bytes()).map_err(io_err(&toml_path))?;

    for i in 0..scene.names.len() {
        let src = scene.image(i);
        let dst = out.join("lights").join(format!("{}.png", scene.names[i]));
        std::fs::copy(&src, &dst).map_err(io_err(&dst))?;
        let mask = scene.read_shadow(i)?;
        if (mask.width, mask.height) != (w, h) {
            return Err(bad(
                &scene.shadow(i),
                format!("is {}x{}, images are {w}x{h}", mask.width, mask.height),
            ));
        }
        let bytes: Vec<u8> = mask.data.iter().map(|&v| to_u8(v)).collect();
        for dir in ["masks", "gt/shadow"] {
            let p = out.join(dir).join(format!("{}.png", scene.names[i]));
            image_io::write_png8(&p, w, h, 1, &bytes).map_err(io_err(&p))?;
        }
    }

    let p = out.join("gt/depth.exr");
    image_io::write_exr(&p, w, h, &["Y"], &[&depth.data]).map_err(io_err(&p))?;

    let normal = scene.read_normals()?;
    let n = (w * h) as usize;
    let (mut nx, mut ny, mut nz) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
    for (i, v) in normal.data.iter().enumerate() {
        (nx[i], ny[i], nz[i]) = (v[0], v[1], v[2]);
    }
    let p = out.join("gt/normal.exr");
    image_io::write_exr(&p, w, h, &["R", "G", "B"], &[&nx, &ny, &nz]).map_err(io_err(&p))?;

    let sil = super::read_mask(&scene.silhouette)?;
    let bytes: Vec<u8> = sil.data.iter().map(|&v| if v >= 0.5 { 255 } else { 0 }).collect();
    let p = out.join("gt/mask.png");
    image_io::write_png8(&p, w, h, 1, &bytes).map_err(io_err(&p))?;

    let truth = GroundTruth {
        k: [[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]],
        dist: [0.0; 5],
        width: w,
        height: h,
        r: None,
        t: None,
        lights_camera: lights_cam,
        lights_board: None,
        light_kind: LightKind::Point,
        pins: vec![],
        object_bound: None,
        calib_poses: None,
    };
    let p = out.join("gt/truth.json");
    let text = serde_json::to_string_pretty(&truth).map_err(|e| EvalError::Invalid(e.to_string()))?;
    crate::io::write_atomic(&p, text.as_bytes()).map_err(io_err(&p))?;
    Ok(ImportReport { lights: scene.names.len(), size: (w, h), camera })
}
