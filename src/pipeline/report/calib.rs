//! The calibration part of the report: the intrinsics with their sigmas and held-out error,
//! the board detections per view, the rig drawn from above and from the side, and each light
//! with its position, its reported uncertainty ([`Calibration::light_sigma`], kept in
//! `calibration.json`) and, with ground truth, its error.

use std::fmt::Write as _;

use nalgebra::{Point3, Vector3};

use super::esc;
use crate::capture::Capture;
use crate::pipeline::Calibration;
use crate::rig::Light;

/// Which world plane a rig drawing shows.
#[derive(Clone, Copy)]
enum View {
    /// Seen from above: world x right, y up.
    Top,
    /// Seen from the side: world x right, z up.
    Side,
}

/// A point of the drawing: its world position and how to draw it.
struct Mark {
    at: Vector3<f64>,
    label: String,
    fill: &'static str,
}

/// The rig in one view: board, bound, camera with its optical axis, lights.
fn rig_svg(cap: &Capture, cal: &Calibration, view: View) -> String {
    let rig = &cal.rig;
    let world_from_cam = rig.cam_from_world.inverse();
    let cam = rig.camera_center_world().coords;
    let look = world_from_cam.rotation * Vector3::z();
    let center = rig.bound.map_or(Vector3::zeros(), |b| Vector3::from(b.center));
    let reach = rig.bound.map_or(0.1, |b| 2.0 * b.radius);
    let mut marks = vec![Mark { at: cam, label: format!("camera (z {:.2} m)", cam.z), fill: "#1565c0" }];
    for (i, l) in rig.lights.iter().enumerate() {
        let (at, fill) = match l {
            Light::Point { position: pos_cam } => {
                ((world_from_cam * Point3::from(*pos_cam)).coords, "#f9a825")
            }
            Light::Directional { direction: dir_cam } => {
                (center + reach * (world_from_cam.rotation * Vector3::from(*dir_cam)), "#ef6c00")
            }
        };
        let name = cap.light_names.get(i).cloned().unwrap_or_else(|| i.to_string());
        marks.push(Mark { at, label: name, fill });
    }
    let proj = |p: &Vector3<f64>| match view {
        View::Top => (p.x, p.y),
        View::Side => (p.x, p.z),
    };
    let board = cap.config.board.as_ref().filter(|_| rig.has_board).map(|b| {
        let s = b.square;
        (-s, -s, b.inner_corners[0] as f64 * s, b.inner_corners[1] as f64 * s)
    });
    let mut pts: Vec<(f64, f64)> = marks.iter().map(|m| proj(&m.at)).collect();
    if let Some((x0, y0, x1, y1)) = board {
        pts.push(proj(&Vector3::new(x0, y0, 0.0)));
        pts.push(proj(&Vector3::new(x1, y1, 0.0)));
    }
    if let Some(b) = rig.bound {
        let c = proj(&Vector3::from(b.center));
        pts.push((c.0 - b.radius, c.1 - b.radius));
        pts.push((c.0 + b.radius, c.1 + b.radius));
    }
    let (lo_x, hi_x) =
        pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (lo_y, hi_y) =
        pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let (size, margin) = (420.0, 34.0);
    let span = (hi_x - lo_x).max(hi_y - lo_y).max(1e-6);
    let s = (size - 2.0 * margin) / span;
    let mx = |x: f64| margin + (x - lo_x) * s;
    let my = |y: f64| size - margin - (y - lo_y) * s;
    let mut g = format!(
        r#"<svg class="plot" width="{size}" height="{size}" viewBox="0 0 {size} {size}" role="img">"#
    );
    if let Some((x0, y0, x1, y1)) = board {
        let (a, b) = (proj(&Vector3::new(x0, y0, 0.0)), proj(&Vector3::new(x1, y1, 0.0)));
        let hgt = ((b.1 - a.1) * s).abs().max(2.0);
        let _ = write!(
            g,
            r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{hgt:.1}" fill="#ddd" stroke="#555"/><text x="{:.1}" y="{:.1}" font-size="11">board</text>"##,
            mx(a.0),
            my(a.1.max(b.1)),
            (b.0 - a.0) * s,
            mx(a.0) + 3.0,
            my(a.1.max(b.1)) + if matches!(view, View::Top) { 13.0 } else { 14.0 }
        );
    }
    if let Some(b) = rig.bound {
        let c = proj(&Vector3::from(b.center));
        let _ = write!(
            g,
            r##"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" fill="#c8a06055" stroke="#a06020"><title>object bound, radius {:.0} mm</title></circle>"##,
            mx(c.0),
            my(c.1),
            b.radius * s,
            b.radius * 1e3
        );
    }
    let c = proj(&cam);
    let d = proj(&(cam + look * (45.0 / s)));
    let _ = write!(
        g,
        r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#1565c0" stroke-width="2"/>"##,
        mx(c.0),
        my(c.1),
        mx(d.0),
        my(d.1)
    );
    for (i, m) in marks.iter().enumerate() {
        let p = proj(&m.at);
        let r = if i == 0 { 6 } else { 4 };
        let _ = write!(
            g,
            r##"<circle cx="{:.1}" cy="{:.1}" r="{r}" fill="{}" stroke="#333"/><text x="{:.1}" y="{:.1}" font-size="10">{}</text>"##,
            mx(p.0),
            my(p.1),
            m.fill,
            mx(p.0) + 6.0,
            my(p.1) - 4.0,
            esc(&m.label)
        );
    }
    let what = match view {
        View::Top => "from above: world x right, y up",
        View::Side => "from the side: world x right, z up",
    };
    let _ = write!(
        g,
        r##"<text x="8" y="{:.0}" font-size="11" fill="#555">{what}; bar 5 cm</text><line x1="8" y1="{:.0}" x2="{:.1}" y2="{:.0}" stroke="#000" stroke-width="3"/></svg>"##,
        size - 6.0,
        size - 20.0,
        8.0 + 0.05 * s,
        size - 20.0
    );
    g
}

