//! `OUT/report.html`: one self-contained page (PNG images as base64 data URIs, inline SVG,
//! no script, no network) that shows what the run found.
//!
//! Mesh renders use a small CPU rasteriser: orthographic views around the bound centre,
//! camera at azimuth `a`, elevation `e`: view direction `v = -(cos e cos a, cos e sin a,
//! sin e)` (world z up), screen axes `r = normalize(v x z)`, `u = r x v`; a vertex `X` maps
//! to `(r . (X - c), u . (X - c))` scaled to the image, depth `v . (X - c)`. Triangles are
//! filled with edge functions and a z-buffer; the shade is Lambert with a light from above
//! the viewer, `0.2 + 0.8 max(0, n . l)` with `n` the face normal turned toward the viewer.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};

use super::{Calibration, MaskSet, Settings, StageSummary, Status};
use crate::capture::config::Encoding;
use crate::capture::{image_io, Capture};
use crate::mesh::Mesh;
use crate::rig::Light;

/// Errors of the report: the file and the cause.
pub type ReportError = (PathBuf, String);

fn err(path: &Path, e: impl std::fmt::Display) -> ReportError {
    (path.to_path_buf(), e.to_string())
}

/// Standard base64 (RFC 4648) with padding.
pub fn base64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(T[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

fn png_uri(w: u32, h: u32, channels: u32, data: &[u8]) -> String {
    match image_io::encode_png(w, h, channels, image_io::PngData::U8(data)) {
        Ok(b) => format!("data:image/png;base64,{}", base64(&b)),
        Err(_) => String::new(),
    }
}

fn file_uri(path: &Path) -> Option<String> {
    std::fs::read(path).ok().map(|b| format!("data:image/png;base64,{}", base64(&b)))
}

/// Linear grey to display sRGB bytes.
fn to_display(v: f32) -> u8 {
    (image_io::linear_to_srgb(v) * 255.0).round() as u8
}

/// The contact sheet of every light's photo with its shadow tinted red, 4 per row, thumbnails
/// at most 160 px wide. Returns (width, height, RGB).
pub fn overlay_sheet(cap: &Capture, m: &MaskSet) -> Result<(u32, u32, Vec<u8>), ReportError> {
    use rayon::prelude::*;
    let (w, h) = (m.width as usize, m.height as usize);
    let k = w.div_ceil(160).max(1);
    let (tw, th) = (w / k, h / k);
    let thumbs: Vec<Vec<u8>> = cap
        .lights
        .par_iter()
        .zip(&m.masks)
        .map(|(l, mask)| {
            let img = cap.load_grey(&l.path).map_err(|e| err(&l.path, e))?;
            if img.data.len() != w * h {
                return Err(err(&l.path, "size differs from the masks"));
            }
            let mut rgb = vec![0u8; tw * th * 3];
            for y in 0..th {
                for x in 0..tw {
                    let (mut v, mut s) = (0.0f32, 0.0f32);
                    for dy in 0..k {
                        for dx in 0..k {
                            let p = (y * k + dy) * w + x * k + dx;
                            v += img.data[p];
                            s += mask[p];
                        }
                    }
                    let n = (k * k) as f32;
                    let g = to_display(v / n) as f32;
                    let shadow = 1.0 - (s / n).clamp(0.0, 1.0);
                    let px = [
                        g * (1.0 - 0.5 * shadow) + 255.0 * 0.5 * shadow,
                        g * (1.0 - 0.6 * shadow),
                        g * (1.0 - 0.6 * shadow),
                    ];
                    rgb[3 * (y * tw + x)..3 * (y * tw + x) + 3].copy_from_slice(&px.map(|c| c.round() as u8));
                }
            }
            Ok(rgb)
        })
        .collect::<Result<_, _>>()?;
    let cols = thumbs.len().clamp(1, 4);
    let rows = thumbs.len().div_ceil(cols).max(1);
    let gap = 4;
    let (sw, sh) = (cols * (tw + gap) + gap, rows * (th + gap) + gap);
    let mut sheet = vec![255u8; sw * sh * 3];
    for (i, t) in thumbs.iter().enumerate() {
        let (ox, oy) = (gap + (i % cols) * (tw + gap), gap + (i / cols) * (th + gap));
        for y in 0..th {
            let d = 3 * ((oy + y) * sw + ox);
            sheet[d..d + 3 * tw].copy_from_slice(&t[3 * y * tw..3 * (y + 1) * tw]);
        }
    }
    Ok((sw as u32, sh as u32, sheet))
}

/// A colour ramp black -> red -> yellow -> white, `t` in [0, 1].
fn heat(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0) * 3.0;
    let c = [t.min(1.0), (t - 1.0).clamp(0.0, 1.0), (t - 2.0).clamp(0.0, 1.0)];
    c.map(|v| (v * 255.0).round() as u8)
}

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

/// The rig seen from above (world x right, y up): board, bound, camera, lights.
fn rig_svg(cap: &Capture, cal: &Calibration) -> String {
    let rig = &cal.rig;
    let world_from_cam = rig.cam_from_world.inverse();
    let cam = rig.camera_center_world();
    let look = world_from_cam.rotation * Vector3::z();
    let center = rig.bound.map_or([0.0, 0.0, 0.0], |b| b.center);
    let lights: Vec<(f64, f64, bool)> = rig
        .lights
        .iter()
        .map(|l| match l {
            Light::Point { pos_cam } => {
                let p = world_from_cam * Point3::from(*pos_cam);
                (p.x, p.y, true)
            }
            Light::Directional { dir_cam } => {
                let d = world_from_cam.rotation * Vector3::from(*dir_cam);
                let s = rig.bound.map_or(0.1, |b| 2.0 * b.radius);
                (center[0] + s * d.x, center[1] + s * d.y, false)
            }
        })
        .collect();
    let board = cap.config.board.as_ref().filter(|_| rig.has_board).map(|b| {
        let s = b.square;
        (-s, -s, b.inner_corners[0] as f64 * s, b.inner_corners[1] as f64 * s)
    });
    let mut xs = vec![cam.x];
    let mut ys = vec![cam.y];
    for l in &lights {
        xs.push(l.0);
        ys.push(l.1);
    }
    if let Some((x0, y0, x1, y1)) = board {
        xs.extend([x0, x1]);
        ys.extend([y0, y1]);
    }
    if let Some(b) = rig.bound {
        xs.extend([b.center[0] - b.radius, b.center[0] + b.radius]);
        ys.extend([b.center[1] - b.radius, b.center[1] + b.radius]);
    }
    let (lo_x, hi_x) = xs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    let (lo_y, hi_y) = ys.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| (a.min(y), b.max(y)));
    let (size, margin) = (520.0, 40.0);
    let span = (hi_x - lo_x).max(hi_y - lo_y).max(1e-6);
    let s = (size - 2.0 * margin) / span;
    let mx = |x: f64| margin + (x - lo_x) * s;
    let my = |y: f64| size - margin - (y - lo_y) * s;
    let mut g = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{size}" viewBox="0 0 {size} {size}" style="background:#fafafa;border:1px solid #ccc">"#
    );
    if let Some((x0, y0, x1, y1)) = board {
        let _ = write!(
            g,
            r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="#ddd" stroke="#555"/><text x="{:.1}" y="{:.1}" font-size="12">board</text>"##,
            mx(x0),
            my(y1),
            (x1 - x0) * s,
            (y1 - y0) * s,
            mx(x0) + 3.0,
            my(y1) + 14.0
        );
    }
    if let Some(b) = rig.bound {
        let _ = write!(
            g,
            r##"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" fill="#c8a06055" stroke="#a06020"/>"##,
            mx(b.center[0]),
            my(b.center[1]),
            b.radius * s
        );
    }
    let _ = write!(
        g,
        r##"<circle cx="{:.1}" cy="{:.1}" r="6" fill="#1565c0"/><text x="{:.1}" y="{:.1}" font-size="12" fill="#1565c0">camera (z {:.3} m)</text>"##,
        mx(cam.x),
        my(cam.y),
        mx(cam.x) + 8.0,
        my(cam.y) - 8.0,
        cam.z
    );
    let lxy = Vector3::new(look.x, look.y, 0.0);
    if lxy.norm() > 1e-9 {
        let d = lxy.normalize() * (40.0 / s);
        let _ = write!(
            g,
            r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#1565c0" stroke-width="2"/>"##,
            mx(cam.x),
            my(cam.y),
            mx(cam.x + d.x),
            my(cam.y + d.y)
        );
    }
    for (i, (x, y, point)) in lights.iter().enumerate() {
        let fill = if *point { "#f9a825" } else { "#ef6c00" };
        let _ = write!(
            g,
            r##"<circle cx="{:.1}" cy="{:.1}" r="5" fill="{fill}" stroke="#333"/><text x="{:.1}" y="{:.1}" font-size="10">{i}</text>"##,
            mx(*x),
            my(*y),
            mx(*x) + 6.0,
            my(*y) + 4.0
        );
    }
    let _ = write!(
        g,
        r##"<text x="8" y="{:.0}" font-size="11" fill="#555">world frame seen from above (x right, y up); scale bar 5 cm</text><line x1="8" y1="{:.0}" x2="{:.1}" y2="{:.0}" stroke="#000" stroke-width="3"/></svg>"##,
        size - 8.0,
        size - 20.0,
        8.0 + 0.05 * s,
        size - 20.0
    );
    g
}

