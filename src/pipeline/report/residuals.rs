//! The board detections of the camera calibration, one thumbnail-sized SVG per `calib/`
//! view: the board's inner corners where the calibrated camera puts them (each view's pose
//! and the intrinsics of `calibration.json`), and each corner's reprojection residual as an
//! arrow from the detected corner toward the model's reprojection, magnified by one factor for
//! every view and stated with a scale arrow.
//!
//! A photo pixel `(u, v)` (pixel centres at integers, `docs/conventions.md`) is drawn at
//! `((u + 0.5) s, (v + 0.5) s)` with `s = THUMB_WIDTH_PX / width`; a residual `r` (projected
//! minus detected) is an arrow from `detected` to `detected + M r`, `M` chosen so that the
//! median residual is about [`ARROW_TARGET_PX`] long on screen, rounded down to 1, 2 or 5 times
//! a power of ten.

use std::fmt::Write as _;

use nalgebra::{Point3, Vector2};

use super::esc;
use crate::calib::intrinsics::{board_points, ViewReport};
use crate::calib::IntrinsicsReport;
use crate::capture::config::BoardSpec;
use crate::geom::{pose_from_rt, CameraModel};

/// At most this many views are drawn (the worst by RMS, in file order), so a capture with many
/// calibration photos keeps a short page.
pub(super) const MAX_VIEWS: usize = 12;

/// Width of one view's drawing, CSS pixels.
const THUMB_WIDTH_PX: f64 = 200.0;

/// On-screen length of the median residual's arrow, CSS pixels: longer than its 3 px head, so
/// that most arrows show a direction (scaled by the 95th percentile instead, fixtures/chair's
/// median arrow was 1.5 px, shorter than its head), and short against the 13 px between
/// corners of its board at this size.
const ARROW_TARGET_PX: f64 = 5.0;

/// Arrows are clipped to this length (an outlier, or the solver's 1e6 px for a corner behind
/// the camera), so a few bad corners do not cover the drawing; their colour marks outliers.
const MAX_DRAWN_PX: f64 = 4.0 * ARROW_TARGET_PX;

/// The largest of 1, 2, 5 times a power of ten that is at most `x` (`x > 0`).
fn nice_floor(x: f64) -> f64 {
    let p = 10f64.powf(x.log10().floor());
    [5.0, 2.0, 1.0].into_iter().map(|m| m * p).find(|&v| v <= x * (1.0 + 1e-9)).unwrap_or(p)
}

/// A view that can be drawn: its report, pose and one residual per board corner.
fn drawable(v: &ViewReport, n_corners: usize) -> bool {
    v.detected && v.pose.is_some() && v.residuals_px.len() == n_corners
}

/// The views drawn: at most [`MAX_VIEWS`], the worst by RMS when there are more, in file order.
fn chosen(ir: &IntrinsicsReport, n_corners: usize) -> Vec<&ViewReport> {
    let mut views: Vec<(usize, &ViewReport)> =
        ir.views.iter().enumerate().filter(|(_, v)| drawable(v, n_corners)).collect();
    if views.len() > MAX_VIEWS {
        views.sort_by(|a, b| b.1.rms_px.total_cmp(&a.1.rms_px));
        views.truncate(MAX_VIEWS);
        views.sort_by_key(|(i, _)| *i);
    }
    views.into_iter().map(|(_, v)| v).collect()
}

