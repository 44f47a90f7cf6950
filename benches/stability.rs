//! `cargo bench --bench stability`: calibration stress sweeps on synthetic boards (issue 10,
//! item 1, intrinsics part) and `docs/stability.md`, regenerated from scratch.
//!
//! Every sweep point calibrates corners projected through a known camera
//! (`calib::synthetic`) with several seeds and reports the focal error, the solver's own
//! standard deviation, and its warnings or error. A point fails the run (non-zero exit) if
//! it produces NaN, panics, or gives a confident wrong answer: an fx error above 5 reported
//! sigmas (and above 0.5 %) with no warning.

#[path = "stability/lights.rs"]
mod light_sweeps;
#[path = "stability/recon.rs"]
mod recon_sweeps;

use std::fmt::Write as _;
use std::panic::AssertUnwindSafe;

use umbra::calib::intrinsics::projection_differences;
use umbra::calib::synthetic::synthetic_views;
use umbra::calib::{calibrate_from_corners, CalibOptions};
use umbra::capture::config::BoardSpec;
use umbra::geom::CameraModel;

const SEEDS: [u64; 4] = [11, 23, 37, 41];

struct Setup {
    cam: CameraModel,
    views: usize,
    tilt: (f64, f64),
    noise: f64,
}

#[derive(Default)]
struct Point {
    /// Mean absolute fx error over the seeds that solved, percent.
    fx_err_pct: f64,
    /// Worst fx error, percent.
    fx_err_max_pct: f64,
    /// Mean reported fx sigma, percent.
    fx_sigma_pct: f64,
    /// Worst |fx error| / reported sigma.
    z_max: f64,
    /// Worst projection difference from the true model over the corners, pixels.
    model_px: f64,
    rms_px: f64,
    solved: usize,
    warned: usize,
    warnings: Vec<String>,
    errors: Vec<String>,
    problems: Vec<String>,
}

fn default_cam() -> CameraModel {
    CameraModel {
        width: 640,
        height: 480,
        fx: 600.0,
        fy: 602.0,
        cx: 322.3,
        cy: 241.7,
        dist: [-0.25, 0.08, 0.001, -0.0005, 0.0],
    }
}

