//! Lambertian photometric stereo on a matte sphere with light directions from
//! `umbra calibrate lights`, scored against the sphere's own normals: the real-photo check
//! of `method = "spheres"` (docs/calib.md, uw-spheres).
//!
//! ```sh
//! cargo run --release --example spheres_ps -- LIGHTS.json MASK.png IMAGE... [--encoding srgb|linear]
//! ```
//!
//! The images are in the order of the lights in `LIGHTS.json`. Per pixel inside the mask's
//! circle (fitted to the mask's outline), `I_j = n . g_j`-style least squares
//! `min_g sum_j (I_j - l_j . g)^2` over the lights that light it (`I_j` above
//! [`SHADOW_SHARE`] of the pixel's brightest: an attached shadow breaks the linear model;
//! at least 3 lights), `n = g / |g|`. The truth at pixel `(u, v)` is the sphere's normal
//! `((u - cu) / r, (v - cv) / r, -sqrt(1 - rho^2))` under the orthographic view the lights
//! were found with. Prints the mean, median and 95th percentile of the angle between them.

use std::path::PathBuf;

use nalgebra::{Matrix3, Vector3};
use umbra::calib::lights::spheres::outline::detect_outlines;
use umbra::capture::config::Encoding;
use umbra::capture::image_io::load_linear;

/// Share of a pixel's brightest value below which a light counts as not lighting it.
const SHADOW_SHARE: f32 = 0.1;
/// Share of the mask's radius scored (the outermost ring is a pixel or two wide and mixes the
/// background in).
const SCORED_SHARE: f64 = 0.98;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let mut encoding = Encoding::Srgb;
    if let Some(i) = args.iter().position(|a| a == "--encoding") {
        encoding = match args.get(i + 1).map(String::as_str) {
            Some("linear") => Encoding::Linear,
            Some("srgb") => Encoding::Srgb,
            other => return Err(format!("--encoding srgb|linear, got {other:?}").into()),
        };
        args.drain(i..i + 2);
    }
    let mut shadow_share = SHADOW_SHARE;
    if let Some(i) = args.iter().position(|a| a == "--shadow") {
        shadow_share = args.get(i + 1).and_then(|v| v.parse().ok()).ok_or("--shadow SHARE (a number)")?;
        args.drain(i..i + 2);
    }
    if args.len() < 5 {
        return Err("usage: spheres_ps LIGHTS.json MASK.png IMAGE... (three or more images)".into());
    }
    let lights: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&args[0])?)?;
    let dirs: Vec<Vector3<f64>> = lights["lights"]
        .as_array()
        .ok_or("LIGHTS.json has no `lights`")?
        .iter()
        .map(|l| {
            let d = &l["direction_cam"];
            let v = |k: usize| d[k].as_f64().ok_or("a light has no direction_cam");
            Ok::<_, &str>(Vector3::new(v(0)?, v(1)?, v(2)?))
        })
        .collect::<Result<_, _>>()?;
    let images: Vec<PathBuf> = args[2..].iter().map(PathBuf::from).collect();
    if images.len() != dirs.len() {
        return Err(format!("{} images for {} lights", images.len(), dirs.len()).into());
    }
    let mask = load_linear(&PathBuf::from(&args[1]), Encoding::Linear)?.to_grey();
    let (w, h) = (mask.width as usize, mask.height as usize);
    let o = detect_outlines(&mask.data, w, h, 1).map_err(|e| format!("{}: {e}", args[1]))?.remove(0);
    let imgs: Vec<Vec<f32>> = images
        .iter()
        .map(|p| load_linear(p, encoding).map(|i| i.to_grey().data))
        .collect::<Result<_, _>>()?;
    let [cu, cv] = o.centre_px;
    let errs = solve_and_score(&imgs, &dirs, (w, h), [cu, cv, o.radius_px], shadow_share);
    // The reverse check: each light fitted to the grey ball's known normals,
    // `I = n . s_j` over its lit pixels; `s_j / |s_j|` against the chrome ball's direction.
    let mut fitted = Vec::with_capacity(dirs.len());
    for (j, (im, l)) in imgs.iter().zip(&dirs).enumerate() {
        let mut ata = Matrix3::zeros();
        let mut atb = Vector3::zeros();
        for y in 0..h {
            for x in 0..w {
                let (nx, ny) = ((x as f64 - cu) / o.radius_px, (y as f64 - cv) / o.radius_px);
                let rho2 = nx * nx + ny * ny;
                let i = y * w + x;
                let top = imgs.iter().map(|im| im[i]).fold(0f32, f32::max);
                if rho2 > SCORED_SHARE * SCORED_SHARE || im[i] <= shadow_share.max(0.2) * top {
                    continue;
                }
                let n = Vector3::new(nx, ny, -(1.0 - rho2).sqrt());
                ata += n * n.transpose();
                atb += n * im[i] as f64;
            }
        }
        if let Some(sj) = ata.lu().solve(&atb) {
            println!(
                "light {j}: grey-ball fit {:.2} deg from the chrome direction, strength {:.3}",
                sj.angle(l).to_degrees(),
                sj.norm()
            );
            fitted.push(sj);
        }
    }
    println!("circle centre [{cu:.2}, {cv:.2}] px radius {:.2} px ({encoding:?})", o.radius_px);
    print_errors("lights from the chrome ball", errs)?;
    // The Lambertian model's own floor on these photos: the same solve with every light
    // fitted to the ball's true normals, so no light error is left in it.
    if fitted.len() == dirs.len() {
        let floor = solve_and_score(&imgs, &fitted, (w, h), [cu, cv, o.radius_px], shadow_share);
        print_errors("lights fitted to the grey ball's own normals", floor)?;
    }
    Ok(())
}

