//! `umbra bench` on a tiny synthetic capture (96 x 72, 4 lights, draft preset) and a broken
//! one: the CSV's columns and rows, finite numbers, a failed stage recorded as a row, and
//! report.md's final numbers equal to what `umbra eval` prints for the same output folder.

use std::path::Path;
use std::process::Command;

use umbra::bench::{BenchOptions, CSV_COLUMNS};
use umbra::pipeline::{Quality, Settings};
use umbra::synth::scenes::SceneKind;
use umbra::synth::{synthesize, SynthOptions};

fn tiny_capture(dir: &Path) {
    let opts = SynthOptions {
        scene: SceneKind::Chair,
        width: 96,
        height: 72,
        lights: 4,
        calib_views: 1,
        spp: 4,
        spp_ambient: 16,
        given_camera: true,
        given_lights: true,
        ..SynthOptions::default()
    };
    synthesize(&opts, dir).unwrap();
}

/// `umbra eval` output line `name<pad>value unit` -> value.
fn eval_value(stdout: &str, name: &str) -> Option<String> {
    stdout.lines().find_map(|l| {
        let rest = l.strip_prefix(name)?;
        // Longer names share prefixes ("depth L1" / "depth L1 after ICP"): the value follows spaces only.
        let v = rest.trim_start();
        (rest.len() > v.len() && v.chars().next().is_some_and(|c| c.is_ascii_digit() || c == '-'))
            .then(|| v.split_whitespace().next().unwrap_or("").to_string())
    })
}

#[test]
fn bench_tiny_capture_and_a_broken_one() {
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("tiny");
    tiny_capture(&good);
    let bad = tmp.path().join("broken");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("capture.toml"), "this is not toml [").unwrap();
    let out = tmp.path().join("bench");
    let opts = BenchOptions {
        settings: Settings { quality: Quality::Draft, ..Settings::default() },
        out: out.clone(),
        every: 10,
        cues: Vec::new(),
    };
    let results = umbra::bench::run(&[bad.clone(), good.clone()], &opts).unwrap();
    assert_eq!(results.len(), 2);

    // The CSV: the documented columns, 6 stage rows per scene, checkpoint rows for the good one.
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), CSV_COLUMNS.join(","));
    let rows: Vec<Vec<String>> = lines.map(split_csv).collect();
    let col = |name: &str| CSV_COLUMNS.iter().position(|c| *c == name).unwrap();
    for r in &rows {
        assert_eq!(r.len(), CSV_COLUMNS.len(), "row {r:?}");
    }
    let of = |scene: &str, kind: &str| -> Vec<&Vec<String>> {
        rows.iter().filter(|r| r[col("scene")] == scene && r[col("kind")] == kind).collect()
    };
    let num = |r: &Vec<String>, c: &str| -> f64 {
        r[col(c)].parse::<f64>().unwrap_or_else(|_| panic!("{c} = {:?} in {r:?}", r[col(c)]))
    };

    let broken = of("broken", "stage");
    assert_eq!(broken.len(), 6);
    assert_eq!(broken[0][col("status")], "failed");
    assert!(broken[0][col("error")].contains("capture.toml"), "{:?}", broken[0]);
    assert!(broken[1..].iter().all(|r| r[col("status")] == "not run"));
    assert!(of("broken", "checkpoint").is_empty());

    let stages = of("tiny", "stage");
    let names: Vec<&str> = stages.iter().map(|r| r[col("stage")].as_str()).collect();
    assert_eq!(names, ["calibration", "masks", "reconstruction", "export", "evaluation", "report"]);
    for r in &stages {
        assert_eq!(r[col("status")], "ran", "{r:?}");
        let s = num(r, "seconds");
        assert!(s.is_finite() && s >= 0.0, "{r:?}");
        let peak = num(r, "peak_rss_mib");
        // A process holding the test harness and images is several MiB; under 8 GiB here.
        assert!(peak > 1.0 && peak < 8192.0, "{r:?}");
        assert!(r[col("error")].is_empty());
    }
    let cks = of("tiny", "checkpoint");
    // Draft: 2 levels of 30 steps; every 10 steps except at a level's start: 10, 20, 40, 50;
    // plus the hull first and the final result last.
    let labels: Vec<&str> = cks.iter().map(|r| r[col("label")].as_str()).collect();
    assert_eq!(labels, ["hull", "checkpoint", "checkpoint", "checkpoint", "checkpoint", "final"]);
    let steps: Vec<f64> = cks.iter().map(|r| num(r, "step")).collect();
    assert_eq!(steps, [0.0, 10.0, 20.0, 40.0, 50.0, 60.0]);
    let times: Vec<f64> = cks.iter().map(|r| num(r, "seconds")).collect();
    assert!(times.windows(2).all(|w| w[1] >= w[0]), "times {times:?}");
    for r in &cks {
        for c in ["depth_l1_m", "depth_l1_icp_m", "nmze", "normal_mae_deg", "chamfer_m", "fscore"] {
            let v = num(r, c);
            assert!(v.is_finite() && v >= 0.0, "{c} in {r:?}");
        }
    }

    // report.md's final row = `umbra eval OUT --gt CAPTURE/gt --samples 20000` (the draft
    // preset's samples), printed with the same 6 decimals.
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("tiny_error.svg") && out.join("tiny_error.svg").is_file());
    let svg = std::fs::read_to_string(out.join("tiny_error.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>") && svg.contains("<polyline"));
    // Every table's rows have as many cells as its header.
    let mut width: Option<usize> = None;
    for l in md.lines() {
        if !l.starts_with('|') {
            width = None;
            continue;
        }
        let n = l.replace("\\|", "").matches('|').count();
        match width {
            None => width = Some(n),
            Some(w) => assert_eq!(n, w, "row {l}"),
        }
    }
    let final_row: Vec<String> = md
        .lines()
        .find(|l| l.starts_with("| final |"))
        .unwrap()
        .split('|')
        .map(|c| c.trim().to_string())
        .collect();
    let run_out = out.join("tiny");
    let o = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args([
            "eval",
            run_out.to_str().unwrap(),
            "--gt",
            good.join("gt").to_str().unwrap(),
            "--samples",
            "20000",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    // Columns of the point table: | point | level | step | run s | recon s | depth L1 | ICP | nMZE | normal | Chamfer | F |
    for (cell, name) in [
        (6, "depth L1"),
        (7, "depth L1 after ICP"),
        (8, "nMZE"),
        (9, "normal MAE"),
        (10, "Chamfer"),
        (11, "F-score"),
    ] {
        let e = eval_value(&stdout, name).unwrap_or_else(|| panic!("{name} not in {stdout}"));
        assert_eq!(final_row[cell], e, "{name}: report {} eval {e}", final_row[cell]);
    }
}

/// Splits one CSV line (fields quoted when they hold commas or quotes).
fn split_csv(line: &str) -> Vec<String> {
    let (mut out, mut cur, mut quoted, mut chars) =
        (Vec::new(), String::new(), false, line.chars().peekable());
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => out.push(std::mem::take(&mut cur)),
            _ => cur.push(c),
        }
    }
    out.push(cur);
    out
}