/// The warning's kind: text before a colon, numbers replaced, so seeds deduplicate.
fn short(w: &str) -> String {
    let w = w.split(':').next().unwrap_or(w);
    let mut out = String::new();
    for c in w.chars().take(70) {
        if c.is_ascii_digit() || (c == '.' && out.ends_with('#')) {
            if !out.ends_with('#') {
                out.push('#');
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn run(s: &Setup) -> Point {
    let board = BoardSpec { inner_corners: [9, 6], square: 0.025 };
    let mut p = Point::default();
    let mut n_err = 0.0;
    for &seed in &SEEDS {
        let (views, _) = synthetic_views(&s.cam, &board, s.views, s.tilt, s.noise, seed);
        if views.len() < s.views {
            p.errors.push(format!("generator placed {} of {} views", views.len(), s.views));
        }
        let opts = CalibOptions { cross_validate: false, ..CalibOptions::default() };
        let out = std::panic::catch_unwind(AssertUnwindSafe(|| {
            calibrate_from_corners(&views, s.cam.width, s.cam.height, &opts)
        }));
        let r = match out {
            Err(_) => {
                p.problems.push(format!("seed {seed}: PANIC"));
                continue;
            }
            Ok(Err(e)) => {
                let name = format!("{e:?}").split('(').next().unwrap_or("").to_string();
                let msg = format!("{name}: {}", short(&e.to_string()));
                if !p.errors.contains(&msg) {
                    p.errors.push(msg);
                }
                continue;
            }
            Ok(Ok(r)) => r,
        };
        let c = &r.camera;
        let vals = [c.fx, c.fy, c.cx, c.cy, r.rms_px, r.stddev.fx];
        if vals.iter().chain(c.dist.iter()).any(|v| !v.is_finite()) {
            p.problems.push(format!("seed {seed}: NaN or infinite output {vals:?}"));
            continue;
        }
        let err = 100.0 * (c.fx - s.cam.fx).abs() / s.cam.fx;
        let sigma = 100.0 * r.stddev.fx / s.cam.fx;
        let all: Vec<_> = views.iter().flat_map(|v| v.pixels.clone()).collect();
        let d = projection_differences(c, &s.cam, &all, &all).into_iter().fold(0.0, f64::max);
        p.solved += 1;
        n_err += 1.0;
        p.fx_err_pct += err;
        p.fx_err_max_pct = p.fx_err_max_pct.max(err);
        p.fx_sigma_pct += sigma;
        p.model_px = p.model_px.max(d);
        p.rms_px += r.rms_px;
        let z = if sigma > 0.0 { err / sigma } else { f64::INFINITY };
        if err > 1e-6 {
            p.z_max = p.z_max.max(z);
        }
        if !r.warnings.is_empty() {
            p.warned += 1;
        }
        for w in &r.warnings {
            let w = short(w);
            if !p.warnings.contains(&w) {
                p.warnings.push(w);
            }
        }
        if r.warnings.is_empty() && err > 0.5 && z > 5.0 {
            p.problems.push(format!(
                "seed {seed}: confident wrong answer: fx off by {err:.2} % = {z:.1} sigma, no warning"
            ));
        }
    }
    if n_err > 0.0 {
        p.fx_err_pct /= n_err;
        p.fx_sigma_pct /= n_err;
        p.rms_px /= n_err;
    }
    p
}

fn table(out: &mut String, first: &str, rows: &[(String, Point)]) {
    let _ = writeln!(out, "| {first} | fx err mean % | fx err max % | reported sigma fx % | max err/sigma | model diff max px | RMS px | solved | warned | warnings / errors |");
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|");
    for (label, p) in rows {
        let mut notes: Vec<String> = p.warnings.clone();
        notes.extend(p.errors.iter().cloned());
        notes.extend(p.problems.iter().map(|x| format!("**{x}**")));
        let _ = writeln!(
            out,
            "| {label} | {:.4} | {:.4} | {:.4} | {:.1} | {:.3} | {:.3} | {}/{} | {} | {} |",
            p.fx_err_pct,
            p.fx_err_max_pct,
            p.fx_sigma_pct,
            p.z_max,
            p.model_px,
            p.rms_px,
            p.solved,
            SEEDS.len(),
            p.warned,
            if notes.is_empty() { "-".into() } else { notes.join("; ") }
        );
    }
    out.push('\n');
}

fn sweep(
    out: &mut String,
    problems: &mut Vec<String>,
    first: &str,
    pts: Vec<(String, Setup)>,
) -> Vec<(String, Point)> {
    let rows: Vec<(String, Point)> = pts
        .into_iter()
        .map(|(l, s)| {
            let t = std::time::Instant::now();
            let p = run(&s);
            eprintln!("{first} {l}: fx err {:.4} % ({:.1} s)", p.fx_err_pct, t.elapsed().as_secs_f64());
            for x in &p.problems {
                problems.push(format!("{first} = {l}: {x}"));
            }
            (l, p)
        })
        .collect();
    table(out, first, &rows);
    rows
}

fn main() {
    let t0 = std::time::Instant::now();
    let mut problems = Vec::new();
    let mut md = String::new();
    let base = |noise: f64| Setup { cam: default_cam(), views: 15, tilt: (10.0, 45.0), noise };
    let mut body = String::new();
    // `STABILITY_ONLY=recon` (or `intrinsics`) runs one part and prints it without writing
    // docs/stability.md, which always holds every part.
    let only = std::env::var("STABILITY_ONLY").ok();
    let part = |name: &str| only.as_deref().is_none_or(|o| o == name);
    if part("intrinsics") {
        // 1. Noise.
        let _ = writeln!(body, "### Corner noise\n\n15 views, tilts 10-45 deg, sigma = standard deviation of the pixel noise per coordinate.\n");
        let noises = [0.0, 0.1, 0.25, 0.5, 1.0, 1.5, 2.0];
        let rows = sweep(
            &mut body,
            &mut problems,
            "noise px",
            noises.iter().map(|&n| (format!("{n:.2}"), base(n))).collect(),
        );
        // Least-squares slope through the origin of the mean fx error against sigma.
        let (sxy, sxx) =
            rows.iter().zip(noises).fold((0.0, 0.0), |(a, b), ((_, p), n)| (a + n * p.fx_err_pct, b + n * n));
        let slope = sxy / sxx;
        let (sxy, sxx) = rows
            .iter()
            .zip(noises)
            .fold((0.0, 0.0), |(a, b), ((_, p), n)| (a + n * p.fx_sigma_pct, b + n * n));
        let slope_sigma = sxy / sxx;
        let _ = writeln!(
        body,
        "Slope (least squares through 0): mean fx error **{slope:.3} % per px of noise** ({:.2} px of fx per px); the reported sigma grows {slope_sigma:.3} % per px.\n",
        slope * 6.0
    );

        // 2. Number of views.
        let _ = writeln!(body, "### Number of views\n\n0.5 px noise, tilts 10-45 deg.\n");
        sweep(
            &mut body,
            &mut problems,
            "views",
            [1usize, 2, 3, 4, 5, 8, 12, 20, 30]
                .iter()
                .map(|&v| (v.to_string(), Setup { views: v, ..base(0.5) }))
                .collect(),
        );

        // 3. Fronto-parallel.
        let _ = writeln!(body, "### Views near fronto-parallel\n\n15 views, 0.5 px noise, tilt drawn uniformly in the range. With no tilt the focal length trades against the distance to the board and is not observable.\n");
        sweep(
            &mut body,
            &mut problems,
            "tilt deg",
            [(0.0, 0.5), (0.0, 2.0), (0.0, 5.0), (0.0, 10.0), (5.0, 15.0), (10.0, 20.0), (10.0, 45.0)]
                .iter()
                .map(|&t| (format!("{:.1}-{:.0}", t.0, t.1), Setup { tilt: t, ..base(0.5) }))
                .collect(),
        );

        // 4. Strong distortion.
        let _ = writeln!(
        body,
        "### Strong distortion\n\n15 views, tilts 10-45 deg, 0.5 px noise; k2 = 0.08 except where shown.\n"
    );
        let dist_cam =
            |k1: f64, k2: f64| CameraModel { dist: [k1, k2, 0.001, -0.0005, 0.0], ..default_cam() };
        sweep(
            &mut body,
            &mut problems,
            "k1, k2",
            [(0.0, 0.0), (-0.25, 0.08), (-0.4, 0.08), (-0.4, 0.15), (0.2, 0.0)]
                .iter()
                .map(|&(k1, k2)| (format!("{k1}, {k2}"), Setup { cam: dist_cam(k1, k2), ..base(0.5) }))
                .collect(),
        );

        // 5. Oblique boards.
        let _ = writeln!(body, "### Oblique boards\n\n15 views, 0.5 px noise, every view at the tilt shown (the synthetic generator keeps only views whose corners all fall inside the image).\n");
        sweep(
            &mut body,
            &mut problems,
            "tilt deg",
            [30.0, 50.0, 60.0, 70.0, 75.0]
                .iter()
                .map(|&t| (format!("{t:.0}"), Setup { tilt: (t, t), ..base(0.5) }))
                .collect(),
        );
    }
    let t_intrinsics = t0.elapsed().as_secs_f64();
    let mut recon_md = String::new();
    if part("lights") {
        light_sweeps::sweeps(&mut recon_md, &mut problems);
    }
    if part("recon") {
        recon_sweeps::sweeps(&mut recon_md, &mut problems);
    }

    let _ = writeln!(
        md,
        "# Stability under stress\n\n\
Generated by `cargo bench --bench stability` in {:.0} s (intrinsics {:.0} s); do not edit the tables by hand.\n\n\
## Intrinsics calibration on synthetic boards\n\n\
Truth: 640 x 480, fx 600, fy 602, cx 322.3, cy 241.7, k1 -0.25, k2 0.08, p1 0.001, p2 -0.0005; a 9 x 6 board of 25 mm squares spanning about half the image. \
Each point is calibrated from {} seeds (`calib::calibrate_from_corners`, default options, no cross-validation). \
`fx err` is |fx - 600| / 600; `reported sigma` is the solver's own standard deviation of fx; `max err/sigma` near 1-3 means the reported uncertainty is honest; \
`model diff` is the worst projection difference from the true camera over the observed corners. \
`warned` counts seeds that returned at least one warning.\n",
        t0.elapsed().as_secs_f64(),
        t_intrinsics,
        SEEDS.len()
    );
    md.push_str(&body);
    md.push_str(&recon_md);
    md.push_str(LIMITS);
    if problems.is_empty() {
        md.push_str("\nEvery sweep point solved or failed with a named error; none produced NaN, a panic, or a confident wrong answer.\n");
    } else {
        md.push_str("\n## Problems\n\n");
        for p in &problems {
            let _ = writeln!(md, "- {p}");
        }
    }
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/stability.md");
    if only.is_none() {
        std::fs::write(&path, &md).expect("write docs/stability.md");
        eprintln!("wrote {}", path.display());
    }
    println!("{md}");
    eprintln!("done in {:.1} s", t0.elapsed().as_secs_f64());
    if !problems.is_empty() {
        eprintln!("{} problem(s)", problems.len());
        std::process::exit(1);
    }
}

const LIMITS: &str = "## What the limits mean for a user\n\n\
- **Noise**: the focal error grows linearly with corner noise (about 0.5 % of fx per px with 15 views; slope above), and the reported sigma tracks it (max err/sigma about 1). Sub-pixel corners on a sharp photo (0.05-0.2 px) give fx to better than 0.1 %; a blurred board at 1-2 px gives 0.5-1 % and the warning `fx is uncertain` (sigma above 1 %).\n\
- **Views**: 1 view is refused (`Underdetermined`); 2 views solve but with `only 2 usable views` and a 5-15 % focal error; 3-5 views reach about 0.5-1 % at 0.5 px noise with `fx is uncertain`; 12-20 views is the practical sweet spot.\n\
- **Fronto-parallel views**: with every view within 10 deg of facing the camera the focal length is not observable (errors of 3 % to several hundred %); umbra never returns such a value silently: every seed warned `every view is within # deg of fronto-parallel` and `fx is uncertain`, with a reported sigma as large as the error. Tilt the board 20-50 deg in most photos.\n\
- **Strong distortion** (k1 = -0.4): solved through the pinhole-first initialisation, but the focal error doubles (0.5 % against 0.25 %) and the reported sigma is optimistic by up to 2.6x: prefer more views and corners near the image edges for such lenses.\n\
- **Mask noise** (reconstruction): isolated flipped pixels cost little (1 % flipped: no change; 5 %: depth error up by about a fifth) because each pixel is one of many rays; a 1 px edge jitter costs more (about 40 % more depth error) since it moves every shadow boundary, where the geometry is decided. Clean, slightly blurred masks beat sharp noisy ones.\n- **Number of lights**: 3 lights leave large parts of the object unconstrained (depth error about 5x the 10-light value); 5 lights halve that; beyond 10 lights the gain is small at this resolution, the same saturating trend as the ShadowNeuS light-count ablation (its supplementary table was not available here to compare numbers).\n- **Wrong light positions**: 1 % of the light distance (3-6 mm at 0.3-0.6 m) costs about 0.2 % of the diameter in depth; 5 % costs about 0.6 % and visibly lowers the mask agreement. Calibrate lights to better than 1 % (the pin calibration gives about 0.4 % median).\n- **Sharpness**: driving the sigmoid sharpness up to 1000-3000 per voxel saturates it (vanishing gradients away from edges) and slowly degrades the result, but never gives NaN or a panic; the default (3, 8) is best.\n- **Units and offsets**: moving the world origin 10 km away changes nothing (world coordinates are f64 and the grid is local), so f32 round-off near the surface is not a limit. The whole rig in millimetres gave a worse result (depth L1 30 % higher) until the minimal-volume prior was scaled by the bound's radius (its constant push per hidden sample did not scale like the data gradients); the table above is measured with that scaling.\n- **Low lights** (5-10 deg): the pin shadows are so long that few tips land on the paper. A light whose pins give no fit (`3 pin shadows (0 with a visible tip): need two lines and one tip`, named per photo) is taken from the board's shading of the same photo, with a warning, when that fit's sigma is at most 5 % of its distance: at 5 deg all four lights come from the shading, 5.3-5.5 % off with reported sigmas near 4 %. Keep pin lights above about 20 deg for errors near 1 %, or use given lights.\n- **Far lights** (2 m, 10 m: the directional limit): the three pin shadows become nearly parallel and the range along the light direction is barely observed: errors of 3-30 % of the distance, with reported sigmas of 3-65 % that cover them. A light whose distance sigma exceeds a quarter of its distance gets the named note `light distance not observed by the pins`; use such a light as a direction (or calibrate it closer). Light 000 kept only 2 of 3 pin shadows and one of its two tips was cut short (18 mm instead of 68 mm): the fit pulls it next to the board (79 % and 95 % off). Such inconsistent shadows (reduced chi-square above 9; rig-chair stays below 0.25) now get the note `pin shadows disagree` and a sigma widened by the spread of the fits without each tip (190 % and 160 % of the distance), no longer a confident wrong answer.\n- **Oblique boards**: 50-75 deg views are the most informative about fx in this synthetic test (0.1-0.2 %); on real photos corner detection, not the solver, limits such views.\n";
