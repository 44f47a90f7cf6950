//! Error against time as a self-contained SVG, written by hand: one panel per metric that has
//! values, seconds on x, linear axes from 0 (time) and from the smallest to the largest value
//! (error), points joined in time order; a point labelled `hull` is drawn hollow, `final`
//! filled larger. `umbra bench` (its `<scene>_error.svg`) and the report's reconstruction
//! section draw with it.

const PANEL_W: f64 = 420.0;
const PANEL_H: f64 = 220.0;
const MARGIN_L: f64 = 70.0;
const MARGIN_R: f64 = 20.0;
const MARGIN_T: f64 = 30.0;
const MARGIN_B: f64 = 40.0;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// Tick label with about three significant digits.
fn tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e4).contains(&a) {
        format!("{v:.2e}")
    } else {
        let digits = (2 - a.log10().floor() as i32).max(0) as usize;
        format!("{v:.digits$}")
    }
}

/// (seconds, value, point label).
pub type Point<'a> = (f64, f64, &'a str);

/// A panel: its title and its points (non-finite ones are left out).
pub type Panel<'a> = (&'a str, Vec<Point<'a>>);

/// The plot titled `title` of the panels with points, x axis named `x_label`; `empty` is the
/// message drawn when no panel has one.
pub fn error_against_time(title: &str, panels: &[Panel], empty: &str, x_label: &str) -> String {
    let panels: Vec<(&str, Vec<Point>)> = panels
        .iter()
        .map(|(name, pts)| {
            (*name, pts.iter().copied().filter(|p| p.0.is_finite() && p.1.is_finite()).collect())
        })
        .filter(|(_, p): &(&str, Vec<Point>)| !p.is_empty())
        .collect();
    let width = MARGIN_L + PANEL_W + MARGIN_R;
    let n = panels.len().max(1) as f64;
    let height = 30.0 + n * (MARGIN_T + PANEL_H + MARGIN_B);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" \
         viewBox=\"0 0 {width} {height}\" font-family=\"sans-serif\" font-size=\"11\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{}\" y=\"20\" font-size=\"14\" text-anchor=\"middle\">{}</text>\n",
        width / 2.0,
        esc(title)
    );
    if panels.is_empty() {
        s += &format!("<text x=\"{MARGIN_L}\" y=\"70\">{}</text>\n", esc(empty));
    }
    let t_max = panels.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)).fold(0.0f64, f64::max).max(1e-9);
    for (k, (name, pts)) in panels.iter().enumerate() {
        let y0 = 30.0 + k as f64 * (MARGIN_T + PANEL_H + MARGIN_B) + MARGIN_T;
        let (lo, hi) =
            pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
        let (lo, hi) =
            if hi - lo > 1e-12 * hi.abs().max(1e-30) { (lo, hi) } else { (lo * 0.9, hi * 1.1 + 1e-12) };
        let x = |t: f64| MARGIN_L + t / t_max * PANEL_W;
        let y = |v: f64| y0 + PANEL_H - (v - lo) / (hi - lo) * PANEL_H;
        s += &format!(
            "<rect x=\"{MARGIN_L}\" y=\"{y0}\" width=\"{PANEL_W}\" height=\"{PANEL_H}\" fill=\"none\" stroke=\"#888\"/>\n\
             <text x=\"{MARGIN_L}\" y=\"{}\">{}</text>\n",
            y0 - 8.0,
            esc(name)
        );
        for i in 0..=4 {
            let f = i as f64 / 4.0;
            let (tv, vv) = (f * t_max, lo + f * (hi - lo));
            s += &format!(
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>\n\
                 <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>\n\
                 <line x1=\"{MARGIN_L}\" x2=\"{:.1}\" y1=\"{:.1}\" y2=\"{:.1}\" stroke=\"#eee\"/>\n",
                x(tv),
                y0 + PANEL_H + 15.0,
                tick(tv),
                MARGIN_L - 5.0,
                y(vv) + 4.0,
                tick(vv),
                MARGIN_L + PANEL_W,
                y(vv),
                y(vv)
            );
        }
        s += &format!(
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>\n",
            MARGIN_L + PANEL_W / 2.0,
            y0 + PANEL_H + 32.0,
            esc(x_label)
        );
        let mut order: Vec<&Point> = pts.iter().collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0));
        let line: Vec<String> = order.iter().map(|p| format!("{:.1},{:.1}", x(p.0), y(p.1))).collect();
        s += &format!(
            "<polyline points=\"{}\" fill=\"none\" stroke=\"#1f77b4\" stroke-width=\"1.5\"/>\n",
            line.join(" ")
        );
        for p in &order {
            let (r, fill) = match p.2 {
                "hull" => (4.0, "white"),
                "final" => (5.0, "#d62728"),
                _ => (3.0, "#1f77b4"),
            };
            s += &format!(
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"{r}\" fill=\"{fill}\" stroke=\"#1f77b4\"><title>{} {:.1} s: {}</title></circle>\n",
                x(p.0),
                y(p.1),
                p.2,
                p.0,
                tick(p.1)
            );
        }
    }
    s += "</svg>\n";
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_have_three_significant_digits() {
        assert_eq!(tick(0.0), "0");
        assert_eq!(tick(12.345), "12.3");
        assert_eq!(tick(0.01234), "0.0123");
        assert_eq!(tick(1.5e-5), "1.50e-5");
    }

    #[test]
    fn one_panel_per_metric_with_points() {
        let pts = vec![(0.0, 3.0, "hull"), (1.0, 2.0, "snapshot"), (2.0, 1.0, "final"), (3.0, f64::NAN, "x")];
        let s = error_against_time("t", &[("a", pts), ("b", vec![])], "none", "seconds");
        assert_eq!(s.matches("<polyline").count(), 1, "the empty panel is left out");
        assert_eq!(s.matches("<circle").count(), 3, "the NaN point is left out");
        assert!(s.contains("fill=\"white\" stroke") && s.contains("#d62728"), "hull hollow, final filled");
        let none = error_against_time("t", &[("a", vec![])], "nothing scored", "seconds");
        assert!(none.contains("nothing scored") && !none.contains("<circle"));
    }
}
