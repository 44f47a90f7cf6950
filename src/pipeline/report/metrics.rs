//! The errors against ground truth, from `metrics.json` (which stays the machine-readable
//! form): the headline numbers at the top of the report (depth L1, normal MAE, Chamfer,
//! F-score, in mm and in % of the bound diameter) and the full table with units.

use std::fmt::Write as _;

use serde_json::Value;

/// A value of `metrics.json` by its dotted path.
fn at<'a>(m: &'a Value, path: &str) -> Option<&'a Value> {
    path.split('.').try_fold(m, |v, k| v.get(k))
}

fn num(m: &Value, path: &str) -> Option<f64> {
    at(m, path)?.as_f64().filter(|v| v.is_finite())
}

/// How a metric is shown.
#[derive(Clone, Copy)]
enum Unit {
    /// Metres, shown in mm and in % of the diameter.
    Length,
    /// Degrees.
    Degrees,
    /// A fraction, shown in %.
    Fraction,
    /// A plain number with this many decimals.
    Plain(usize),
    /// A count.
    Count,
}

fn show(v: f64, unit: Unit, diameter_m: Option<f64>) -> (String, String) {
    match unit {
        Unit::Length => (
            format!("{:.2} mm", v * 1e3),
            diameter_m.map_or_else(String::new, |d| format!("{:.2} %", 100.0 * v / d)),
        ),
        Unit::Degrees => (format!("{v:.1} deg"), String::new()),
        Unit::Fraction => (format!("{:.1} %", 100.0 * v), String::new()),
        Unit::Plain(d) => (format!("{v:.d$}"), String::new()),
        Unit::Count => (format!("{v:.0}"), String::new()),
    }
}

/// The headline errors as cards: (label, value, detail) of depth L1, normal MAE, Chamfer and
/// F-score, each with the carved hull's when `metrics.json` holds it (`hull.<same path>`).
pub(super) fn headline(m: &Value, diameter_m: Option<f64>) -> String {
    let thr = num(m, "mesh.threshold_m");
    let items: [(&str, &str, Unit); 4] = [
        ("depth L1", "depth.l1.l1_m", Unit::Length),
        ("normal MAE", "normal.mae_deg", Unit::Degrees),
        ("Chamfer", "mesh.chamfer_m", Unit::Length),
        ("F-score", "mesh.fscore", Unit::Plain(3)),
    ];
    let mut h = String::from("<div class='cards'>");
    for (label, path, unit) in items {
        let Some(v) = num(m, path) else { continue };
        let (main, pct) = show(v, unit, diameter_m);
        let mut detail = match (unit, pct.is_empty()) {
            (Unit::Length, false) => format!("{pct} of the diameter"),
            _ if label == "F-score" => thr.map_or_else(String::new, |t| format!("at {:.1} mm", t * 1e3)),
            _ => String::new(),
        };
        if let Some(hull) = num(m, &format!("hull.{path}")) {
            let (hm, _) = show(hull, unit, diameter_m);
            let _ = write!(detail, "; carved hull {hm}");
        }
        let _ = write!(
            h,
            "<div class='card'><div class='label'>{label}</div><div class='value'>{main}</div><div class='small'>{detail}</div></div>"
        );
    }
    h + "</div>"
}

