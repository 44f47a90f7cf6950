//! Reconstruction stress sweeps (issue 10, item 2): a small synthetic chair capture with
//! truth masks, reconstructed with a small config after one perturbation per point.

use std::fmt::Write as _;
use std::panic::AssertUnwindSafe;

use nalgebra::{Translation3, Vector3};
use umbra::capture::Capture;
use umbra::eval::{self, EvalOptions};
use umbra::export::{self, ExportOptions};
use umbra::recon::input::{self, MaskSource};
use umbra::recon::{self as recon, ReconConfig, ReconInput, SdfGrid};
use umbra::rig::{Bound, Ground, Light, Rig};
use umbra::rng::SplitMix64;
use umbra::synth::scenes::SceneKind;
use umbra::synth::{self, SynthOptions};

/// Lights rendered; the light-count sweep takes evenly spaced subsets.
pub const LIGHTS: usize = 20;
/// Lights used by every sweep except the light-count one.
const BASE_LIGHTS: usize = 10;

pub struct Fixture {
    _tmp: tempfile::TempDir,
    pub cap: Capture,
    pub inp: ReconInput,
}

pub fn fixture() -> Fixture {
    let tmp = tempfile::tempdir().expect("temp dir");
    let opts = SynthOptions {
        scene: SceneKind::Chair,
        width: 128,
        height: 96,
        lights: LIGHTS,
        spp: 4,
        spp_ambient: 4,
        calib_views: 0,
        given_camera: true,
        given_lights: true,
        ..SynthOptions::default()
    };
    synth::synthesize(&opts, tmp.path()).expect("synthesize");
    let cap = Capture::load(tmp.path()).expect("load synthetic capture");
    let inp = input::from_capture(&cap, MaskSource::Truth).expect("recon input");
    Fixture { _tmp: tmp, cap, inp }
}

pub fn small_config() -> ReconConfig {
    ReconConfig { levels: vec![32, 64], steps: vec![60, 60], batch: 4096, ..ReconConfig::default() }
}

/// Keeps `n` of the lights, evenly spaced in the rendered order.
fn subset(inp: &ReconInput, n: usize) -> ReconInput {
    let total = inp.masks.len();
    let idx: Vec<usize> = (0..n).map(|k| k * total / n).collect();
    let mut out = inp.clone();
    out.masks = idx.iter().map(|&i| inp.masks[i].clone()).collect();
    out.rig.lights = idx.iter().map(|&i| inp.rig.lights[i]).collect();
    out.confidence = inp.confidence.as_ref().map(|c| idx.iter().map(|&i| c[i].clone()).collect());
    out
}

#[derive(Default)]
pub struct Point {
    /// Depth L1 in % of the bound diameter.
    depth_pct: f64,
    missing_pct: f64,
    normal_deg: f64,
    /// Chamfer in % of the bound diameter.
    chamfer_pct: f64,
    fscore: f64,
    /// Re-rendered masks against the (unperturbed) truth masks, %.
    agreement_pct: f64,
    seconds: f64,
    notes: Vec<String>,
    problems: Vec<String>,
}

