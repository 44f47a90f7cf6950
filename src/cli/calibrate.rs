//! `umbra calibrate ...`: the calibration stage of `umbra run` on a capture
//! (`umbra calibrate CAPTURE -o OUT`), or camera calibration from checkerboard photos
//! (`umbra calibrate intrinsics`).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use umbra::calib::export::{write_camera_json, write_colmap, write_mrcal, CameraJson};
use umbra::calib::{calibrate, CalibOptions, K3Mode};
use umbra::capture::config::{BoardSpec, Encoding};
use umbra::capture::image_io::load_linear;
use umbra::geom::natural_cmp;
use umbra::pipeline;

/// Arguments of `umbra calibrate`: `umbra calibrate <capture> -o OUT` (the whole rig) or
/// `umbra calibrate intrinsics ...`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Args {
    #[command(subcommand)]
    pub what: Option<What>,
    /// The capture folder (rig calibration: camera, ground plane, lights).
    #[arg(required = true)]
    pub capture: Option<PathBuf>,
    /// Output folder: calibration.json, rig.json, calib/*.png.
    #[arg(short, long, required = true)]
    pub output: Option<PathBuf>,
    /// With `method = "pins"`: which pin lights are combined with their shading fit
    /// (`weak`: a shadow or tip missing, or a sigma above 1.5 % of the distance).
    #[arg(long, value_enum, default_value = "weak")]
    pub combine_shading: umbra::calib::CombineShading,
}

/// What to calibrate.
#[derive(Debug, clap::Subcommand)]
pub enum What {
    /// Intrinsics and lens distortion from photos of a checkerboard.
    Intrinsics(IntrinsicsArgs),
}

/// Arguments of `umbra calibrate intrinsics`.
#[derive(Debug, clap::Args)]
pub struct IntrinsicsArgs {
    /// Inner corners, along x then y (e.g. 9x6).
    #[arg(long, value_parser = parse_board)]
    pub board: [u32; 2],
    /// Edge of one square, metres.
    #[arg(long)]
    pub square: f64,
    /// Where to write camera.json.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Also write COLMAP's cameras.txt (FULL_OPENCV).
    #[arg(long)]
    pub colmap: Option<PathBuf>,
    /// Also write an mrcal .cameramodel (LENSMODEL_OPENCV5).
    #[arg(long)]
    pub mrcal: Option<PathBuf>,
    /// k3: fixed (0), free, or auto (chosen by held-out error).
    #[arg(long, default_value = "auto", value_parser = parse_k3)]
    pub k3: K3Mode,
    /// Fix p1 = p2 = 0.
    #[arg(long)]
    pub fix_tangential: bool,
    /// Fix fx = fy.
    #[arg(long)]
    pub fix_aspect: bool,
    /// Outlier threshold in sigmas (0 keeps every corner).
    #[arg(long, default_value_t = 3.0)]
    pub outlier_sigmas: f64,
    /// Images are linear rather than sRGB-encoded.
    #[arg(long)]
    pub linear: bool,
    /// The checkerboard photos.
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
}

fn parse_board(s: &str) -> Result<[u32; 2], String> {
    let (a, b) = s.split_once(['x', 'X']).ok_or_else(|| format!("{s}: expected NxM, e.g. 9x6"))?;
    let a = a.trim().parse::<u32>().map_err(|e| format!("{s}: {e}"))?;
    let b = b.trim().parse::<u32>().map_err(|e| format!("{s}: {e}"))?;
    Ok([a, b])
}

fn parse_k3(s: &str) -> Result<K3Mode, String> {
    match s {
        "fixed" => Ok(K3Mode::Fixed),
        "free" => Ok(K3Mode::Free),
        "auto" => Ok(K3Mode::Auto),
        _ => Err(format!("{s}: expected fixed, free or auto")),
    }
}

pub fn run(a: Args) -> Result<()> {
    match (a.what, a.capture, a.output) {
        (Some(What::Intrinsics(i)), _, _) => intrinsics(i),
        (None, Some(c), Some(o)) => rig(&c, &o, a.combine_shading),
        _ => bail!("usage: umbra calibrate <capture> -o OUT, or umbra calibrate intrinsics ..."),
    }
}

/// The calibration stage of `umbra run` ([`pipeline::calibrate_with`]) into `out`: the same
/// `calibration.json`, `rig.json` and cache record, plus the diagnostic pictures `calib/*.png`
/// when the rig calibration ran.
fn rig(
    capture: &std::path::Path,
    out: &std::path::Path,
    combine: umbra::calib::CombineShading,
) -> Result<()> {
    let cap = umbra::capture::Capture::load(capture)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let (_lock, stale) = pipeline::lock::OutLock::acquire(out)?;
    if let Some(w) = stale {
        eprintln!("WARNING: {w}");
    }
    let t0 = std::time::Instant::now();
    let opts = umbra::calib::RigOptions { combine_shading: combine, ..Default::default() };
    let (c, detail) = pipeline::calibrate_with(&cap, &opts)
        .with_context(|| format!("calibrating {}", capture.display()))?;
    let t_cal = t0.elapsed().as_secs_f64();
    if let Some(cal) = &detail {
        print_rig(cal);
    }
    pipeline::invalidate_record(out, pipeline::Stage::Calibration)?;
    let outputs = pipeline::write_calibration(&c, out)?;
    if let Some(cal) = &detail {
        umbra::calib::report::write_pictures(cal, &cap, out)?;
    }
    pipeline::record_calibration(&cap, combine, out, outputs, t0.elapsed().as_secs_f64())?;
    for w in &c.warnings {
        eprintln!("WARNING: {}", pipeline::render_warning(w, &cap.root));
    }
    println!("time: {t_cal:.3} s calibration, {:.3} s with outputs", t0.elapsed().as_secs_f64());
    Ok(())
}