/// A named, coloured polyline.
type Series<'a> = (&'a str, &'a str, Vec<(f64, f64)>);

/// A line plot of (x, y) series (log y when `log_y`).
fn line_svg(series: &[Series], x_label: &str, log_y: bool) -> String {
    let (w, h, m) = (560.0, 260.0, 48.0);
    let f = |y: f64| if log_y { y.max(1e-12).log10() } else { y };
    let pts: Vec<(f64, f64)> = series.iter().flat_map(|s| s.2.iter().map(|&(x, y)| (x, f(y)))).collect();
    if pts.is_empty() {
        return "<p>no data</p>".into();
    }
    let (x0, x1) = pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (y0, y1) = pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let (sx, sy) = ((w - 2.0 * m) / (x1 - x0).max(1e-9), (h - 2.0 * m) / (y1 - y0).max(1e-9));
    let mut g = format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" style="background:#fff;border:1px solid #ccc"><rect x="{m}" y="{m}" width="{}" height="{}" fill="none" stroke="#999"/>"##,
        w - 2.0 * m,
        h - 2.0 * m
    );
    for (k, (name, colour, s)) in series.iter().enumerate() {
        let mut d = String::new();
        for &(x, y) in s {
            let _ = write!(d, "{:.1},{:.1} ", m + (x - x0) * sx, h - m - (f(y) - y0) * sy);
        }
        let _ = write!(
            g,
            r#"<polyline fill="none" stroke="{colour}" stroke-width="1.5" points="{d}"/><text x="{:.0}" y="{:.0}" font-size="12" fill="{colour}">{}</text>"#,
            m + 8.0,
            m + 16.0 + 14.0 * k as f64,
            esc(name)
        );
    }
    let lab = |v: f64| if log_y { format!("{:.2e}", 10f64.powf(v)) } else { format!("{v:.3}") };
    let _ = write!(
        g,
        r##"<text x="4" y="{:.0}" font-size="10">{}</text><text x="4" y="{:.0}" font-size="10">{}</text><text x="{m}" y="{:.0}" font-size="10">{x0:.1}</text><text x="{:.0}" y="{:.0}" font-size="10">{x1:.1}</text><text x="{:.0}" y="{:.0}" font-size="11">{}</text></svg>"##,
        m + 4.0,
        lab(y1),
        h - m,
        lab(y0),
        h - m + 14.0,
        w - m - 20.0,
        h - m + 14.0,
        w / 2.0 - 30.0,
        h - 10.0,
        esc(x_label)
    );
    g
}