/// Per-pixel least squares `min_g sum_j (I_j - l_j . g)^2` over the lights that light the
/// pixel, inside [`SCORED_SHARE`] of the circle `[cu, cv, r]`; the angles to the sphere's
/// normals, degrees. Only the lights' directions matter: `g` absorbs their common strength.
fn solve_and_score(
    imgs: &[Vec<f32>],
    dirs: &[Vector3<f64>],
    (w, h): (usize, usize),
    [cu, cv, r]: [f64; 3],
    shadow_share: f32,
) -> Vec<f64> {
    let dirs: Vec<Vector3<f64>> = dirs.iter().map(|d| d.normalize()).collect();
    let mut errs = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let (nx, ny) = ((x as f64 - cu) / r, (y as f64 - cv) / r);
            let rho2 = nx * nx + ny * ny;
            if rho2 > SCORED_SHARE * SCORED_SHARE {
                continue;
            }
            let i = y * w + x;
            let top = imgs.iter().map(|im| im[i]).fold(0f32, f32::max);
            let mut ata = Matrix3::zeros();
            let mut atb = Vector3::zeros();
            let mut used = 0;
            for (im, l) in imgs.iter().zip(&dirs) {
                if im[i] > shadow_share * top {
                    ata += l * l.transpose();
                    atb += l * im[i] as f64;
                    used += 1;
                }
            }
            let Some(g) = (used >= 3).then(|| ata.lu().solve(&atb)).flatten() else { continue };
            let Some(n) = g.try_normalize(1e-12) else { continue };
            let truth = Vector3::new(nx, ny, -(1.0 - rho2).sqrt());
            errs.push(n.angle(&truth).to_degrees());
        }
    }
    errs
}

fn print_errors(what: &str, mut errs: Vec<f64>) -> Result<(), Box<dyn std::error::Error>> {
    if errs.is_empty() {
        return Err(format!("{what}: no pixel could be solved").into());
    }
    errs.sort_by(f64::total_cmp);
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    println!(
        "{what}: {} pixels, normal MAE {:.2} deg, median {:.2} deg, 95th percentile {:.2} deg",
        errs.len(),
        mean,
        errs[errs.len() / 2],
        errs[errs.len() * 95 / 100]
    );
    Ok(())
}
