//! `calibration.json`, `rig.json` and the diagnostic pictures of a rig calibration.

use std::path::Path;

use nalgebra::{Point3, Vector2, Vector3};
use serde_json::{json, Value};

use crate::capture::image_io::{linear_to_srgb, write_png8};
use crate::capture::Capture;
use crate::geom::pose_to_rt;
use crate::io::write_atomic;
use crate::rig::Light;

use super::export::CameraJson;
use super::rig::RigCalibration;
use super::CalibError;

fn file_err(path: &Path, msg: impl std::fmt::Display) -> CalibError {
    CalibError::File { path: path.to_path_buf(), msg: msg.to_string() }
}

fn method_name(m: crate::capture::config::LightMethod) -> &'static str {
    use crate::capture::config::LightMethod::*;
    match m {
        Given => "given",
        Pins => "pins",
        Shading => "shading",
        Spheres => "spheres",
    }
}

/// The `calibration.json` document.
pub fn calibration_json(cal: &RigCalibration) -> Value {
    let c = &cal.camera;
    let camera = match &cal.intrinsics {
        Some(r) => serde_json::to_value(CameraJson::from_report(r)).unwrap_or(Value::Null),
        None => json!({
            "width": c.width, "height": c.height, "model": "opencv5",
            "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "dist": c.dist, "source": "[camera]"
        }),
    };
    let ground = cal.ground.as_ref().map(|g| {
        let (r, t) = pose_to_rt(&g.cam_from_board);
        let n = g.normal_cam;
        json!({
            "R": r, "t": t,
            "plane_camera": [n.x, n.y, n.z, g.d_m],
            "sigma_normal_deg": g.sigma_normal_deg,
            "sigma_offset_m": g.sigma_offset_m,
            "rms_px": g.rms_px,
            "corners": g.corners_px.len(),
            "source": cal.ground_source,
        })
    });
    let lights: Vec<Value> = cal
        .lights
        .iter()
        .map(|l| {
            let mut o = json!({
                "name": l.name,
                "method": if l.with_shading { "pins+shading" } else { method_name(l.method) },
                "residual": l.residual,
                "pins_used": l.shadows.len(),
                "tips_used": l.shadows.iter().filter(|s| s.s_tip_m.is_some()).count(),
            });
            match l.light {
                Light::Point { position } => {
                    o["position_camera"] = json!(position);
                    o["position_board"] = json!(l.board.map(|b| [b.x, b.y, b.z]));
                    o["sigma_m"] = json!(l.sigma);
                }
                Light::Directional { direction } => {
                    o["direction_camera"] = json!(direction);
                    o["direction_board"] = json!(l.board.map(|b| [b.x, b.y, b.z]));
                    o["sigma_rad"] = json!(l.sigma);
                }
            }
            o
        })
        .collect();
    json!({ "camera": camera, "ground": ground, "lights": lights, "notes": cal.notes })
}

/// Writes `out/calibration.json`, `out/rig.json` and the pictures under `out/calib/`.
pub fn write_outputs(cal: &RigCalibration, cap: &Capture, out: &Path) -> Result<(), CalibError> {
    std::fs::create_dir_all(out.join("calib")).map_err(|e| file_err(out, e))?;
    let p = out.join("calibration.json");
    let text = serde_json::to_string_pretty(&calibration_json(cal)).map_err(|e| file_err(&p, e))?;
    write_atomic(&p, text.as_bytes()).map_err(|e| file_err(&p, e))?;
    let p = out.join("rig.json");
    cal.rig.write_json(&p).map_err(|e| file_err(&p, e))?;
    write_pictures(cal, cap, out)
}