fn flatten(prefix: &str, v: &serde_json::Value, rows: &mut Vec<(String, String)>) {
    use serde_json::Value;
    match v {
        Value::Object(o) => {
            for (k, x) in o {
                let p = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(&p, x, rows);
            }
        }
        Value::Array(a) if a.iter().all(Value::is_number) && !a.is_empty() => {
            let xs: Vec<f64> = a.iter().filter_map(Value::as_f64).collect();
            let mean = xs.iter().sum::<f64>() / xs.len() as f64;
            let max = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            rows.push((prefix.into(), format!("{} values, mean {mean:.4}, max {max:.4}", xs.len())));
        }
        Value::Array(a) if prefix.ends_with("per_light") => {
            rows.push((prefix.into(), format!("{} lights", a.len())))
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                flatten(&format!("{prefix}[{i}]"), x, rows);
            }
        }
        Value::Number(n) => {
            rows.push((prefix.into(), n.as_f64().map_or(n.to_string(), |f| format!("{f:.5}"))))
        }
        Value::String(s) => rows.push((prefix.into(), s.clone())),
        Value::Bool(b) => rows.push((prefix.into(), b.to_string())),
        Value::Null => {}
    }
}

/// Depth and normal error maps (PNG data URIs) and their full-scale values (mm, degrees).
type ErrorMaps = (String, String, f32, f32);

