//! The bench's writers: `results.csv` (one row per stage and checkpoint) and `report.md`.

use super::{io_err, BenchError, BenchOptions, SceneResult, PUBLISHED};

/// The columns of `results.csv`.
pub const CSV_COLUMNS: [&str; 21] = [
    "scene",
    "kind",
    "stage",
    "status",
    "seconds",
    "cpu_seconds",
    "bench_seconds",
    "peak_rss_mib",
    "start_rss_mib",
    "mem_method",
    "label",
    "level",
    "step",
    "recon_seconds",
    "depth_l1_m",
    "depth_l1_icp_m",
    "nmze",
    "normal_mae_deg",
    "chamfer_m",
    "fscore",
    "error",
];

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\"").replace(['\n', '\r'], " "))
    } else {
        s.to_string()
    }
}

fn opt(v: Option<f64>, prec: usize) -> String {
    v.filter(|x| x.is_finite()).map_or_else(String::new, |x| format!("{x:.prec$}"))
}

/// `results.csv`: one `stage` row per stage and one `checkpoint` row per scored point.
pub fn results_csv(results: &[SceneResult]) -> String {
    let mut csv = CSV_COLUMNS.join(",") + "\n";
    for r in results {
        for s in &r.stages {
            let row = [
                csv_field(&r.name),
                "stage".into(),
                s.stage.name().into(),
                s.status.clone(),
                opt(s.seconds, 4),
                opt(s.cpu_seconds, 4),
                format!("{:.4}", s.bench_seconds),
                opt(s.peak_rss_mib, 1),
                opt(s.start_rss_mib, 1),
                s.mem_method.name().into(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                csv_field(s.error.as_deref().unwrap_or("")),
            ];
            csv += &(row.join(",") + "\n");
        }
        for c in &r.checkpoints {
            let mut row = vec![
                csv_field(&r.name),
                "checkpoint".into(),
                "reconstruction".into(),
                String::new(),
                format!("{:.4}", c.seconds),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                c.label.clone(),
                c.level.map_or_else(String::new, |l| l.to_string()),
                c.step.to_string(),
                format!("{:.4}", c.recon_seconds),
            ];
            row.extend(c.scores.fields().iter().map(|(_, v)| opt(*v, 6)));
            row.push(String::new());
            csv += &(row.join(",") + "\n");
        }
    }
    csv
}

fn md(v: Option<f64>, prec: usize) -> String {
    v.filter(|x| x.is_finite()).map_or_else(|| "–".into(), |x| format!("{x:.prec$}"))
}

fn md_cell(s: &str) -> String {
    s.replace('|', "\\|").replace(['\n', '\r'], " ")
}

/// `report.md`.
pub fn report_md(results: &[SceneResult], opts: &BenchOptions) -> String {
    let mut s = String::from("# umbra bench\n\n");
    s += &format!(
        "Quality preset `{}`, checkpoints every {} reconstruction steps, {} threads. Every stage of \
         `umbra run` is forced to run. Times exclude the bench's own work (see the notes at the end); \
         errors are `umbra eval`'s metrics.\n\n",
        format!("{:?}", opts.settings.quality).to_lowercase(),
        opts.every,
        rayon::current_num_threads()
    );
    let ds: Vec<&SceneResult> = results.iter().filter(|r| r.deepshadow.is_some()).collect();
    if !ds.is_empty() {
        s += "## DeepShadow scenes beside the published numbers\n\n";
        s += "Published: ShadowNeuS supplementary, Tables 2 and 4 (lower is better). umbra's depth L1 is \
              after ICP alignment, in the scene's own units, and also rescaled as ShadowNeuS's loader does \
              (true depth cloud into a sphere of radius 0.7; scale computed here, so approximate).\n\n";
        s += "| scene | metric | DeepShadow | ShadowNeuS | umbra |\n|---|---|---|---|---|\n";
        for r in &ds {
            let key = r.deepshadow.as_deref().unwrap_or("");
            let pubd = PUBLISHED.iter().find(|(n, _)| *n == key).map(|(_, v)| *v);
            let fin = r.checkpoints.iter().find(|c| c.label == "final").map(|c| c.scores);
            let failed = r.stages.iter().find(|x| x.status == "failed").and_then(|x| x.error.clone());
            let first = std::cell::Cell::new(true);
            let umbra = |v: Option<f64>, prec: usize| match (&fin, &failed) {
                (Some(_), _) => md(v, prec),
                (None, Some(e)) if first.replace(false) => format!("failed: {}", md_cell(e)),
                (None, Some(_)) => "failed".into(),
                (None, None) => "–".into(),
            };
            let p = |i: usize, j: usize| {
                pubd.map_or("–".into(), |v| format!("{}", if j == 0 { v[i].0 } else { v[i].1 }))
            };
            let l1 = fin.and_then(|f| f.depth_l1_icp_m);
            let l1_scaled = match (l1, r.shadowneus_scale) {
                (Some(v), Some(k)) => Some(v * k),
                _ => None,
            };
            // Rows in this order: `umbra` names the failure in the first one only.
            let rows = [
                ("depth L1 (ICP), scene units".to_string(), Some(0), l1, 4),
                (format!("depth L1 (ICP), ×{}", md(r.shadowneus_scale, 4)), None, l1_scaled, 4),
                ("normal MAE (deg)".to_string(), Some(1), fin.and_then(|f| f.normal_mae_deg), 2),
                ("nMZE".to_string(), Some(2), fin.and_then(|f| f.nmze), 4),
            ];
            for (metric, published, v, prec) in rows {
                // The DeepShadow and ShadowNeuS columns, empty on the rescaled row.
                let cols = published.map_or("|".to_string(), |i| format!("{} | {}", p(i, 0), p(i, 1)));
                s += &format!("| {} | {metric} | {cols} | {} |\n", r.name, umbra(v, prec));
            }
        }
        s += "\n";
    }
    for r in results {
        s += &format!("## {}\n\nCapture `{}`, outputs `{}`", r.name, r.capture.display(), r.out.display());
        if let Some(d) = &r.deepshadow {
            s += &format!(" (DeepShadow scene `{d}`)");
        }
        s +=
            ".\n\n| stage | status | wall s | CPU s | peak RSS MiB | RSS at start MiB | bench s excluded | error |\n\
               |---|---|---|---|---|---|---|---|\n";
        for st in &r.stages {
            s += &format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
                st.stage,
                st.status,
                md(st.seconds, 2),
                md(st.cpu_seconds, 2),
                md(st.peak_rss_mib, 1),
                md(st.start_rss_mib, 1),
                if st.bench_seconds > 0.0 { format!("{:.3}", st.bench_seconds) } else { String::new() },
                md_cell(st.error.as_deref().unwrap_or(""))
            );
        }
        if !r.checkpoints.is_empty() {
            s += "\n| point | level | step | run s | recon s | depth L1 m | depth L1 ICP m | nMZE | normal MAE deg | Chamfer m | F-score |\n\
                   |---|---|---|---|---|---|---|---|---|---|---|\n";
            for c in &r.checkpoints {
                let e = &c.scores;
                s += &format!(
                    "| {} | {} | {} | {:.2} | {:.2} | {} | {} | {} | {} | {} | {} |\n",
                    c.label,
                    c.level.map_or_else(String::new, |l| l.to_string()),
                    c.step,
                    c.seconds,
                    c.recon_seconds,
                    md(e.depth_l1_m, 6),
                    md(e.depth_l1_icp_m, 6),
                    md(e.nmze, 6),
                    md(e.normal_mae_deg, 6),
                    md(e.chamfer_m, 6),
                    md(e.fscore, 6)
                );
            }
            s += &format!(
                "\nThe `final` row is `{}/metrics.json`; `umbra eval {} --gt {}/gt --samples {}` gives the same \
                 numbers.\n",
                r.out.display(),
                r.out.display(),
                r.capture.display(),
                r.mesh_samples
            );
            s += &format!("\n![error against time]({}_error.svg)\n", r.name);
        }
        for e in &r.errors {
            s += &format!("\n- problem: {}\n", md_cell(e));
        }
        s += "\n";
    }
    s += "## Notes\n\n\
          - **Wall time** per stage is `umbra run`'s own timing of the stage minus the bench's work inside it \
          (writing each checkpoint grid to disk, the `bench s excluded` column). Checkpoints and the hull are \
          exported and scored after the run. `run s` of a point is calibration + masks + the reconstruction's \
          clock at that point; for `final` also the export. `hull` is the carved visual hull of the finest level \
          (shown at the start of the reconstruction; its carving time is not separated).\n\
          - **CPU s** is the process's user + system time during the stage (all threads, the bench's \
          work included); where other work shares the machine it is steadier than wall time.\n\
          - **Peak memory**: `/proc/self/clear_refs` is written `5` as a stage starts, resetting the kernel's \
          high-water mark of the resident set to the current size; `VmHWM` at the stage's end is the peak \
          resident memory of the whole process during the stage (it includes what earlier stages still hold: \
          `RSS at start`). Where the reset is refused the value is `ru_maxrss`, the peak so far (an upper \
          bound); `results.csv` column `mem_method` says which.\n\
          - A failed stage is a row with its error; the stages after it are `not run`.\n";
    s
}

