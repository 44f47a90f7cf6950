//! `umbra bench`'s error-against-time plot of one scene ([`crate::plot`]): one panel per
//! metric that has values (depth L1 after ICP, normal MAE, Chamfer distance), run seconds on
//! x; the hull point hollow, the final result filled larger.

use super::{CheckpointRow, SceneResult};

type Metric = (&'static str, fn(&CheckpointRow) -> Option<f64>);

const METRICS: [Metric; 3] = [
    ("depth L1 after ICP (m)", |c| c.scores.depth_l1_icp_m),
    ("normal MAE (deg)", |c| c.scores.normal_mae_deg),
    ("Chamfer (m)", |c| c.scores.chamfer_m),
];

/// The plot of `r`; a short message panel when nothing was scored.
pub fn error_plot(r: &SceneResult) -> String {
    let panels: Vec<crate::plot::Panel> = METRICS
        .iter()
        .map(|(name, f)| {
            let pts =
                r.checkpoints.iter().filter_map(|c| f(c).map(|v| (c.seconds, v, c.label.as_str()))).collect();
            (*name, pts)
        })
        .collect();
    let why = r.errors.first().map_or("no scored checkpoint", String::as_str);
    crate::plot::error_against_time(
        &format!("{}: error against run time", r.name),
        &panels,
        why,
        "run seconds",
    )
}