/// `±x` with the digits of `x`'s magnitude (two significant figures).
fn pm(x: f64) -> String {
    if !x.is_finite() {
        return "?".into();
    }
    let digits = (1 - x.abs().max(1e-12).log10().floor() as i32).clamp(0, 6) as usize;
    format!("&plusmn;{x:.digits$}")
}

/// The calibration section; `metrics` the evaluation's, for the errors against the truth.
pub(super) fn section(cap: &Capture, cal: &Calibration, metrics: Option<&serde_json::Value>) -> String {
    let rig = &cal.rig;
    let c = &rig.camera;
    let mut h = String::from("<h2 id='calibration'>Calibration</h2>");
    let _ = write!(
        h,
        "<p>Camera from {}, board pose from {}, lights from {}.</p><div class='row'><table class='num'><tr><th colspan='2'>intrinsics ({} x {} px)</th><th>1 &sigma;</th></tr>",
        esc(&cal.sources.camera),
        esc(&cal.sources.ground),
        esc(&cal.sources.lights),
        c.width,
        c.height
    );
    let sd = cal.intrinsics.as_ref().map(|r| &r.stddev);
    let sig = |v: Option<f64>| v.map_or_else(String::new, pm);
    for (name, v, s) in [
        ("f<sub>x</sub>", c.fx, sd.map(|s| s.fx)),
        ("f<sub>y</sub>", c.fy, sd.map(|s| s.fy)),
        ("c<sub>x</sub>", c.cx, sd.map(|s| s.cx)),
        ("c<sub>y</sub>", c.cy, sd.map(|s| s.cy)),
    ] {
        let _ = write!(h, "<tr><td>{name}</td><td>{v:.2} px</td><td>{}</td></tr>", sig(s));
    }
    for (k, name) in ["k1", "k2", "p1", "p2", "k3"].iter().enumerate() {
        let _ = write!(
            h,
            "<tr><td>{name}</td><td>{:.4}</td><td>{}</td></tr>",
            c.dist[k],
            sig(sd.and_then(|s| s.dist.get(k).copied()))
        );
    }
    h += "</table>";
    if let Some(ir) = &cal.intrinsics {
        let _ = write!(
            h,
            "<table class='num'><tr><th colspan='2'>fit ({} views)</th></tr><tr><td>RMS over used corners</td><td>{:.3} px</td></tr><tr><td>outlier corners</td><td>{}</td></tr><tr><td>held-out RMS</td><td>{}</td></tr>",
            ir.views.len(),
            ir.rms_px,
            ir.outliers.len(),
            if ir.model.k3_free { ir.model.heldout_rms_k3_free } else { ir.model.heldout_rms_k3_fixed }
                .map_or("not measured".into(), |v| format!("{v:.3} px"))
        );
        if let Some(cv) = &ir.cross_validation {
            let _ = write!(
                h,
                "<tr><td>two halves, where the corners are</td><td>median {:.2}, worst {:.2} px</td></tr><tr><td>two halves, whole image</td><td>median {:.2}, worst {:.2} px</td></tr>",
                cv.median_px, cv.worst_px, cv.median_full_image_px, cv.worst_full_image_px
            );
        }
        let _ = write!(
            h,
            "<tr><td>projection uncertainty</td><td>{:.2} px at the centre</td></tr></table></div><p class='small'>{}</p>",
            ir.projection_uncertainty.center_px,
            esc(&ir.model.reason)
        );
        let _ = write!(
            h,
            "<details><summary>Board detection per view (calib/, {} photos)</summary><table class='num'><tr><th>photo</th><th>detected</th><th>corners used</th><th>RMS</th><th>tilt</th><th></th></tr>",
            ir.views.len()
        );
        let vmax = ir.views.iter().map(|v| v.rms_px).fold(1e-9, f64::max);
        for v in &ir.views {
            let _ = write!(
                h,
                r#"<tr><td>{}</td><td>{}</td><td>{}</td><td>{:.3} px</td><td>{:.1} deg</td><td><div class="bar" style="width:{:.0}px"></div></td></tr>"#,
                esc(&v.file),
                if v.detected { "yes" } else { "no" },
                v.used,
                v.rms_px,
                v.tilt_deg,
                120.0 * v.rms_px / vmax
            );
        }
        h += "</table></details>";
        if let Some(board) = &cap.config.board {
            h += &super::residuals::board_views_html(ir, board, &ir.camera);
        }
    } else {
        h += "</div>";
    }
    let _ = write!(
        h,
        "<h3>The rig</h3><div class='row'>{}{}</div>",
        rig_svg(cap, cal, View::Top),
        rig_svg(cap, cal, View::Side)
    );
    h += &lights_table(cap, cal, metrics);
    h += &groups_table(cap);
    h
}

