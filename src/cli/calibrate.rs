//! `umbra calibrate ...`: the calibration stage of `umbra run` on a capture
//! (`umbra calibrate CAPTURE -o OUT`), or camera calibration from checkerboard photos
//! (`umbra calibrate intrinsics`).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use umbra::calib::colmap::SparseModel;
use umbra::calib::corners_file::{read_corners, write_corners};
use umbra::calib::export::{write_camera_json, write_mrcal, CameraJson};
use umbra::calib::intrinsics::board_points;
use umbra::calib::views::{calibrate_with, views_from_corners};
use umbra::calib::{calibrate_from_corners, CalibOptions, K3Mode};
use umbra::capture::config::{BoardSpec, Encoding};
use umbra::capture::image_io::load_linear;
use umbra::geom::natural_cmp;
use umbra::pipeline;

use super::{say, tell};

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
    /// Output folder: calibration.json, rig.json, calibration.html, calib/*.png.
    #[arg(short, long = "out", alias = "output", required = true)]
    pub output: Option<PathBuf>,
    /// With `method = "pins"`: which pin lights are combined with their shading fit.
    #[arg(long, value_enum, default_value_t = Combine::Weak)]
    pub combine_shading: Combine,
    /// Also write a COLMAP sparse model of the fixed view of the board into DIR, with
    /// rig.ply (camera and lights, board frame).
    #[arg(long, value_name = "DIR")]
    pub colmap: Option<PathBuf>,
}

/// `--combine-shading` (the library's [`umbra::calib::CombineShading`], with help text
/// written for the command line).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Combine {
    /// None: the pins alone.
    Off,
    /// The weak ones: a pin shadow or tip missing, or a sigma above 1.5 % of the distance.
    Weak,
    /// All whose two fits agree.
    All,
}

impl From<Combine> for umbra::calib::CombineShading {
    fn from(c: Combine) -> Self {
        match c {
            Combine::Off => Self::Off,
            Combine::Weak => Self::Weak,
            Combine::All => Self::All,
        }
    }
}

/// What to calibrate.
#[derive(Debug, clap::Subcommand)]
pub enum What {
    /// Intrinsics and lens distortion from photos of a checkerboard.
    Intrinsics(IntrinsicsArgs),
    /// Projects camera-frame points (`x y z` lines on stdin) to pixels (`u v` lines), with a
    /// camera.json, an mrcal .cameramodel or a COLMAP cameras.txt; for the cross-checks.
    #[command(hide = true)]
    Project(ProjectArgs),
    /// The lights alone of a `method = "spheres"` capture, as JSON (outlines, highlights,
    /// directions or positions, sigmas, residuals); with no `[camera]` the view is taken as
    /// orthographic (directional lights only). For measurements on captures made only to
    /// find the lights.
    #[command(hide = true)]
    Lights(LightsArgs),
}

/// Arguments of `umbra calibrate lights`.
#[derive(Debug, clap::Args)]
pub struct LightsArgs {
    /// The capture folder (`[lights] method = "spheres"`).
    pub capture: PathBuf,
    /// The JSON file to write.
    #[arg(short, long = "out", alias = "output")]
    pub output: PathBuf,
}