/// Reconstructs `inp` and scores against the truth; `back` maps the result into the
/// fixture's world frame and units (identity except for the scale and offset sweeps).
fn run(
    fx: &Fixture,
    inp: &ReconInput,
    cfg: &ReconConfig,
    back: &dyn Fn(SdfGrid) -> SdfGrid,
    truth_masks: &ReconInput,
) -> Point {
    let mut p = Point::default();
    let t = std::time::Instant::now();
    let out = std::panic::catch_unwind(AssertUnwindSafe(|| recon::reconstruct(inp, cfg, |_, _, _| {})));
    p.seconds = t.elapsed().as_secs_f64();
    let out = match out {
        Err(_) => {
            p.problems.push("PANIC in reconstruct".into());
            return p;
        }
        Ok(Err(e)) => {
            let name = format!("{e:?}").split('(').next().unwrap_or("").to_string();
            p.notes.push(format!("{name}: {e}"));
            return p;
        }
        Ok(Ok(o)) => o,
    };
    if out.grid.values.iter().any(|v| !v.is_finite()) {
        p.problems.push("NaN or infinite SDF sample".into());
        return p;
    }
    if out.log.iter().any(|r| !(r.shadow.is_finite() && r.eikonal.is_finite() && r.smooth.is_finite())) {
        p.problems.push("NaN or infinite loss".into());
    }
    let grid = back(out.grid);
    let rig = &fx.inp.rig;
    let diameter = 2.0 * rig.bound.map_or(f64::NAN, |b| b.radius);
    let tmp = tempfile::tempdir().expect("temp dir");
    let eopts = ExportOptions::default();
    if let Err(e) = export::write_all(&grid, rig, tmp.path(), &eopts) {
        p.notes.push(format!("export: {e}"));
        return p;
    }
    let opts =
        EvalOptions { board: fx.cap.config.board.clone(), mesh_samples: 10_000, ..EvalOptions::default() };
    match eval::evaluate(tmp.path(), &fx.cap.gt, &opts) {
        Err(e) => p.notes.push(format!("evaluate: {e}")),
        Ok(m) => {
            if let Some(d) = &m.depth {
                p.depth_pct = d.l1.l1_m.map_or(f64::NAN, |v| 100.0 * v / diameter);
                p.missing_pct = 100.0 * d.l1.missing_fraction;
            }
            p.normal_deg = m.normal.as_ref().and_then(|n| n.mae_deg).unwrap_or(f64::NAN);
            if let Some(ms) = &m.mesh {
                p.chamfer_pct = 100.0 * ms.chamfer_m / diameter;
                p.fscore = ms.fscore;
            }
        }
    }
    let rendered = recon::render_shadow_masks(&grid, truth_masks, cfg);
    let (mut agree, mut total) = (0usize, 0usize);
    for (r, m) in rendered.iter().zip(&truth_masks.masks) {
        for (a, b) in r.iter().zip(m) {
            total += 1;
            agree += usize::from((*a > 0.5) == (*b > 0.5));
        }
    }
    p.agreement_pct = 100.0 * agree as f64 / total.max(1) as f64;
    for (what, v) in [("depth", p.depth_pct), ("normal", p.normal_deg), ("chamfer", p.chamfer_pct)] {
        if !v.is_finite() {
            p.problems.push(format!("{what} metric is not finite"));
        }
    }
    p
}

fn table(out: &mut String, first: &str, rows: &[(String, Point)]) {
    let _ = writeln!(out, "| {first} | depth L1 % diam | missing % | normal MAE deg | Chamfer % diam | F-score | mask agreement % | time s | errors / warnings |");
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|");
    for (label, p) in rows {
        let mut notes = p.notes.clone();
        notes.extend(p.problems.iter().map(|x| format!("**{x}**")));
        let _ = writeln!(
            out,
            "| {label} | {:.2} | {:.1} | {:.1} | {:.2} | {:.3} | {:.2} | {:.1} | {} |",
            p.depth_pct,
            p.missing_pct,
            p.normal_deg,
            p.chamfer_pct,
            p.fscore,
            p.agreement_pct,
            p.seconds,
            if notes.is_empty() { "-".into() } else { notes.join("; ") }
        );
    }
    out.push('\n');
}

fn id(g: SdfGrid) -> SdfGrid {
    g
}

/// Flips `frac` of the pixels of every mask (fixed seed).
fn flip(inp: &ReconInput, frac: f64, seed: u64) -> ReconInput {
    let mut out = inp.clone();
    let mut rng = SplitMix64::new(seed);
    for m in &mut out.masks {
        for v in m.iter_mut() {
            if rng.next_f64() < frac {
                *v = 1.0 - *v;
            }
        }
    }
    out
}

/// Every pixel takes the value of a random neighbour within `r` px (moves edges only).
fn jitter(inp: &ReconInput, r: i64, seed: u64) -> ReconInput {
    let mut out = inp.clone();
    let (w, h) = (inp.width as i64, inp.height as i64);
    let mut rng = SplitMix64::new(seed);
    let span = (2 * r + 1) as usize;
    for (dst, src) in out.masks.iter_mut().zip(&inp.masks) {
        for y in 0..h {
            for x in 0..w {
                let dx = rng.below(span) as i64 - r;
                let dy = rng.below(span) as i64 - r;
                let (sx, sy) = ((x + dx).clamp(0, w - 1), (y + dy).clamp(0, h - 1));
                dst[(y * w + x) as usize] = src[(sy * w + sx) as usize];
            }
        }
    }
    out
}