/// The board pose and each light, one line each.
fn print_rig(cal: &umbra::calib::RigCalibration) {
    if let Some(g) = &cal.ground {
        println!(
            "ground: normal {:.5?} d {:.5} m  sigma {:.4} deg, {:.3} mm  rms {:.3} px over {} corners",
            g.normal_cam.as_slice(),
            g.d_m,
            g.sigma_normal_deg,
            g.sigma_offset_m * 1e3,
            g.rms_px,
            g.corners_px.len()
        );
    }
    for l in &cal.lights {
        let b = l.board.map(|b| format!("[{:.4}, {:.4}, {:.4}]", b.x, b.y, b.z)).unwrap_or_default();
        println!(
            "light {:<8} board {b}  sigma {:.2e}  residual {:.2}  pins {} tips {}",
            l.name,
            l.sigma,
            l.residual,
            l.shadows.len(),
            l.shadows.iter().filter(|s| s.s_tip_m.is_some()).count()
        );
    }
}

fn intrinsics(a: IntrinsicsArgs) -> Result<()> {
    if a.square.is_nan() || a.square <= 0.0 {
        bail!("--square must be positive (metres), got {}", a.square);
    }
    let board = BoardSpec { inner_corners: a.board, square: a.square };
    let mut paths = a.images.clone();
    paths.sort_by(|x, y| natural_cmp(&x.to_string_lossy(), &y.to_string_lossy()));
    let enc = if a.linear { Encoding::Linear } else { Encoding::Srgb };
    let t0 = std::time::Instant::now();
    let images = {
        use rayon::prelude::*;
        paths
            .par_iter()
            .map(|p| {
                let im = load_linear(p, enc).with_context(|| format!("reading {}", p.display()))?;
                let name = p
                    .file_name()
                    .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into_owned());
                Ok((name, im.to_grey()))
            })
            .collect::<Result<Vec<_>>>()?
    };
    let t_load = t0.elapsed();
    let opts = CalibOptions {
        k3: a.k3,
        fix_tangential: a.fix_tangential,
        fix_aspect: a.fix_aspect,
        outlier_k: (a.outlier_sigmas > 0.0).then_some(a.outlier_sigmas),
        ..CalibOptions::default()
    };
    let report = calibrate(&images, &board, &opts)?;
    let t_all = t0.elapsed();
    let c = &report.camera;
    let s = &report.stddev;
    for v in &report.views {
        if v.detected {
            println!(
                "{:<24} {:>3} corners  rms {:.3} px  tilt {:>4.1} deg",
                v.file, v.used, v.rms_px, v.tilt_deg
            );
        } else {
            println!("{:<24} board not found", v.file);
        }
    }
    println!(
        "fx {:.3} +- {:.3}  fy {:.3} +- {:.3}  cx {:.3} +- {:.3}  cy {:.3} +- {:.3}",
        c.fx, s.fx, c.fy, s.fy, c.cx, s.cx, c.cy, s.cy
    );
    println!("dist {:?}", c.dist);
    println!(
        "rms {:.4} px over used corners; {} outliers; {}",
        report.rms_px,
        report.outliers.len(),
        report.model.reason
    );
    if let Some(cv) = &report.cross_validation {
        println!(
            "cross-validation (two halves): median {:.3} px, worst {:.3} px where the corners are; whole image median {:.3}, worst {:.3}",
            cv.median_px, cv.worst_px, cv.median_full_image_px, cv.worst_full_image_px
        );
    }
    let u = &report.projection_uncertainty;
    println!("projection uncertainty: centre {:.3} px, image corners {:.3?} px", u.center_px, u.corners_px);
    for w in &report.warnings {
        println!("warning: {w}");
    }
    println!(
        "time: {:.3} s ({:.3} s reading images, {:.3} s detection, {:.3} s solving)",
        t_all.as_secs_f64(),
        t_load.as_secs_f64(),
        report.detect_s,
        report.solve_s
    );
    write_camera_json(&a.output, &CameraJson::from_report(&report))?;
    if let Some(p) = &a.colmap {
        write_colmap(p, c)?;
    }
    if let Some(p) = &a.mrcal {
        write_mrcal(p, c)?;
    }
    Ok(())
}