/// Arguments of `umbra calibrate project`.
#[derive(Debug, clap::Args)]
pub struct ProjectArgs {
    /// camera.json, *.cameramodel or cameras.txt.
    pub camera: PathBuf,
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
    #[arg(short, long = "out", alias = "output")]
    pub output: PathBuf,
    /// Also write a COLMAP sparse model into DIR: cameras.txt (FULL_OPENCV), images.txt
    /// (each view's board pose), points3D.txt (the board corners and their tracks).
    #[arg(long, value_name = "DIR")]
    pub colmap: Option<PathBuf>,
    /// Also write the detected corners as an mrcal corners file (`filename x y level`).
    #[arg(long, value_name = "FILE")]
    pub corners: Option<PathBuf>,
    /// Read the corners from an mrcal corners file (mrgingham's output) instead of
    /// detecting them; the images still give the names and the image size.
    #[arg(long, value_name = "FILE")]
    pub corners_from: Option<PathBuf>,
    /// Also write an mrcal .cameramodel (LENSMODEL_OPENCV5).
    #[arg(long)]
    pub mrcal: Option<PathBuf>,
    /// k3 of the lens model.
    #[arg(long, value_enum, default_value_t = K3Arg::Auto)]
    pub k3: K3Arg,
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
    /// Chessboard detector: umbra's own, or OpenCV's findChessboardCornersSB (in a build with
    /// the cargo feature `opencv` only). Not used with --corners-from.
    #[arg(long, value_enum, default_value_t = DetectorArg::Builtin)]
    pub detector: DetectorArg,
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

/// `--detector`. Both values are offered in every build, so that `--detector opencv` in a
/// build without the feature says how to get it rather than only that the value is unknown.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DetectorArg {
    /// umbra's own detector (saddle points, grid growing, gradient refinement).
    Builtin,
    /// OpenCV's findChessboardCornersSB (needs a build with `--features opencv`).
    Opencv,
}

impl DetectorArg {
    /// The library's detector, or the error that says how to build with OpenCV.
    fn detector(self) -> Result<umbra::calib::Detector> {
        match self {
            DetectorArg::Builtin => Ok(umbra::calib::Detector::Builtin),
            #[cfg(feature = "opencv")]
            DetectorArg::Opencv => Ok(umbra::calib::Detector::OpenCv),
            #[cfg(not(feature = "opencv"))]
            DetectorArg::Opencv => bail!(
                "--detector opencv: this umbra was built without the `opencv` cargo feature; \
                 install OpenCV (`apt-get install -y libopencv-dev clang libclang-dev`) and build with \
                 `cargo build --release --features opencv` (README, \"The OpenCV detector\")"
            ),
        }
    }
}

/// `--k3`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum K3Arg {
    /// k3 = 0.
    Fixed,
    /// k3 fitted.
    Free,
    /// Fitted when that lowers the held-out error by 1 % or more.
    Auto,
}

impl From<K3Arg> for K3Mode {
    fn from(k: K3Arg) -> Self {
        match k {
            K3Arg::Fixed => K3Mode::Fixed,
            K3Arg::Free => K3Mode::Free,
            K3Arg::Auto => K3Mode::Auto,
        }
    }
}

pub fn run(a: Args) -> Result<()> {
    match (a.what, a.capture, a.output) {
        (Some(What::Intrinsics(i)), _, _) => intrinsics(i),
        (Some(What::Project(p)), _, _) => project(&p.camera),
        (Some(What::Lights(l)), _, _) => sphere_lights(&l),
        (None, Some(c), Some(o)) => rig(&c, &o, a.combine_shading.into(), a.colmap.as_deref()),
        _ => bail!("usage: umbra calibrate <capture> -o OUT, or umbra calibrate intrinsics ..."),
    }
}