pub(super) fn write_outputs(results: &[SceneResult], opts: &BenchOptions) -> Result<(), BenchError> {
    let p = opts.out.join("results.csv");
    crate::io::write_atomic(&p, results_csv(results).as_bytes()).map_err(io_err(&p))?;
    let p = opts.out.join("report.md");
    crate::io::write_atomic(&p, report_md(results, opts).as_bytes()).map_err(io_err(&p))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::{CheckpointRow, ErrorScores, StageRow};
    use crate::pipeline::Stage;

    fn scene(final_scores: Option<ErrorScores>, failed: Option<&str>) -> SceneResult {
        let stages = failed
            .map(|e| {
                vec![StageRow {
                    status: "failed".into(),
                    error: Some(e.into()),
                    ..StageRow::not_run(Stage::Reconstruction)
                }]
            })
            .unwrap_or_default();
        let checkpoints = final_scores
            .map(|scores| {
                vec![CheckpointRow {
                    label: "final".into(),
                    level: None,
                    step: 450,
                    recon_seconds: 30.0,
                    seconds: 31.0,
                    scores,
                }]
            })
            .unwrap_or_default();
        SceneResult {
            name: "cactus".into(),
            capture: "cap".into(),
            out: "out".into(),
            deepshadow: Some("cactus".into()),
            stages,
            checkpoints,
            mesh_samples: 0,
            errors: Vec::new(),
            shadowneus_scale: Some(0.5),
        }
    }

    fn opts() -> BenchOptions {
        BenchOptions { settings: Default::default(), out: "bench".into(), every: 50, cues: Vec::new() }
    }

    #[test]
    fn deepshadow_rows_beside_the_published_numbers() {
        let scores = ErrorScores {
            depth_l1_icp_m: Some(0.012),
            normal_mae_deg: Some(13.91),
            nmze: Some(0.0148),
            ..Default::default()
        };
        let md = report_md(&[scene(Some(scores), None)], &opts());
        for row in [
            "| cactus | depth L1 (ICP), scene units | 0.0091 | 0.0063 | 0.0120 |\n",
            "| cactus | depth L1 (ICP), ×0.5000 | | | 0.0060 |\n",
            "| cactus | normal MAE (deg) | 20.79 | 20.02 | 13.91 |\n",
            "| cactus | nMZE | 0.1001 | 0.0392 | 0.0148 |\n",
        ] {
            assert!(md.contains(row), "{row} not in\n{md}");
        }
        // A failed run names its error in the first row only.
        let md = report_md(&[scene(None, Some("no shadow ray meets the bound"))], &opts());
        assert!(md.contains("| cactus | depth L1 (ICP), scene units | 0.0091 | 0.0063 | failed: no shadow ray meets the bound |\n"), "{md}");
        assert!(md.contains("| cactus | nMZE | 0.1001 | 0.0392 | failed |\n"), "{md}");
    }
}
