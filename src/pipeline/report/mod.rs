//! `OUT/report.html`: one self-contained page (images as base64 PNG data URIs, inline SVG,
//! the mesh embedded for a small WebGL viewer; nothing is loaded from the network) that shows
//! what the run made, result first.
//!
//! Order of the page: what was reconstructed and the headline errors against the truth
//! ([`metrics`]); the mesh in 3D ([`viewer`]) beside each stage's time and verdict; the
//! photo, depth, normals and error maps side by side; the warnings grouped by kind and
//! folded; then the calibration ([`calib`]), the masks ([`masks`]), the reconstruction's
//! losses ([`recon`]), the full metrics table and the capture's details. The still picture
//! of the mesh comes from a CPU rasteriser ([`render`]). [`write_calibration_page`] writes the
//! calibration part alone, for `umbra calibrate`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde_json::Value;

use super::{Calibration, Settings, Stage, StageSummary, Status};
use crate::capture::config::Encoding;
use crate::capture::{image_io, Capture};
use crate::mesh::Mesh;

mod calib;
mod masks;
mod metrics;
mod recon;
mod render;
mod residuals;
mod viewer;

pub use masks::overlay_sheet;
pub use render::render_mesh;
pub use viewer::{decimate, MAX_TRIANGLES};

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

/// A colour ramp black -> red -> yellow -> white, `t` in [0, 1].
fn heat(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0) * 3.0;
    let c = [t.min(1.0), (t - 1.0).clamp(0.0, 1.0), (t - 2.0).clamp(0.0, 1.0)];
    c.map(|v| (v * 255.0).round() as u8)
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

fn read_json(path: &Path) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// A photo of the fixed view for the side-by-side row: `scene.<ext>` when the capture has
/// one, else the first light's photo; as a display-encoded grey PNG data URI.
fn photo_uri(cap: &Capture) -> Option<(String, String)> {
    let (path, what) = match &cap.scene {
        Some(p) => (p.clone(), "photo (scene)".to_string()),
        None => {
            let l = cap.lights.first()?;
            (l.path.clone(), format!("photo (light {})", l.name))
        }
    };
    let img = cap.load_grey(&path).ok()?;
    let bytes: Vec<u8> = img.data.iter().map(|&v| to_display(v)).collect();
    Some((png_uri(img.width, img.height, 1, &bytes), what))
}

/// A warning's kind (for grouping) and a severity to list the worst first: the number after
/// "sigma " or "worst " (a percentage of the light distance in the calibration's warnings).
fn warning_kind(w: &str) -> (&'static str, f64) {
    let after = |key: &str| {
        let i = w.find(key)? + key.len();
        let t: String = w[i..].chars().take_while(|c| c.is_ascii_digit() || *c == '.').collect();
        t.parse::<f64>().ok()
    };
    let severity = after("sigma ").or_else(|| after("worst ")).unwrap_or(0.0);
    let kind = if w.contains("ground truth") {
        "calibration taken from the ground truth"
    } else if w.contains("weak pin fit") {
        "weak pin lights, combined with their shading fit"
    } else if w.contains("pin shadows used") {
        "pin shadows not found in lightcal/"
    } else if w.starts_with("cross-check") {
        "cross-checks between calibration methods"
    } else if w.contains("mask") {
        "masks"
    } else {
        "other"
    };
    (kind, severity)
}