/// The calibration stage of `umbra run` ([`pipeline::calibrate_with`]) into `out`: the same
/// `calibration.json`, `rig.json` and cache record, plus the diagnostic pictures `calib/*.png`
/// when the rig calibration ran and `calibration.html` (the report's calibration part).
fn rig(
    capture: &std::path::Path,
    out: &std::path::Path,
    combine: umbra::calib::CombineShading,
    colmap: Option<&std::path::Path>,
) -> Result<()> {
    let cap = umbra::capture::Capture::load(capture)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let (_lock, stale) = pipeline::lock::OutLock::acquire(out)?;
    if let Some(w) = stale {
        tell!("warning: {w}");
    }
    let t0 = std::time::Instant::now();
    let opts = umbra::calib::RigOptions { combine_shading: combine, ..Default::default() };
    let bar = super::progress("calibration", None);
    let result = pipeline::calibrate_with(&cap, &opts);
    bar.finish_and_clear();
    let (c, detail) = result.with_context(|| format!("calibrating {}", capture.display()))?;
    let t_cal = t0.elapsed().as_secs_f64();
    if let Some(cal) = &detail {
        print_rig(cal);
    }
    pipeline::invalidate_record(out, pipeline::Stage::Calibration)?;
    let mut outputs = pipeline::write_calibration(&c, out)?;
    if let Some(r) = &c.spheres {
        outputs.push(umbra::calib::report::write_spheres_picture(r, &cap, out)?);
    }
    if let Some(cal) = &detail {
        umbra::calib::report::write_pictures(cal, &cap, out)?;
        if let Some(dir) = colmap {
            let image = cap
                .ground
                .as_deref()
                .and_then(|p| p.file_name())
                .map_or_else(|| "lights-maximum.png".to_string(), |n| n.to_string_lossy().into_owned());
            umbra::calib::colmap::write_rig(cal, &image, dir)?;
        }
    } else if colmap.is_some() {
        tell!("warning: --colmap: the rig was not calibrated from the capture's photos (given or from ground truth); no COLMAP model written");
    }
    pipeline::report::write_calibration_page(&cap, out, &c)
        .map_err(|(p, e)| anyhow::anyhow!("writing {}: {e}", p.display()))?;
    pipeline::record_calibration(&cap, combine, out, outputs, t0.elapsed().as_secs_f64())?;
    for w in &c.warnings {
        tell!("warning: {}", pipeline::render_warning(w, &cap.root));
    }
    say!("time: {t_cal:.3} s calibration, {:.3} s with outputs", t0.elapsed().as_secs_f64());
    Ok(())
}