/// Error maps of depth (mm) and normals (degrees) against `gt/`, in the true object mask.
fn error_maps(cap: &Capture, out: &Path) -> Option<ErrorMaps> {
    let gd = image_io::load_exr(cap.gt.depth.as_ref()?).ok()?;
    let gn = image_io::load_exr(cap.gt.normal.as_ref()?).ok()?;
    let mask = image_io::load_linear(cap.gt.mask.as_ref()?, Encoding::Linear).ok()?.to_grey();
    let ed = image_io::load_exr(&out.join("depth.exr")).ok()?;
    let en = image_io::load_exr(&out.join("normal.exr")).ok()?;
    let n = mask.data.len();
    if [gd.data.len(), ed.data.len(), gn.data.len() / 3, en.data.len() / 3].iter().any(|&l| l != n)
        || gn.channels != 3
        || en.channels != 3
    {
        return None;
    }
    // Colour scales fixed at 10 mm and 45 degrees so reports of different runs compare.
    let (dmax, amax) = (10.0f32, 45.0f32);
    let mut drgb = vec![0u8; n * 3];
    let mut argb = vec![0u8; n * 3];
    for p in 0..n {
        let (dc, ac) = if mask.data[p] < 0.5 {
            ([40, 40, 60], [40, 40, 60])
        } else if ed.data[p] <= 0.0 {
            ([0, 120, 255], [0, 120, 255])
        } else {
            let de = (ed.data[p] - gd.data[p]).abs() * 1000.0;
            let g = &gn.data[3 * p..3 * p + 3];
            let e = &en.data[3 * p..3 * p + 3];
            let dot = (g[0] * e[0] + g[1] * e[1] + g[2] * e[2]).clamp(-1.0, 1.0);
            (heat(de / dmax), heat(dot.acos().to_degrees() / amax))
        };
        drgb[3 * p..3 * p + 3].copy_from_slice(&dc);
        argb[3 * p..3 * p + 3].copy_from_slice(&ac);
    }
    Some((png_uri(mask.width, mask.height, 3, &drgb), png_uri(mask.width, mask.height, 3, &argb), dmax, amax))
}

fn read_log(path: &Path) -> Vec<[f64; 8]> {
    let Ok(text) = std::fs::read_to_string(path) else { return Vec::new() };
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let v: Vec<f64> = l.split(',').filter_map(|x| x.trim().parse().ok()).collect();
            // The shading column is absent from logs of shadows-only runs of older versions.
            (v.len() == 7 || v.len() == 8)
                .then(|| [v[0], v[1], v[2], v[3], v[4], v[5], v[6], v.get(7).copied().unwrap_or(0.0)])
        })
        .collect()
}