/// The warnings grouped by kind, each group folded with its count and its worst one shown.
fn warnings_html(warnings: &[String]) -> String {
    if warnings.is_empty() {
        return "<p>No warnings.</p>".into();
    }
    let mut groups: Vec<(&'static str, Vec<(f64, &String)>)> = Vec::new();
    for w in warnings {
        let (kind, sev) = warning_kind(w);
        match groups.iter_mut().find(|g| g.0 == kind) {
            Some(g) => g.1.push((sev, w)),
            None => groups.push((kind, vec![(sev, w)])),
        }
    }
    let mut h = format!("<h2 id='warnings'>Warnings ({})</h2>", warnings.len());
    for (kind, mut ws) in groups {
        ws.sort_by(|a, b| b.0.total_cmp(&a.0));
        let _ = write!(
            h,
            "<details class='warn'><summary><b>{kind}</b> ({}); worst: {}</summary><ul>",
            ws.len(),
            esc(ws[0].1)
        );
        for (_, w) in &ws {
            let _ = write!(h, "<li>{}</li>", esc(w));
        }
        h += "</ul></details>";
    }
    h
}

/// What each stage found, in a few words, and whether it looks right (`ok`) or not (`warn`).
fn verdict(
    s: &StageSummary,
    cal: &Calibration,
    out: &Path,
    metrics: Option<&Value>,
) -> (&'static str, String) {
    match s.stage {
        Stage::Calibration => {
            let truth = cal.warnings.iter().any(|w| w.contains("ground truth"));
            let cam = cal.intrinsics.as_ref().map_or_else(
                || format!("camera from {}", cal.sources.camera),
                |r| format!("camera RMS {:.3} px", r.rms_px),
            );
            let cls = if truth { "warn" } else { "ok" };
            (cls, format!("{cam}; {} lights; {} warnings", cal.rig.lights.len(), cal.warnings.len()))
        }
        Stage::Masks => {
            let j = read_json(&out.join("masks.json"));
            let n = j.as_ref().and_then(|j| j["names"].as_array().map(Vec::len)).unwrap_or(0);
            let source =
                j.as_ref().and_then(|j| j["source"].as_str().map(str::to_string)).unwrap_or_default();
            let agree = metrics.and_then(|m| m["shadow"]["agreement"].as_f64());
            let cls = if agree.is_some_and(|a| a < 0.95) { "warn" } else { "ok" };
            let tail =
                agree.map_or_else(String::new, |a| format!("; {:.1} % agree with the truth", 100.0 * a));
            (cls, format!("{n} masks, {source}{tail}"))
        }
        Stage::Reconstruction => {
            let log = recon::read_log(&out.join("recon_log.csv"));
            match log.last() {
                Some(r) => {
                    let cls = if r[6] < 0.9 { "warn" } else { "ok" };
                    (cls, format!("{} steps; batch agreement {:.3}", log.len(), r[6]))
                }
                None => ("warn", "no log".into()),
            }
        }
        Stage::Export => match read_json(&out.join("export.json")) {
            Some(e) => (
                "ok",
                format!(
                    "{} triangles, volume {:.1} cm&sup3;",
                    e["triangles"].as_u64().unwrap_or(0),
                    e["volume_m3"].as_f64().unwrap_or(0.0) * 1e6
                ),
            ),
            None => ("warn", "no export.json".into()),
        },
        Stage::Evaluation => match (s.status, metrics) {
            (Status::Skipped, _) => ("ok", "no gt/ in the capture".into()),
            (_, Some(m)) => {
                ("ok", format!("F-score {:.3}", m["mesh"]["fscore"].as_f64().unwrap_or(f64::NAN)))
            }
            _ => ("warn", "no metrics.json".into()),
        },
        Stage::Report => ("ok", "this page".into()),
    }
}

/// The stage table: status, time when made (with a bar), verdict.
fn stages_html(stages: &[StageSummary], cal: &Calibration, out: &Path, metrics: Option<&Value>) -> String {
    let mut h = String::from(
        "<table class='stages'><tr><th>stage</th><th>time</th><th class='barcell'></th><th>verdict</th></tr>",
    );
    let tmax = stages.iter().map(|s| s.made_seconds).fold(1e-9, f64::max);
    for s in stages {
        let status = match s.status {
            Status::Cached => " (cached)",
            Status::Ran => "",
            Status::Skipped => " (skipped)",
        };
        let (cls, text) = verdict(s, cal, out, metrics);
        let time =
            if s.stage == Stage::Report { "&nbsp;".to_string() } else { format!("{:.2} s", s.made_seconds) };
        let _ = write!(
            h,
            r#"<tr><td>{}{status}</td><td class="t">{time}</td><td class="barcell"><div class="bar" style="width:{:.0}px"></div></td><td class="{cls}">{text}</td></tr>"#,
            s.stage,
            80.0 * s.made_seconds / tmax
        );
    }
    let total: f64 = stages.iter().map(|s| s.made_seconds).sum();
    let _ = write!(h, "<tr><td>total</td><td class='t'>{total:.2} s</td><td class='barcell'></td><td class='small'>time when each output was made</td></tr></table>");
    h
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;max-width:1180px;margin:16px auto;padding:0 12px;color:#222;line-height:1.35}
h1{margin:4px 0}h2{border-bottom:1px solid #ccc;margin-top:26px}p.lead{font-size:17px;margin:6px 0 12px}
table{border-collapse:collapse;font-size:13px;margin:4px 0}td,th{border:1px solid #ddd;padding:3px 8px;text-align:left;vertical-align:top}
table.num td{font-variant-numeric:tabular-nums}td.t{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
.row{display:flex;gap:14px;flex-wrap:wrap;align-items:flex-start}figure{margin:0;max-width:100%}figcaption,.small{font-size:12px;color:#555}
img{image-rendering:pixelated;border:1px solid #ccc;max-width:100%;height:auto}.bar{background:#4a90d9;height:10px}
.cards{display:flex;gap:10px;flex-wrap:wrap;margin:8px 0}.card{border:1px solid #ccd;border-radius:6px;padding:6px 12px;min-width:150px;background:#f7f8fb}
.card .value{font-size:24px;font-weight:600}.card .label{font-size:12px;color:#555;text-transform:uppercase}
.top{display:flex;gap:18px;flex-wrap:wrap;align-items:flex-start}.viewer{flex:1 1 480px;max-width:640px}
.viewer canvas{width:100%;aspect-ratio:4/3;border:1px solid #ccc;touch-action:none;cursor:grab}.viewer img{width:100%;image-rendering:auto}
td.ok{color:#1b5e20}td.warn{color:#8a5a00;font-weight:600}details{margin:6px 0}summary{cursor:pointer}
details.warn{background:#fff8e1;border:1px solid #e0c060;padding:4px 10px;border-radius:4px}details.warn li{font-size:13px}
svg.plot{background:#fff;border:1px solid #ccc;max-width:100%;height:auto}.maps img{width:212px}
@media (max-width:600px){.maps figure,.boards figure{width:calc(50% - 7px)}.maps img,.boards svg{width:100%}.card{min-width:40%}.barcell{display:none}}";

/// The capture's folder name (the whole path when it has none).
fn capture_name(cap: &Capture) -> String {
    cap.root.file_name().map_or_else(|| cap.root.display().to_string(), |n| n.to_string_lossy().into_owned())
}

/// The start of a page: doctype, head with `title` and the style, `<body>` and `<h1>`.
fn page_head(title: &str, heading: &str) -> String {
    format!(
        r#"<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width,initial-scale=1"><title>{}</title><style>{STYLE}</style></head><body><h1>{}</h1>"#,
        esc(title),
        esc(heading)
    )
}

/// Writes `OUT/calibration.html` (`umbra calibrate CAPTURE -o OUT`): the calibration part of
/// the report on a page of its own, self-contained as the report is. `cal` as the calibration
/// stage returns it; `OUT/calib/board_corners.png`, when there, is shown with the ground
/// image's corner residuals.
pub fn write_calibration_page(cap: &Capture, out: &Path, cal: &Calibration) -> Result<(), ReportError> {
    let name = capture_name(cap);
    let mut h = page_head(&format!("umbra calibration: {name}"), &format!("umbra calibrate: {name}"));
    let _ = write!(
        h,
        "<p class='lead'>The camera, the board pose and {} lights of {}, as <code>umbra run</code> calibrates them.</p>",
        cal.rig.lights.len(),
        esc(&cap.root.display().to_string())
    );
    let warnings: Vec<String> =
        cal.warnings.iter().map(|w| crate::pipeline::render_warning(w, &cap.root)).collect();
    h += &warnings_html(&warnings);
    h += &calib::section(cap, cal, None);
    if let Some(uri) = file_uri(&out.join("calib").join("board_corners.png")) {
        let _ = write!(
            h,
            r#"<h3>The ground image</h3><figure><img src="{uri}" alt="board corners in the ground image"><figcaption>calib/board_corners.png: each corner's cross (green under 0.2 px, yellow under 0.5 px, red above) and its residual magnified 20 times</figcaption></figure>"#
        );
    }
    h += &spheres_figure(cal, out);
    h += "<p class='small'>Written by umbra calibrate. Self-contained: everything is in this file, nothing is loaded from the network.</p></body></html>";
    let p = out.join("calibration.html");
    crate::io::write_atomic(&p, h.as_bytes()).map_err(|e| err(&p, e))
}

/// The mirror spheres of a `method = "spheres"` calibration: `OUT/calib/spheres.png` and
/// the worst highlight residual; empty for other methods.
fn spheres_figure(cal: &Calibration, out: &Path) -> String {
    let (Some(r), Some(uri)) =
        (&cal.spheres, file_uri(&out.join("calib").join(crate::calib::report::SPHERES_PICTURE)))
    else {
        return String::new();
    };
    format!(
        r#"<h3>Mirror spheres</h3><figure><img src="{uri}" alt="each light's mirror spheres with their outlines and highlights"><figcaption>calib/spheres.png: {} light(s) in order, left to right then down, each light's {} sphere(s) side by side; the outline (green), the highlight taken (red cross) and where the solved light puts it (cyan ring). Worst distance between the two: {:.2} px.</figcaption></figure>"#,
        r.lights.len(),
        r.outlines.len(),
        r.worst_residual_px()
    )
}

/// Writes `OUT/report.html`.
pub fn write_report(
    cap: &Capture,
    out: &Path,
    cal: &Calibration,
    stages: &[StageSummary],
    settings: &Settings,
) -> Result<(), ReportError> {
    let rig = &cal.rig;
    let name = capture_name(cap);
    let metrics = read_json(&out.join("metrics.json"));
    let diameter_m = rig.bound.map(|b| 2.0 * b.radius);
    let mesh = Mesh::read_obj(&out.join("mesh.obj")).ok();
    let mut h = page_head(&format!("umbra report: {name}"), &format!("umbra: {name}"));
    // What was made.
    let what = match &mesh {
        Some(m) => format!("A mesh of {} vertices and {} triangles", m.positions.len(), m.triangles.len()),
        None => "No mesh".to_string(),
    };
    let bound = diameter_m.map_or_else(String::new, |d| format!(", inside a bound {:.0} mm across", d * 1e3));
    let _ = write!(
        h,
        "<p class='lead'>{what}, reconstructed from the shadows of {} lights in photos of {} x {} px{bound}. Quality <b>{}</b>, cues <b>{}</b>{}.</p>",
        cap.light_count(),
        cap.image_size.0,
        cap.image_size.1,
        format!("{:?}", settings.quality).to_lowercase(),
        format!("{:?}", settings.cues).to_lowercase(),
        if metrics.is_some() { "; errors against the capture's gt/" } else { "" }
    );
    if let Some(m) = &metrics {
        h += &metrics::headline(m, diameter_m);
    }
    // The mesh and the stages.
    h += "<div class='top'>";
    if let (Some(m), Some(b)) = (&mesh, rig.bound) {
        let size = 480;
        let rgb = render_mesh(m, b.center, b.radius, 235.0, 25.0, size);
        let poster = png_uri(size as u32, size as u32, 3, &rgb);
        h += &viewer::html(m, &poster, "The mesh (mesh.obj), world z up");
    }
    let _ = write!(h, "<div>{}</div></div>", stages_html(stages, cal, out, metrics.as_ref()));
    // Images side by side.
    h += "<h2 id='maps'>The fixed view</h2><div class='row maps'>";
    if let Some((uri, what)) = photo_uri(cap) {
        let _ = write!(
            h,
            r#"<figure><img src="{uri}" alt="photo"><figcaption>{}</figcaption></figure>"#,
            esc(&what)
        );
    }
    for (f, what) in [("depth.png", "depth (turbo, near to far)"), ("normal.png", "normals, camera frame")] {
        if let Some(uri) = file_uri(&out.join(f)) {
            let _ = write!(
                h,
                r#"<figure><img src="{uri}" alt="{what}"><figcaption>{what}</figcaption></figure>"#
            );
        }
    }
    if let Some((d, a, dmax, amax)) = error_maps(cap, out) {
        let _ = write!(
            h,
            r#"<figure><img src="{d}" alt="depth error"><figcaption>|depth error|, black 0 to white {dmax} mm; blue: object missed</figcaption></figure><figure><img src="{a}" alt="normal error"><figcaption>normal error, black 0 to white {amax} deg</figcaption></figure>"#
        );
    }
    h += "</div>";
    // Warnings, then the stages in detail.
    // Stored warnings name the capture as `$CAPTURE`: the report names it as it is now.
    let mut warnings: Vec<String> =
        cal.warnings.iter().map(|w| crate::pipeline::render_warning(w, &cap.root)).collect();
    if let Some(ws) = read_json(&out.join("masks.json")).and_then(|v| v["warnings"].as_array().cloned()) {
        warnings.extend(ws.iter().filter_map(|w| w.as_str().map(String::from)));
    }
    h += &warnings_html(&warnings);
    h += &calib::section(cap, cal, metrics.as_ref());
    h += &spheres_figure(cal, out);
    h += &masks::section(out, metrics.as_ref());
    h += &recon::section(out, metrics.as_ref());
    if let Some(m) = &metrics {
        let _ = write!(h, "<h2 id='metrics'>Metrics against the truth</h2>{}", metrics::table(m, diameter_m));
        h += "<p class='small'>metrics.json holds these and the rest (ICP pose, per-light agreement) for programs.</p>";
    }
    let _ = write!(
        h,
        "<h2 id='capture'>Capture</h2><table><tr><td>folder</td><td>{}</td></tr><tr><td>fixed view</td><td>{} x {} px</td></tr><tr><td>lights</td><td>{} ({:?}, {:?})</td></tr><tr><td>calib/ photos</td><td>{}</td></tr><tr><td>lightcal/ photos</td><td>{}</td></tr><tr><td>masks/ given</td><td>{}</td></tr><tr><td>ground truth</td><td>{}</td></tr></table>",
        esc(&cap.root.display().to_string()),
        cap.image_size.0,
        cap.image_size.1,
        cap.light_count(),
        cap.config.lights.kind,
        cap.config.lights.method,
        cap.calib.len(),
        cap.lightcal.len(),
        if cap.masks.is_empty() { "no" } else { "yes" },
        if cap.gt.any() { "yes (gt/)" } else { "no" }
    );
    h += "<p class='small'>Written by umbra run. Self-contained: everything is in this file, nothing is loaded from the network.</p></body></html>";
    let p = out.join("report.html");
    crate::io::write_atomic(&p, h.as_bytes()).map_err(|e| err(&p, e))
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
    fn warnings_group_by_kind_worst_first() {
        let ws: Vec<String> = [
            "001: weak pin fit (sigma 1.7 % of its distance, 3 of 3 pin shadows) combined with its shading fit; moved 4.1 mm",
            "009: weak pin fit (sigma 5.6 % of its distance, 2 of 3 pin shadows) combined with its shading fit; moved 47.5 mm",
            "lightcal/009.png: 2 of 3 pin shadows used (pins [1, 2])",
        ]
        .map(String::from)
        .to_vec();
        let h = warnings_html(&ws);
        assert_eq!(h.matches("<details").count(), 2, "{h}");
        assert!(h.contains("(2); worst: 009: weak pin fit (sigma 5.6"), "{h}");
    }
}