/// One row per light: position, distance to the bound centre, its reported 1-sigma
/// uncertainty (position in mm and in % of the distance, or direction in degrees) and, with
/// ground truth, its error.
/// Which lights lit each `lights/` photo (`[lights] groups`); empty with one light per photo.
fn groups_table(cap: &Capture) -> String {
    let Some(groups) = &cap.groups else { return String::new() };
    let mut h = format!(
        "<h3>Light groups</h3><p class='small'>{} photos in lights/, each lit by several of the {} lights together (<code>[lights] groups</code>); the masks split each photo into one mask per light.</p><table class='num'><tr><th>photo</th><th>lights lit</th></tr>",
        groups.len(),
        cap.light_count()
    );
    for (photo, g) in cap.lights.iter().zip(groups) {
        let names: Vec<String> =
            g.iter().map(|&j| cap.light_names.get(j).map_or_else(|| format!("#{j}"), |n| esc(n))).collect();
        let _ = write!(h, "<tr><td>{}</td><td>{}</td></tr>", esc(&photo.name), names.join(" + "));
    }
    h + "</table>"
}

fn lights_table(cap: &Capture, cal: &Calibration, metrics: Option<&serde_json::Value>) -> String {
    let rig = &cal.rig;
    let sigma = |i: usize| cal.light_sigma.get(i).copied().flatten().filter(|s| s.is_finite());
    let err_pct = |i: usize| metrics.and_then(|m| m["calibration"]["light_position_pct"].get(i)?.as_f64());
    let has_sigma = (0..rig.lights.len()).any(|i| sigma(i).is_some());
    let has_err = (0..rig.lights.len()).any(|i| err_pct(i).is_some());
    let world_from_cam = rig.cam_from_world.inverse();
    let center = rig.bound.map_or(Vector3::zeros(), |b| Vector3::from(b.center));
    let mut h = format!(
        "<details><summary>Lights ({}, {:?}{})</summary><table class='num'><tr><th>light</th><th>position, camera frame (m)</th><th>distance to the object</th>{}{}</tr>",
        rig.lights.len(),
        cap.config.lights.kind,
        sigma_summary(cal),
        if has_sigma { "<th>1 &sigma;</th>" } else { "" },
        if has_err { "<th>error vs truth</th>" } else { "" }
    );
    for (i, l) in rig.lights.iter().enumerate() {
        let name = cap.light_names.get(i).cloned().unwrap_or_else(|| i.to_string());
        let (pos, dist) = match l {
            Light::Point { position: pos_cam } => {
                let w = (world_from_cam * Point3::from(*pos_cam)).coords;
                (format!("[{:.3}, {:.3}, {:.3}]", pos_cam[0], pos_cam[1], pos_cam[2]), (w - center).norm())
            }
            Light::Directional { direction: dir_cam } => {
                (format!("direction [{:.3}, {:.3}, {:.3}]", dir_cam[0], dir_cam[1], dir_cam[2]), f64::NAN)
            }
        };
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{pos}</td><td>{}</td>",
            esc(&name),
            if dist.is_finite() { format!("{:.0} mm", dist * 1e3) } else { "at infinity".into() }
        );
        if has_sigma {
            let cell = match (sigma(i), l) {
                (None, _) => "given".to_string(),
                (Some(s), Light::Point { .. }) => format!("{:.1} mm ({:.1} %)", s * 1e3, 100.0 * s / dist),
                (Some(s), Light::Directional { .. }) => format!("{:.2} deg", s.to_degrees()),
            };
            let _ = write!(h, "<td>{cell}</td>");
        }
        if has_err {
            let _ = write!(
                h,
                "<td>{}</td>",
                err_pct(i).map_or("?".into(), |e| format!("{e:.2} % of its distance"))
            );
        }
        h += "</tr>";
    }
    h += "</table>";
    if !has_sigma {
        let _ =
            write!(h, "<p class='small'>No sigmas: the lights are from {}.</p>", esc(&cal.sources.lights));
    }
    h += "</details>";
    h
}

/// `; sigma median X, worst Y` over the lights with a sigma (in the summary line, so the
/// folded table still says how well the lights are known), or nothing.
fn sigma_summary(cal: &Calibration) -> String {
    let point = cal.rig.lights.first().is_some_and(|l| matches!(l, Light::Point { .. }));
    let mut s: Vec<f64> = cal.light_sigma.iter().flatten().copied().filter(|s| s.is_finite()).collect();
    if s.is_empty() {
        return String::new();
    }
    s.sort_by(f64::total_cmp);
    let (median, worst) = (s[s.len() / 2], s[s.len() - 1]);
    if point {
        format!("; 1 &sigma; median {:.1} mm, worst {:.1} mm", median * 1e3, worst * 1e3)
    } else {
        format!("; 1 &sigma; median {:.2} deg, worst {:.2} deg", median.to_degrees(), worst.to_degrees())
    }
}