/// Moves every point light by `frac` of its distance to the bound centre, random direction.
fn displace_lights(inp: &ReconInput, frac: f64, seed: u64) -> ReconInput {
    let mut out = inp.clone();
    let c = inp.rig.bound.map_or([0.0; 3], |b| b.center);
    let c_cam = (inp.rig.cam_from_world * nalgebra::Point3::from(c)).coords;
    let mut rng = SplitMix64::new(seed);
    for l in &mut out.rig.lights {
        if let Light::Point { position } = l {
            let p = Vector3::from(*position);
            let dir = loop {
                let v =
                    Vector3::new(rng.next_f64(), rng.next_f64(), rng.next_f64()) * 2.0 - Vector3::repeat(1.0);
                let n = v.norm();
                if n > 1e-3 && n <= 1.0 {
                    break v / n;
                }
            };
            *position = (p + dir * frac * (p - c_cam).norm()).into();
        }
    }
    out
}

/// The whole rig in units `k` times smaller (k = 1000: metres to millimetres).
fn scale_rig(rig: &Rig, k: f64) -> Rig {
    let mut r = rig.clone();
    r.cam_from_world.translation.vector *= k;
    for l in &mut r.lights {
        if let Light::Point { position } = l {
            *position = (Vector3::from(*position) * k).into();
        }
    }
    if let Ground::Plane { d, .. } = &mut r.ground {
        *d *= k;
    }
    r.bound = r.bound.map(|b| Bound { center: b.center.map(|x| x * k), radius: b.radius * k });
    r
}

fn unscale(g: SdfGrid, k: f64) -> SdfGrid {
    SdfGrid {
        origin: g.origin.map(|x| x / k),
        voxel: g.voxel / k,
        truncation: (g.truncation as f64 / k) as f32,
        values: g.values.iter().map(|&v| (v as f64 / k) as f32).collect(),
        ..g
    }
}

/// The world frame moved by `off` metres: world coordinates of the object become ~`off`.
fn offset_rig(rig: &Rig, off: [f64; 3]) -> Rig {
    let mut r = rig.clone();
    let t = Translation3::new(-off[0], -off[1], -off[2]);
    r.cam_from_world = rig.cam_from_world * t;
    r.bound = r
        .bound
        .map(|b| Bound { center: [b.center[0] + off[0], b.center[1] + off[1], b.center[2] + off[2]], ..b });
    r
}

fn unoffset(g: SdfGrid, off: [f64; 3]) -> SdfGrid {
    SdfGrid { origin: [g.origin[0] - off[0], g.origin[1] - off[1], g.origin[2] - off[2]], ..g }
}

fn sweep(
    body: &mut String,
    problems: &mut Vec<String>,
    first: &str,
    pts: Vec<(String, Point)>,
) -> Vec<(String, Point)> {
    for (l, p) in &pts {
        eprintln!(
            "recon {first} {l}: depth {:.2} % agreement {:.2} % ({:.1} s)",
            p.depth_pct, p.agreement_pct, p.seconds
        );
        for x in &p.problems {
            problems.push(format!("recon {first} = {l}: {x}"));
        }
    }
    table(body, first, &pts);
    pts
}

