//! Ground and pin-light calibration sweeps (issue 10, item 1, lights part): synthetic
//! captures whose light ring is pushed low, far, or off the board, calibrated with
//! `calib::calibrate_rig` (given camera, board pose from `ground.png`, lights from pins).

use std::fmt::Write as _;
use std::panic::AssertUnwindSafe;

use nalgebra::{Point3, Vector3};
use umbra::calib::{calibrate_rig, RigOptions};
use umbra::capture::Capture;
use umbra::rig::Light;
use umbra::synth::scenes::{BoardLayout, SceneKind};
use umbra::synth::{self, SynthOptions};

const LIGHTS: usize = 4;

struct Row {
    label: String,
    plane_deg: f64,
    offset_mm: f64,
    err_pct: Vec<f64>,
    sigma_pct: Vec<f64>,
    notes: Vec<String>,
    problems: Vec<String>,
}

fn run(label: &str, elevation_deg: [f64; 2], distance_m: [f64; 2]) -> Row {
    let mut row = Row {
        label: label.into(),
        plane_deg: f64::NAN,
        offset_mm: f64::NAN,
        err_pct: vec![],
        sigma_pct: vec![],
        notes: vec![],
        problems: vec![],
    };
    let tmp = tempfile::tempdir().expect("temp dir");
    let opts = SynthOptions {
        scene: SceneKind::Sphere,
        width: 320,
        height: 240,
        lights: LIGHTS,
        spp: 4,
        spp_ambient: 4,
        calib_views: 0,
        given_camera: true,
        light_elevation_deg: elevation_deg,
        light_distance_m: distance_m,
        ..SynthOptions::default()
    };
    if let Err(e) = synth::synthesize(&opts, tmp.path()) {
        row.notes.push(format!("synth: {e}"));
        return row;
    }
    let cap = match Capture::load(tmp.path()) {
        Ok(c) => c,
        Err(e) => {
            row.notes.push(format!("load: {e}"));
            return row;
        }
    };
    let Ok(Some(truth)) = cap.ground_truth() else {
        row.problems.push("no truth".into());
        return row;
    };
    let Some(tp) = truth.cam_from_board() else {
        row.problems.push("no true board pose".into());
        return row;
    };
    let out = std::panic::catch_unwind(AssertUnwindSafe(|| calibrate_rig(&cap, &RigOptions::default())));
    let cal = match out {
        Err(_) => {
            row.problems.push("PANIC in calibrate_rig".into());
            return row;
        }
        Ok(Err(e)) => {
            let name = format!("{e:?}").split('(').next().unwrap_or("").to_string();
            row.notes.push(format!("{name}: {e}"));
            return row;
        }
        Ok(Ok(c)) => c,
    };
    if let Some(g) = &cal.ground {
        let nt = tp.rotation * Vector3::z();
        row.plane_deg = g.normal_cam.dot(&nt).clamp(-1.0, 1.0).acos().to_degrees();
        row.offset_mm = (g.d_m + nt.dot(&tp.translation.vector)).abs() * 1e3;
    }
    let centre = (tp * Point3::from(BoardLayout::default().centre())).coords;
    for (l, t) in cal.lights.iter().zip(&truth.lights_camera) {
        let t = Vector3::from(*t);
        let range = (t - centre).norm();
        match l.light {
            Light::Point { position } => {
                let p = Vector3::from(position);
                if !(p.iter().all(|v| v.is_finite()) && l.sigma.is_finite()) {
                    row.problems.push(format!("light {}: NaN or infinite", l.name));
                    continue;
                }
                let e = (p - t).norm();
                row.err_pct.push(100.0 * e / range);
                row.sigma_pct.push(100.0 * l.sigma / range);
                if e > 5.0 * l.sigma && e > 0.05 * range {
                    row.problems.push(format!(
                        "light {}: confident wrong answer, {:.1} % off at {:.1} sigma",
                        l.name,
                        100.0 * e / range,
                        e / l.sigma
                    ));
                }
            }
            Light::Directional { direction } => {
                let d = Vector3::from(direction).normalize();
                let ang = d.dot(&(t - centre).normalize()).clamp(-1.0, 1.0).acos();
                row.notes.push(format!("light {} directional, {:.2} deg off", l.name, ang.to_degrees()));
            }
        }
    }
    // Notes name the temporary capture's files: keep the part that says something.
    let prefix = format!("{}/", tmp.path().display());
    for n in &cal.notes {
        let n: String = n.replace(&prefix, "").chars().take(110).collect();
        if !row.notes.contains(&n) {
            row.notes.push(n);
        }
    }
    row
}

fn fmt_list(v: &[f64]) -> String {
    if v.is_empty() {
        return "-".into();
    }
    v.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>().join(", ")
}

/// Runs the light sweeps; appends markdown to `md`, problems to `problems`.
pub fn sweeps(md: &mut String, problems: &mut Vec<String>) {
    let t0 = std::time::Instant::now();
    let pts = [
        ("default ring (20-75 deg, 0.3-0.6 m)", [20.0, 75.0], [0.3, 0.6]),
        ("low: 5-10 deg, 0.4 m", [5.0, 10.0], [0.4, 0.4]),
        ("low: 5 deg, 0.4 m", [5.0, 5.0], [0.4, 0.4]),
        ("far: 30-60 deg, 2 m", [30.0, 60.0], [2.0, 2.0]),
        ("far: 30-60 deg, 10 m", [30.0, 60.0], [10.0, 10.0]),
    ];
    let mut rows = Vec::new();
    for (label, el, d) in pts {
        let t = std::time::Instant::now();
        let r = run(label, el, d);
        eprintln!("lights {label}: errors {} % ({:.1} s)", fmt_list(&r.err_pct), t.elapsed().as_secs_f64());
        for p in &r.problems {
            problems.push(format!("lights {label}: {p}"));
        }
        rows.push(r);
    }
    let _ = writeln!(md, "## Ground and pin lights on synthetic captures\n\n\
`umbra::synth` sphere scene, 320 x 240 px, {LIGHTS} lights on a ring at the elevations and distances shown, given camera, board pose from `ground.png`, lights from the three pins of `lightcal/` (`calib::calibrate_rig`, default options); {:.0} s. \
Light errors and reported sigmas are per light, in % of the light's distance to the board centre. \
At low elevations the pin shadows are long and leave the paper (the generator turns a light by up to 40 deg to keep two tips on the paper, then gives up).\n",
        t0.elapsed().as_secs_f64());
    let _ = writeln!(
        md,
        "| lights | plane err deg | plane offset mm | light err % | reported sigma % | errors / notes |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for r in &rows {
        let mut notes = r.notes.clone();
        notes.extend(r.problems.iter().map(|x| format!("**{x}**")));
        let _ = writeln!(
            md,
            "| {} | {:.4} | {:.3} | {} | {} | {} |",
            r.label,
            r.plane_deg,
            r.offset_mm,
            fmt_list(&r.err_pct),
            fmt_list(&r.sigma_pct),
            if notes.is_empty() { "-".into() } else { notes.join("; ").replace('|', "/") }
        );
    }
    md.push('\n');
}