/// The board pose and each light, one line each.
fn print_rig(cal: &umbra::calib::RigCalibration) {
    if let Some(g) = &cal.ground {
        say!(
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
        say!(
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
    let detector = a.detector.detector()?;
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
        k3: a.k3.into(),
        fix_tangential: a.fix_tangential,
        fix_aspect: a.fix_aspect,
        outlier_k: (a.outlier_sigmas > 0.0).then_some(a.outlier_sigmas),
        detector,
        ..CalibOptions::default()
    };
    let bar = super::progress("calibration", None);
    let (report, corners) = match &a.corners_from {
        None => {
            let r = calibrate_with(&images, &board, &opts);
            bar.finish_and_clear();
            r?
        }
        Some(f) => {
            let (w, h) = images.first().map(|(_, im)| (im.width, im.height)).context("no images")?;
            let n = (board.inner_corners[0] * board.inner_corners[1]) as usize;
            let file = read_corners(f, n)?;
            // One view per image given, in their order; an image the file lacks has no board.
            let from_file = views_from_corners(&file, &board);
            let views: Vec<_> = images
                .iter()
                .map(|(name, _)| {
                    from_file.iter().find(|v| &v.file == name).cloned().unwrap_or(
                        umbra::calib::intrinsics::ViewCorners {
                            file: name.clone(),
                            board_pts: Vec::new(),
                            pixels: Vec::new(),
                        },
                    )
                })
                .collect();
            (calibrate_from_corners(&views, w, h, &opts)?, views)
        }
    };
    let t_all = t0.elapsed();
    let c = &report.camera;
    let s = &report.stddev;
    for v in &report.views {
        if v.detected {
            say!(
                "{:<24} {:>3} corners  rms {:.3} px  tilt {:>4.1} deg",
                v.file,
                v.used,
                v.rms_px,
                v.tilt_deg
            );
        } else {
            say!("{:<24} board not found", v.file);
        }
    }
    say!(
        "fx {:.3} +- {:.3}  fy {:.3} +- {:.3}  cx {:.3} +- {:.3}  cy {:.3} +- {:.3}",
        c.fx,
        s.fx,
        c.fy,
        s.fy,
        c.cx,
        s.cx,
        c.cy,
        s.cy
    );
    say!("dist {:?}", c.dist);
    say!(
        "rms {:.4} px over used corners; {} outliers; {}",
        report.rms_px,
        report.outliers.len(),
        report.model.reason
    );
    if let Some(cv) = &report.cross_validation {
        say!(
            "cross-validation (two halves): median {:.3} px, worst {:.3} px where the corners are; whole image median {:.3}, worst {:.3}",
            cv.median_px, cv.worst_px, cv.median_full_image_px, cv.worst_full_image_px
        );
    }
    let u = &report.projection_uncertainty;
    say!("projection uncertainty: centre {:.3} px, image corners {:.3?} px", u.center_px, u.corners_px);
    for w in &report.warnings {
        tell!("warning: {w}");
    }
    say!(
        "time: {:.3} s ({:.3} s reading images, {:.3} s detection, {:.3} s solving)",
        t_all.as_secs_f64(),
        t_load.as_secs_f64(),
        report.detect_s,
        report.solve_s
    );
    write_camera_json(&a.output, &CameraJson::from_report(&report))?;
    if let Some(dir) = &a.colmap {
        let model = SparseModel::from_intrinsics(&report, &corners, board_points(&board))?;
        model.write(dir)?;
        println!(
            "COLMAP model: {} ({} images, rms {:.4} px)",
            dir.display(),
            model.views.len(),
            model.rms_px()
        );
    }
    if let Some(p) = &a.corners {
        write_corners(p, &corners)?;
    }
    if let Some(p) = &a.mrcal {
        write_mrcal(p, c)?;
    }
    Ok(())
}

fn project(camera: &std::path::Path) -> Result<()> {
    use std::io::{BufRead, Write};
    let name = camera.to_string_lossy();
    let cam = if name.ends_with(".cameramodel") {
        umbra::calib::export::read_mrcal(camera)?
    } else if name.ends_with(".txt") {
        umbra::calib::export::read_colmap(camera)?
    } else {
        let text =
            std::fs::read_to_string(camera).with_context(|| format!("reading {}", camera.display()))?;
        let j: CameraJson = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a camera.json", camera.display()))?;
        j.camera()
    };
    let stdin = std::io::stdin();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    for (ln, line) in stdin.lock().lines().enumerate() {
        let line = line.context("reading stdin")?;
        let f: Vec<f64> = line
            .split_whitespace()
            .map(|s| s.parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("stdin line {}: {line}", ln + 1))?;
        if f.is_empty() {
            continue;
        }
        if f.len() != 3 {
            bail!("stdin line {}: expected `x y z`, got {} numbers", ln + 1, f.len());
        }
        // Full precision: the cross-check compares with mrcal to 1e-6 px.
        match cam.project(&nalgebra::Point3::new(f[0], f[1], f[2])) {
            Some(p) => writeln!(out, "{:.17e} {:.17e}", p.x, p.y)?,
            None => writeln!(out, "nan nan")?,
        }
    }
    Ok(())
}

/// `umbra calibrate lights CAPTURE -o FILE`: [`umbra::calib::lights::spheres::calibrate_capture`]
/// with the capture's `[camera]` (none: orthographic) and no board pose.
fn sphere_lights(a: &LightsArgs) -> Result<()> {
    let cap = umbra::capture::Capture::load(&a.capture)?;
    if cap.config.lights.method != umbra::capture::config::LightMethod::Spheres {
        bail!("{}: [lights] method is not \"spheres\"", a.capture.join("capture.toml").display());
    }
    let cam = cap.given_camera();
    let cal = umbra::calib::lights::spheres::calibrate_capture(&cap, cam.as_ref(), None)?;
    for w in &cal.warnings {
        tell!("warning: {w}");
    }
    let json = serde_json::to_string_pretty(&cal)?;
    umbra::io::write_atomic(&a.output, json.as_bytes())
        .with_context(|| format!("writing {}", a.output.display()))?;
    say!("{} lights from {} sphere(s) -> {}", cal.lights.len(), cal.outlines.len(), a.output.display());
    Ok(())
}