/// Writes `OUT/report.html`.
pub fn write_report(
    cap: &Capture,
    out: &Path,
    cal: &Calibration,
    stages: &[StageSummary],
    settings: &Settings,
) -> Result<(), ReportError> {
    let mut h = String::new();
    let rig = &cal.rig;
    let _ = write!(
        h,
        r#"<!DOCTYPE html><html><head><meta charset="utf-8"><title>umbra report: {}</title><style>
body{{font-family:sans-serif;max-width:1150px;margin:20px auto;color:#222}} h2{{border-bottom:1px solid #ccc;margin-top:28px}}
table{{border-collapse:collapse;font-size:13px}} td,th{{border:1px solid #ddd;padding:3px 8px;text-align:left}}
.warn{{background:#fff3cd;border:2px solid #e0a800;padding:8px 12px;font-weight:bold}} .row{{display:flex;gap:14px;flex-wrap:wrap;align-items:flex-start}}
figure{{margin:0}} figcaption{{font-size:12px;color:#555}} img{{image-rendering:pixelated;border:1px solid #ccc}} .bar{{background:#4a90d9;height:10px}}
</style></head><body><h1>umbra report</h1>"#,
        esc(&cap.root.display().to_string())
    );
    let warnings: Vec<String> = cal
        .warnings
        .iter()
        .cloned()
        .chain(
            std::fs::read_to_string(out.join("masks.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                .and_then(|v| v.get("warnings").and_then(|w| w.as_array().cloned()))
                .into_iter()
                .flatten()
                .filter_map(|w| w.as_str().map(String::from)),
        )
        .collect();
    for w in &warnings {
        let w = crate::pipeline::render_warning(w, &cap.root);
        let _ = write!(h, r#"<p class="warn">warning: {}</p>"#, esc(&w));
    }
    // Capture summary.
    let _ = write!(h, "<h2>Capture</h2><table><tr><td>folder</td><td>{}</td></tr><tr><td>fixed view</td><td>{} x {} px</td></tr><tr><td>lights</td><td>{} ({:?}, method {:?})</td></tr><tr><td>calib/ photos</td><td>{}</td></tr><tr><td>lightcal/ photos</td><td>{}</td></tr><tr><td>masks/ given</td><td>{}</td></tr><tr><td>ground truth</td><td>{}</td></tr><tr><td>quality</td><td>{:?}</td></tr></table>",
        esc(&cap.root.display().to_string()), cap.image_size.0, cap.image_size.1, cap.lights.len(), cap.config.lights.kind, cap.config.lights.method,
        cap.calib.len(), cap.lightcal.len(), if cap.masks.is_empty() { "no" } else { "yes" }, if cap.gt.any() { "yes (gt/)" } else { "no" }, settings.quality);
    // Stage timings.
    let _ = write!(h, "<h2>Stages</h2><table><tr><th>stage</th><th>status</th><th>this run (s)</th><th>when made (s)</th><th>outputs</th></tr>");
    let tmax = stages.iter().map(|s| s.made_seconds).fold(1e-9, f64::max);
    for s in stages {
        let status = match s.status {
            Status::Cached => "cached",
            Status::Ran => "ran",
            Status::Skipped => "skipped",
        };
        let shown: Vec<&str> =
            s.outputs.iter().map(String::as_str).filter(|o| !o.starts_with("masks/")).collect();
        let masks_n = s.outputs.iter().filter(|o| o.starts_with("masks/")).count();
        let extra = if masks_n > 0 { format!(" + {masks_n} files in masks/") } else { String::new() };
        let _ = write!(
            h,
            r#"<tr><td>{}</td><td>{status}</td><td>{:.2}</td><td>{:.2} <div class="bar" style="width:{:.0}px"></div></td><td>{}{extra}</td></tr>"#,
            s.stage,
            s.seconds,
            s.made_seconds,
            200.0 * s.made_seconds / tmax,
            esc(&shown.join(", "))
        );
    }
    h += "</table><p style='font-size:12px'>The report stage's own time is not known while it writes itself.</p>";
    // Calibration.
    let c = &rig.camera;
    let _ = write!(h, "<h2>Calibration</h2><table><tr><td>camera from</td><td>{}</td></tr><tr><td>ground from</td><td>{}</td></tr><tr><td>lights from</td><td>{}</td></tr><tr><td>fx, fy</td><td>{:.3}, {:.3} px</td></tr><tr><td>cx, cy</td><td>{:.3}, {:.3} px</td></tr><tr><td>k1 k2 p1 p2 k3</td><td>{:.5?}</td></tr>",
        esc(&cal.sources.camera), esc(&cal.sources.ground), esc(&cal.sources.lights), c.fx, c.fy, c.cx, c.cy, c.dist);
    let (r, t) = crate::geom::pose_to_rt(&rig.cam_from_world);
    let _ = write!(h, "<tr><td>cam_from_board R</td><td>{:.5?}</td></tr><tr><td>cam_from_board t</td><td>{:.5?} m</td></tr>", r, t);
    if let Some(b) = rig.bound {
        let _ = write!(
            h,
            "<tr><td>object bound</td><td>centre {:.4?} m, radius {:.4} m</td></tr>",
            b.center, b.radius
        );
    }
    h += "</table>";
    if let Some(ir) = &cal.intrinsics {
        let u = &ir.projection_uncertainty;
        let _ = write!(h, "<h3>Board detection and reprojection error per view (calib/)</h3><p>RMS {:.3} px over used corners, {} outliers; projection uncertainty {:.3} px at the centre; &plusmn;1&sigma;: fx {:.3}, fy {:.3}, cx {:.3}, cy {:.3} px. {}</p><table><tr><th>photo</th><th>detected</th><th>corners used</th><th>RMS (px)</th><th>tilt (deg)</th><th></th></tr>",
            ir.rms_px, ir.outliers.len(), u.center_px, ir.stddev.fx, ir.stddev.fy, ir.stddev.cx, ir.stddev.cy, esc(&ir.model.reason));
        let vmax = ir.views.iter().map(|v| v.rms_px).fold(1e-9, f64::max);
        for v in &ir.views {
            let _ = write!(
                h,
                r#"<tr><td>{}</td><td>{}</td><td>{}</td><td>{:.3}</td><td>{:.1}</td><td><div class="bar" style="width:{:.0}px"></div></td></tr>"#,
                esc(&v.file),
                if v.detected { "yes" } else { "no" },
                v.used,
                v.rms_px,
                v.tilt_deg,
                150.0 * v.rms_px / vmax
            );
        }
        h += "</table>";
    }
    let _ = write!(h, "<h3>Rig seen from above</h3><div class='row'>{}<table><tr><th>light</th><th>camera frame (m)</th></tr>", rig_svg(cap, cal));
    for (i, l) in rig.lights.iter().enumerate() {
        let (k, p) = match l {
            Light::Point { pos_cam } => ("point", pos_cam),
            Light::Directional { dir_cam } => ("dir", dir_cam),
        };
        let _ = write!(
            h,
            "<tr><td>{i} {}</td><td>{k} [{:.4}, {:.4}, {:.4}]</td></tr>",
            esc(cap.lights.get(i).map_or("", |n| n.name.as_str())),
            p[0],
            p[1],
            p[2]
        );
    }
    h += "</table></div><p style='font-size:12px'>Each light's uncertainty (sigma) is in calibration.json.</p>";
    // Masks.
    if let Some(uri) = file_uri(&out.join("masks_overlay.png")) {
        let _ = write!(
            h,
            r#"<h2>Shadow masks over the photos</h2><figure><img src="{uri}"><figcaption>each light's photo, shadow tinted red (lights/ order, left to right)</figcaption></figure>"#
        );
    }
    // Maps.
    h += "<h2>Depth and normal maps (fixed view)</h2><div class='row'>";
    for (f, cap_) in [("depth.png", "depth (turbo, near to far)"), ("normal.png", "camera-frame normals")] {
        if let Some(uri) = file_uri(&out.join(f)) {
            let _ =
                write!(h, r#"<figure><img src="{uri}" width="384"><figcaption>{cap_}</figcaption></figure>"#);
        }
    }
    h += "</div>";
    if let Some((d, a, dmax, amax)) = error_maps(cap, out) {
        let _ = write!(
            h,
            r#"<h3>Error against ground truth</h3><div class='row'><figure><img src="{d}" width="384"><figcaption>|depth error|, black 0 to white {dmax} mm; blue: object pixel missed</figcaption></figure><figure><img src="{a}" width="384"><figcaption>normal angle error, black 0 to white {amax} deg</figcaption></figure></div>"#
        );
    }
    if let Some(m) = std::fs::read_to_string(out.join("metrics.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
    {
        let mut rows = Vec::new();
        flatten("", &m, &mut rows);
        h += "<h3>Metrics (metrics.json)</h3><table>";
        for (k, v) in rows {
            let _ = write!(h, "<tr><td>{}</td><td>{}</td></tr>", esc(&k), esc(&v));
        }
        h += "</table>";
    }
    // Loss against time.
    let log = read_log(&out.join("recon_log.csv"));
    if !log.is_empty() {
        let shadow: Vec<(f64, f64)> = log.iter().map(|r| (r[2], r[3])).collect();
        let eik: Vec<(f64, f64)> = log.iter().map(|r| (r[2], r[4])).collect();
        let shading: Vec<(f64, f64)> = log.iter().filter(|r| r[7] > 0.0).map(|r| (r[2], r[7])).collect();
        let cues = std::fs::read_to_string(out.join("recon.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["cues"]["reason"].as_str().map(str::to_string))
            .unwrap_or_else(|| "not recorded".into());
        let _ = write!(h, "<p>Cues: {}</p>", esc(&cues));
        let agree: Vec<(f64, f64)> = log.iter().map(|r| (r[2], 1.0 - r[6])).collect();
        let _ = write!(h, "<h2>Reconstruction: loss against time</h2><div class='row'>{}{}</div><p style='font-size:12px'>{} steps; error against truth over time is not logged by the reconstruction yet.</p>",
            line_svg(&[("shadow loss (Huber)", "#c62828", shadow), ("eikonal", "#2e7d32", eik), ("shading (relative residual)", "#6a1b9a", shading)], "seconds", true),
            line_svg(&[("1 - batch agreement", "#1565c0", agree)], "seconds", true), log.len());
    }
    // Mesh renders.
    let mesh_path = out.join("mesh.obj");
    if let (Ok(mesh), Some(b)) = (Mesh::read_obj(&mesh_path), rig.bound) {
        let _ = write!(
            h,
            "<h2>Mesh ({} vertices, {} triangles)</h2><div class='row'>",
            mesh.positions.len(),
            mesh.triangles.len()
        );
        let size = 256;
        let renders: Vec<(f64, Vec<u8>)> = {
            use rayon::prelude::*;
            [30.0, 120.0, 210.0, 300.0]
                .par_iter()
                .map(|&az| (az, render_mesh(&mesh, b.center, b.radius, az, 25.0, size)))
                .collect()
        };
        for (az, rgb) in renders {
            let _ = write!(
                h,
                r#"<figure><img src="{}" width="256"><figcaption>azimuth {az:.0} deg, elevation 25 deg</figcaption></figure>"#,
                png_uri(size as u32, size as u32, 3, &rgb)
            );
        }
        h += "</div>";
    }
    h += "<p style='font-size:11px;color:#777'>Written by umbra run. Self-contained: no scripts, no network.</p></body></html>";
    let p = out.join("report.html");
    image_io::write_atomic(&p, h.as_bytes()).map_err(|e| err(&p, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_rfc4648_vectors() {
        // RFC 4648 section 10.
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
    }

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