/// The rows of the full table: (group, name, path, unit).
const ROWS: &[(&str, &str, &str, Unit)] = &[
    ("depth", "L1", "depth.l1.l1_m", Unit::Length),
    ("depth", "L1 after ICP alignment", "depth.l1_icp.l1_m", Unit::Length),
    ("depth", "ICP rotation", "depth.l1_icp.icp.rotation_deg", Unit::Degrees),
    ("depth", "ICP RMS", "depth.l1_icp.icp.rms_m", Unit::Length),
    ("depth", "object pixels missed", "depth.l1.missing_fraction", Unit::Fraction),
    ("depth", "scored pixels", "depth.l1.pixels", Unit::Count),
    ("depth", "nMZE", "depth.nmze", Unit::Plain(4)),
    ("normals", "MAE", "normal.mae_deg", Unit::Degrees),
    ("normals", "median", "normal.median_deg", Unit::Degrees),
    ("mesh", "Chamfer", "mesh.chamfer_m", Unit::Length),
    ("mesh", "accuracy (estimate to truth)", "mesh.accuracy_m", Unit::Length),
    ("mesh", "completeness (truth to estimate)", "mesh.completeness_m", Unit::Length),
    ("mesh", "precision", "mesh.precision", Unit::Fraction),
    ("mesh", "recall", "mesh.recall", Unit::Fraction),
    ("mesh", "F-score", "mesh.fscore", Unit::Plain(3)),
    ("mesh", "F-score threshold", "mesh.threshold_m", Unit::Length),
    ("mesh", "surface samples", "mesh.samples", Unit::Count),
    ("shadows", "agreement", "shadow.agreement", Unit::Fraction),
    ("shadows", "agreement off edges", "shadow.agreement_off_edges", Unit::Fraction),
    ("calibration", "focal length", "calibration.focal_pct", Unit::Plain(3)),
    ("calibration", "principal point", "calibration.principal_point_px", Unit::Plain(2)),
    ("calibration", "board plane normal", "calibration.plane_normal_deg", Unit::Degrees),
    ("calibration", "board plane offset", "calibration.plane_offset_mm", Unit::Plain(2)),
];

/// The full table of `metrics.json` with units; `diameter_m` adds the % column.
pub(super) fn table(m: &Value, diameter_m: Option<f64>) -> String {
    let mut h = String::from(
        "<table class='num'><tr><th>group</th><th>metric</th><th>value</th><th>% of the diameter</th></tr>",
    );
    for &(group, name, path, unit) in ROWS {
        let Some(v) = num(m, path) else { continue };
        let (mut main, pct) = show(v, unit, diameter_m);
        // Units the file's own key names.
        if path.ends_with("_pct") {
            main += " %";
        } else if path.ends_with("_px") {
            main += " px";
        } else if path.ends_with("_mm") {
            main += " mm";
        }
        let _ = write!(h, "<tr><td>{group}</td><td>{name}</td><td>{main}</td><td>{pct}</td></tr>");
    }
    let lights: Vec<f64> = at(m, "calibration.light_position_pct")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default();
    if !lights.is_empty() {
        let mean = lights.iter().sum::<f64>() / lights.len() as f64;
        let worst = lights.iter().cloned().fold(0.0, f64::max);
        let reference = at(m, "calibration.light_reference").and_then(Value::as_str).unwrap_or("the object");
        let _ = write!(
            h,
            "<tr><td>calibration</td><td>light positions ({} lights)</td><td>mean {mean:.2} %, worst {worst:.2} %</td><td>of the distance to {}</td></tr>",
            lights.len(),
            super::esc(reference)
        );
    }
    if let Some(skipped) = at(m, "skipped").and_then(Value::as_array).filter(|a| !a.is_empty()) {
        let names: Vec<String> =
            skipped.iter().map(|s| s.as_str().map_or(s.to_string(), str::to_string)).collect();
        let _ = write!(h, "<tr><td>skipped</td><td colspan='3'>{}</td></tr>", super::esc(&names.join("; ")));
    }
    h + "</table>"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headline_in_mm_and_percent_of_the_diameter() {
        let m = serde_json::json!({
            // 4.116 mm: clear of a rounding boundary (4.115 printed as 4.11 or 4.12 by its binary value).
            "depth": {"l1": {"l1_m": 0.004116}},
            "normal": {"mae_deg": 22.02},
            "mesh": {"chamfer_m": 0.00302, "fscore": 0.505, "threshold_m": 0.00162},
        });
        let h = headline(&m, Some(0.162));
        assert!(h.contains("4.12 mm") && h.contains("2.54 % of the diameter"), "{h}");
        assert!(h.contains("22.0 deg") && h.contains("0.505") && h.contains("at 1.6 mm"), "{h}");
        let t = table(&m, Some(0.162));
        assert!(t.contains("<td>3.02 mm</td><td>1.86 %</td>"), "{t}");
    }
}