/// Runs every reconstruction sweep; appends markdown to `md`, problems to `problems`.
pub fn sweeps(md: &mut String, problems: &mut Vec<String>) {
    let t0 = std::time::Instant::now();
    let fx = fixture();
    let cfg = small_config();
    let base = subset(&fx.inp, BASE_LIGHTS);
    let mut body = String::new();

    let _ = writeln!(body, "### Mask noise\n\n{BASE_LIGHTS} lights; flipped pixels are drawn independently per light and pixel (seed 5); edge jitter replaces each pixel by a random neighbour within 1 px. Mask agreement is against the clean masks.\n");
    let pts = vec![
        ("clean".to_string(), run(&fx, &base, &cfg, &id, &base)),
        ("1 % flipped".to_string(), run(&fx, &flip(&base, 0.01, 5), &cfg, &id, &base)),
        ("5 % flipped".to_string(), run(&fx, &flip(&base, 0.05, 5), &cfg, &id, &base)),
        ("edge jitter 1 px".to_string(), run(&fx, &jitter(&base, 1, 5), &cfg, &id, &base)),
    ];
    sweep(&mut body, problems, "mask perturbation", pts);

    let _ = writeln!(body, "### Number of lights\n\nEvenly spaced subsets of the {LIGHTS} rendered lights (elevations 20-75 deg).\n");
    let pts = [3usize, 5, 10, 20]
        .iter()
        .map(|&n| {
            let s = subset(&fx.inp, n);
            (n.to_string(), run(&fx, &s, &cfg, &id, &s))
        })
        .collect();
    sweep(&mut body, problems, "lights", pts);

    let _ = writeln!(body, "### Wrong light positions\n\n{BASE_LIGHTS} lights, each moved by the fraction shown of its distance to the object centre, in a random direction (seed 7); the true masks are kept.\n");
    let pts = [0.0, 0.01, 0.05]
        .iter()
        .map(|&e| (format!("{:.0} %", e * 100.0), run(&fx, &displace_lights(&base, e, 7), &cfg, &id, &base)))
        .collect();
    sweep(&mut body, problems, "light error", pts);

    let _ = writeln!(body, "### Sharpness\n\n{BASE_LIGHTS} lights; `ReconConfig.sharpness_voxels` (start, end) of the sigmoid that turns the SDF along a shadow ray into a mask value, in 1/voxel.\n");
    let pts = [(3.0f32, 8.0f32), (20.0, 60.0), (100.0, 300.0), (1000.0, 3000.0)]
        .iter()
        .map(|&s| {
            let c = ReconConfig { sharpness_voxels: s, ..cfg.clone() };
            (format!("{}, {}", s.0, s.1), run(&fx, &base, &c, &id, &base))
        })
        .collect();
    sweep(&mut body, problems, "sharpness", pts);

    let _ = writeln!(body, "### Scene scale and offset\n\n{BASE_LIGHTS} lights. *mm*: the whole rig (camera translation, lights, ground, bound) in millimetres, the result scaled back to metres. *offset*: the world origin moved so the object sits at the coordinates shown (f32 round-off of world coordinates near the surface), the result moved back.\n");
    let k = 1000.0;
    let mm = ReconInput { rig: scale_rig(&base.rig, k), ..base.clone() };
    let mut pts = vec![
        ("metres".to_string(), run(&fx, &base, &cfg, &id, &base)),
        ("millimetres".to_string(), run(&fx, &mm, &cfg, &|g| unscale(g, k), &base)),
    ];
    for off in [100.0, 10_000.0] {
        let o = [off, off, 0.0];
        let moved = ReconInput { rig: offset_rig(&base.rig, o), ..base.clone() };
        pts.push((format!("offset {off} m"), run(&fx, &moved, &cfg, &|g| unoffset(g, o), &base)));
    }
    let rows = sweep(&mut body, problems, "units", pts);
    let (m, mm) = (&rows[0].1, &rows[1].1);
    let d_rel = (mm.depth_pct - m.depth_pct).abs() / m.depth_pct.max(1e-9);
    let _ = writeln!(body, "Millimetres against metres: depth L1 differs by {:.2} % of its value, Chamfer by {:.2} %, mask agreement by {:.3} points.\n", 100.0 * d_rel, 100.0 * (mm.chamfer_pct - m.chamfer_pct).abs() / m.chamfer_pct.max(1e-9), (mm.agreement_pct - m.agreement_pct).abs());
    if d_rel > 0.05 {
        // A finding, not a failure of the run: no NaN and no silent wrong unit, but the
        // result is not unit-free.
        let _ = writeln!(body, "**Finding**: the result is not unit-free (more than 5 % apart).\n");
    } else {
        // The minimal-volume prior used to be a constant push per hidden sample while the
        // data gradients scale as 1 / length (mm was 30 % worse); it is now scaled by the
        // bound radius (`recon::SHRINK_REFERENCE_RADIUS_M`).
        let _ = writeln!(body, "Unit-free within 5 %: the minimal-volume prior is scaled by the bound's radius (`recon::SHRINK_REFERENCE_RADIUS_M`); before that, millimetres were 30 % worse.\n");
    }

    let _ = writeln!(md, "## Reconstruction on a synthetic chair\n\n\
Capture: `umbra::synth` chair, 128 x 96 px, {LIGHTS} point lights, truth masks (`gt/shadow`), true rig. \
Config: levels [32, 64], steps [60, 60], batch 4096, otherwise `ReconConfig::default()`; {:.0} s for all sweeps. \
Depth L1 and Chamfer are in % of the bound diameter ({:.0} mm); mask agreement re-renders the result's shadows for the clean masks' lights.\n",
        t0.elapsed().as_secs_f64(), 2e3 * fx.inp.rig.bound.map_or(0.0, |b| b.radius));
    md.push_str(&body);
}
