//! The reconstruction part of the report: the losses and the batch agreement against wall
//! time, from `recon_log.csv`, as SVG line plots, and beside them the error against the truth
//! over the same clock (`metrics.json` `error_vs_time`, drawn by [`crate::plot`]).

use std::fmt::Write as _;
use std::path::Path;

use super::esc;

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
        r##"<svg class="plot" width="{w}" height="{h}" viewBox="0 0 {w} {h}" role="img"><rect x="{m}" y="{m}" width="{}" height="{}" fill="none" stroke="#999"/>"##,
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

pub(super) fn read_log(path: &Path) -> Vec<[f64; 8]> {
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

/// The error against time of `metrics.json` (`error_vs_time`) as [`crate::plot`] draws it,
/// inline (no XML namespace: the HTML parser gives inline SVG its own); or why there is none.
fn error_plot(metrics: Option<&serde_json::Value>) -> String {
    let Some(series) = metrics.and_then(|m| m["error_vs_time"].as_array()).filter(|s| !s.is_empty()) else {
        let why = if metrics.is_some() {
            "metrics.json has no error against time (this OUT holds no recon_snapshots/)"
        } else {
            "the capture has no gt/, so the reconstruction's snapshots (recon_snapshots/) were not scored"
        };
        return format!("<p class='small' id='recon-error'>Error against time: none; {why}.</p>");
    };
    let panel = |key: &str| -> Vec<crate::plot::Point> {
        series
            .iter()
            .filter_map(|p| Some((p["secs"].as_f64()?, p[key].as_f64()?, p["label"].as_str().unwrap_or(""))))
            .collect()
    };
    let panels = [
        ("normal MAE (deg)", panel("normal_deg")),
        ("depth L1 (mm)", panel("depth_l1_mm")),
        ("missing (% of the true mask)", panel("missing_pct")),
    ];
    let svg = crate::plot::error_against_time(
        "error against the truth",
        &panels,
        "no point was scored",
        "reconstruction seconds",
    )
    .replacen(" xmlns=\"http://www.w3.org/2000/svg\"", "", 1);
    format!("<div id='recon-error'>{svg}</div>")
}

/// The reconstruction section: which cues were fitted, the loss plots and the error against
/// time (`metrics`: `metrics.json`, when the capture has `gt/`).
pub(super) fn section(out: &Path, metrics: Option<&serde_json::Value>) -> String {
    let log = read_log(&out.join("recon_log.csv"));
    if log.is_empty() {
        return String::new();
    }
    let shadow: Vec<(f64, f64)> = log.iter().map(|r| (r[2], r[3])).collect();
    let eik: Vec<(f64, f64)> = log.iter().map(|r| (r[2], r[4])).collect();
    let shading: Vec<(f64, f64)> = log.iter().filter(|r| r[7] > 0.0).map(|r| (r[2], r[7])).collect();
    let agree: Vec<(f64, f64)> = log.iter().map(|r| (r[2], 1.0 - r[6])).collect();
    // A recon.json that cannot be read leaves the line out; the export stage reports it.
    let cues = crate::pipeline::recorded_cues(out).ok().flatten().map(|c| c.reason);
    let last = log.last().map_or(0.0, |r| r[2]);
    let mut h = String::from("<h2 id='recon'>Reconstruction</h2>");
    if let Some(c) = cues {
        let _ = write!(h, "<p>Cues: {}.</p>", esc(&c));
    }
    let _ = write!(
        h,
        "<div class='row'>{}{}{}</div><p class='small'>{} steps in {last:.1} s; the losses' vertical axes logarithmic. recon_log.csv holds the losses. The error against the truth is that of the depth and normal maps (inside the true mask) of the carved hull at 0 s, of the grid every {} steps and at each level's end (recon_snapshots/), and of the result; metrics.json <code>error_vs_time</code> holds it.</p>",
        line_svg(
            &[
                ("shadow loss (Huber)", "#c62828", shadow),
                ("eikonal", "#2e7d32", eik),
                ("shading (relative residual)", "#6a1b9a", shading)
            ],
            "seconds",
            true
        ),
        line_svg(&[("1 - batch agreement", "#1565c0", agree)], "seconds", true),
        error_plot(metrics),
        log.len(),
        crate::pipeline::SNAPSHOT_EVERY_STEPS
    );
    h
}