/// Writes the diagnostic pictures under `out/calib/`: the board corners with their residuals,
/// and each light's photo with its pin shadows.
pub fn write_pictures(cal: &RigCalibration, cap: &Capture, out: &Path) -> Result<(), CalibError> {
    std::fs::create_dir_all(out.join("calib")).map_err(|e| file_err(out, e))?;
    if let (Some(g), Some(gp)) = (&cal.ground, &cap.ground) {
        if !g.corners_px.is_empty() {
            let img = cap.load_grey(gp).map_err(|e| file_err(gp, e))?;
            let mut can = Canvas::from_grey(&img.data, img.width as usize, img.height as usize);
            for (u, r) in g.corners_px.iter().zip(&g.residuals_px) {
                let e = r.norm();
                let col = if e < 0.2 {
                    [0, 220, 0]
                } else if e < 0.5 {
                    [240, 200, 0]
                } else {
                    [255, 0, 0]
                };
                can.cross(*u, 3.0, col);
                // Error vector, magnified 20 times.
                can.line(*u, u + r * 20.0, [255, 0, 255]);
            }
            let p = out.join("calib").join("board_corners.png");
            can.write(&p)?;
        }
    }
    let Some(g) = &cal.ground else { return Ok(()) };
    let pins = &cap.config.lights.pins;
    for (i, l) in cal.lights.iter().enumerate() {
        // A sphere light has its own picture (write_spheres_picture).
        if l.method == crate::capture::config::LightMethod::Spheres {
            continue;
        }
        let Some(src) = cap.lightcal.get(i).or(cap.lights.get(i)) else { continue };
        let img = cap.load_grey(&src.path).map_err(|e| file_err(&src.path, e))?;
        let mut can = Canvas::from_grey(&img.data, img.width as usize, img.height as usize);
        let proj = |x: Vector3<f64>| cal.camera.project(&(g.cam_from_board * Point3::from(x)));
        let seg3 = |can: &mut Canvas, a: Vector3<f64>, b: Vector3<f64>, col: [u8; 3]| {
            let n = 400;
            for k in 0..=n {
                if let Some(p) = proj(a + (b - a) * (k as f64 / n as f64)) {
                    can.dot(p, col);
                }
            }
        };
        for s in &l.shadows {
            let pin = &pins[s.pin];
            let foot = Vector3::new(pin.at[0], pin.at[1], 0.0);
            let u = Vector3::new(s.phi.cos(), s.phi.sin(), 0.0);
            seg3(&mut can, foot, foot + u * s.s_end_m, [255, 40, 40]);
            // The tip at the ground's height under it (0 on the board plane).
            let tip_z = s.s_tip_m.map_or(0.0, |st| s.ground_z_at(st));
            if let Some(st) = s.s_tip_m {
                if let Some(p) = proj(foot + u * st + Vector3::z() * tip_z) {
                    can.cross(p, 4.0, [0, 255, 0]);
                }
            }
            if let (Light::Point { .. }, Some(lb)) = (l.light, l.board) {
                // Light ray through the pin tip, down to the ground under the tip's shadow.
                let tip = foot + Vector3::new(0.0, 0.0, pin.height);
                let hit = lb + (tip - lb) * ((lb.z - tip_z) / (lb.z - pin.height).max(1e-6));
                seg3(
                    &mut can,
                    tip + (lb - tip) * 0.5_f64.min(0.15 / (lb - tip).norm().max(1e-9)),
                    hit,
                    [0, 200, 255],
                );
                // Line from the light's foot through the pin foot.
                seg3(&mut can, Vector3::new(lb.x, lb.y, 0.0), foot, [255, 220, 0]);
            }
        }
        let p = out.join("calib").join(format!("light_{i:03}.png"));
        can.write(&p)?;
    }
    Ok(())
}

/// Side of one sphere's tile in `calib/spheres.png`, pixels.
const SPHERE_TILE_PX: usize = 96;
/// Tiles per row of `calib/spheres.png`.
const SPHERE_TILES_PER_ROW: usize = 8;

/// Name of the spheres picture under `OUT/calib/`.
pub const SPHERES_PICTURE: &str = "spheres.png";