/// The board detections with their residual arrows, or nothing when the calibration has no
/// per-corner residuals (camera given, or a `calibration.json` written before they were kept).
pub(super) fn board_views_html(ir: &IntrinsicsReport, board: &BoardSpec, cam: &CameraModel) -> String {
    let pts = board_points(board);
    let views = chosen(ir, pts.len());
    if views.is_empty() || cam.width == 0 {
        return String::new();
    }
    let s = THUMB_WIDTH_PX / cam.width as f64;
    let thumb_h = cam.height as f64 * s;
    let mut norms: Vec<f64> = views
        .iter()
        .flat_map(|v| v.residuals_px.iter().map(|r| Vector2::from(*r).norm()))
        .filter(|n| n.is_finite() && *n < 1e5)
        .collect();
    norms.sort_by(f64::total_cmp);
    let median = norms.get(norms.len() / 2).copied().unwrap_or(0.0);
    let magnify = if median > 0.0 { nice_floor(ARROW_TARGET_PX / (median * s)) } else { 1.0 };
    // The scale arrow: a round residual drawn up to the clipping length, long enough to
    // measure the others by.
    let scale_px = nice_floor(MAX_DRAWN_PX / (magnify * s));
    let (n0, n1) = (board.inner_corners[0] as usize, board.inner_corners[1] as usize);
    let outline = [0, n0 - 1, n0 * n1 - 1, n0 * (n1 - 1)];
    let mut h = format!(
        "<h3>Board detections</h3><p class='small'>{} of the {} calib/ views{}: the board's inner corners where the calibrated camera puts them, each with an arrow from the detected corner toward the model's reprojection, magnified {magnify} times (the scale arrow under each view is {scale_px} px of residual); red: corners rejected as outliers; arrows longer than {MAX_DRAWN_PX:.0} px are cut to that.</p><div class='row boards'>",
        views.len(),
        ir.views.len(),
        if views.len() < ir.views.iter().filter(|v| drawable(v, pts.len())).count() {
            ", the worst by RMS"
        } else {
            ""
        }
    );
    for (k, v) in views.iter().enumerate() {
        let Some(pose) = v.pose.as_ref().map(|p| pose_from_rt(&p.r, &p.t)) else { continue };
        let at = |u: Vector2<f64>| ((u.x + 0.5) * s, (u.y + 0.5) * s);
        let projected: Vec<Option<Vector2<f64>>> =
            pts.iter().map(|p| cam.project(&(pose * Point3::from(*p)))).collect();
        let outlier = |ci: usize| ir.outliers.iter().any(|o| o.file == v.file && o.corner == ci);
        let id = format!("rv{k}");
        let _ = write!(
            h,
            r##"<figure><svg class="plot" width="{THUMB_WIDTH_PX:.0}" height="{:.0}" viewBox="0 0 {THUMB_WIDTH_PX:.0} {:.0}" role="img"><defs>"##,
            thumb_h + 16.0,
            thumb_h + 16.0
        );
        // One arrowhead per colour (a marker's fill cannot follow its line's stroke everywhere).
        for (tag, colour) in [("b", "#1565c0"), ("r", "#d32f2f"), ("k", "#000")] {
            let _ = write!(
                h,
                r##"<marker id="{id}{tag}" viewBox="0 0 6 6" refX="5" refY="3" markerWidth="3" markerHeight="3" orient="auto"><path d="M0,0L6,3L0,6z" fill="{colour}"/></marker>"##
            );
        }
        h += "</defs>";
        let corners: Vec<(f64, f64)> =
            outline.iter().filter_map(|&i| projected.get(i).copied().flatten().map(at)).collect();
        if corners.len() == 4 {
            let d: Vec<String> = corners.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
            let _ = write!(h, r##"<polygon points="{}" fill="#eef2f8" stroke="#99a"/>"##, d.join(" "));
        }
        for (ci, (p, r)) in projected.iter().zip(&v.residuals_px).enumerate() {
            let Some(p) = p else { continue };
            let r = Vector2::from(*r);
            let detected = p - r;
            let mut arrow = r * magnify * s;
            if arrow.norm() > MAX_DRAWN_PX {
                arrow *= MAX_DRAWN_PX / arrow.norm();
            }
            let (x0, y0) = at(detected);
            let (colour, tag) = if outlier(ci) { ("#d32f2f", "r") } else { ("#1565c0", "b") };
            let _ = write!(
                h,
                r##"<circle cx="{x0:.1}" cy="{y0:.1}" r="0.8" fill="#555"/><line x1="{x0:.1}" y1="{y0:.1}" x2="{:.1}" y2="{:.1}" stroke="{colour}" stroke-width="1.2" marker-end="url(#{id}{tag})"/>"##,
                x0 + arrow.x,
                y0 + arrow.y
            );
        }
        let bar = scale_px * magnify * s;
        let _ = write!(
            h,
            r##"<line x1="6" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#000" stroke-width="1.2" marker-end="url(#{id}k)"/><text x="{:.1}" y="{:.1}" font-size="10">{scale_px} px</text></svg><figcaption>{}: RMS {:.3} px, {} of {} corners used</figcaption></figure>"##,
            6.0 + bar,
            10.0 + bar,
            thumb_h + 11.0,
            esc(&v.file),
            v.rms_px,
            v.used,
            pts.len(),
            y = thumb_h + 8.0
        );
    }
    h + "</div>"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_floor_steps_one_two_five() {
        for (x, want) in [(7.3, 5.0), (2.0, 2.0), (1.99, 1.0), (0.034, 0.02), (480.0, 200.0), (1.0, 1.0)] {
            assert!((nice_floor(x) - want).abs() < 1e-12 * want, "{x}: {} != {want}", nice_floor(x));
        }
    }
}