/// Writes `out/calib/spheres.png`: one tile per light and sphere (lights in order, left to
/// right then top to bottom, each light's spheres side by side), each the photo around the
/// sphere magnified to [`SPHERE_TILE_PX`], with the outline (green), the highlight taken (red
/// cross) and the highlight the solved light predicts (cyan ring). Returns the file's name
/// under `out`.
pub fn write_spheres_picture(
    report: &crate::calib::lights::spheres::SpheresReport,
    cap: &Capture,
    out: &Path,
) -> Result<String, CalibError> {
    let n_spheres = report.outlines.len().max(1);
    let tiles = report.lights.len() * n_spheres;
    let per_row = (SPHERE_TILES_PER_ROW / n_spheres).max(1) * n_spheres;
    let rows = tiles.div_ceil(per_row).max(1);
    let t = SPHERE_TILE_PX;
    let mut can = Canvas { w: per_row.min(tiles.max(1)) * t, h: rows * t, rgb: Vec::new() };
    can.rgb = vec![40; can.w * can.h * 3];
    for (i, light) in report.lights.iter().enumerate() {
        let src = cap.root.join(&light.photo);
        let img = cap.load_grey(&src).map_err(|e| file_err(&src, e))?;
        let (w, h) = (img.width as usize, img.height as usize);
        for (k, o) in report.outlines.iter().enumerate() {
            let tile = i * n_spheres + k;
            let (tx, ty) = ((tile % per_row) * t, (tile / per_row) * t);
            // Tile pixel (u, v) shows photo point c + (u - t/2, v - t/2) * scale.
            let half = o.radius_px * 1.15;
            let scale = 2.0 * half / t as f64;
            let to_tile = |p: [f64; 2]| {
                Vector2::new(
                    tx as f64 + (p[0] - o.centre_px[0]) / scale + t as f64 / 2.0,
                    ty as f64 + (p[1] - o.centre_px[1]) / scale + t as f64 / 2.0,
                )
            };
            for v in 0..t {
                for u in 0..t {
                    let x = (o.centre_px[0] + (u as f64 + 0.5 - t as f64 / 2.0) * scale).round();
                    let y = (o.centre_px[1] + (v as f64 + 0.5 - t as f64 / 2.0) * scale).round();
                    if x < 0.0 || y < 0.0 || x as usize >= w || y as usize >= h {
                        continue;
                    }
                    let g = img.data[y as usize * w + x as usize].clamp(0.0, 1.0);
                    let s = (linear_to_srgb(g) * 255.0).round() as u8;
                    let j = ((ty + v) * can.w + tx + u) * 3;
                    can.rgb[j..j + 3].copy_from_slice(&[s, s, s]);
                }
            }
            let r_tile = o.radius_px / scale;
            let c_tile = to_tile(o.centre_px);
            can.ring(c_tile, r_tile, (r_tile * 8.0).ceil() as usize, [0, 220, 0]);
            for hit in light.hits.iter().filter(|h| h.sphere == k) {
                if let Some(p) = hit.predicted_px {
                    can.ring(to_tile(p), 5.0, 24, [0, 220, 255]);
                }
                can.cross(to_tile(hit.highlight.pos_px), 3.0, [255, 40, 40]);
            }
        }
    }
    std::fs::create_dir_all(out.join("calib")).map_err(|e| file_err(out, e))?;
    let p = out.join("calib").join(SPHERES_PICTURE);
    can.write(&p)?;
    Ok(format!("calib/{SPHERES_PICTURE}"))
}

/// An 8-bit RGB picture to draw on.
struct Canvas {
    w: usize,
    h: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn from_grey(linear: &[f32], w: usize, h: usize) -> Self {
        let mut rgb = Vec::with_capacity(w * h * 3);
        for v in linear {
            let s = (linear_to_srgb(v.clamp(0.0, 1.0)) * 255.0).round() as u8;
            rgb.extend_from_slice(&[s, s, s]);
        }
        Self { w, h, rgb }
    }
    fn dot(&mut self, p: Vector2<f64>, c: [u8; 3]) {
        let (x, y) = (p.x.round(), p.y.round());
        if x >= 0.0 && y >= 0.0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }
    fn line(&mut self, a: Vector2<f64>, b: Vector2<f64>, c: [u8; 3]) {
        let n = ((b - a).norm().ceil() as usize).clamp(1, 4096);
        for k in 0..=n {
            self.dot(a + (b - a) * (k as f64 / n as f64), c);
        }
    }
    /// `steps` dots on the circle of radius `r` around `p`.
    fn ring(&mut self, p: Vector2<f64>, r: f64, steps: usize, c: [u8; 3]) {
        for q in 0..steps {
            let a = q as f64 / steps as f64 * std::f64::consts::TAU;
            self.dot(p + Vector2::new(a.cos(), a.sin()) * r, c);
        }
    }
    fn cross(&mut self, p: Vector2<f64>, r: f64, c: [u8; 3]) {
        self.line(p - Vector2::new(r, 0.0), p + Vector2::new(r, 0.0), c);
        self.line(p - Vector2::new(0.0, r), p + Vector2::new(0.0, r), c);
    }
    fn write(&self, p: &Path) -> Result<(), CalibError> {
        write_png8(p, self.w as u32, self.h as u32, 3, &self.rgb).map_err(|e| file_err(p, e))
    }
}
