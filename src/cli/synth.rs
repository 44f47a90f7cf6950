//! `umbra synth <scene> -o DIR`: renders a synthetic capture with ground truth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use umbra::synth::scenes::SceneKind;
use umbra::synth::{synthesize, SynthOptions, Texture};

/// Arguments of `umbra synth`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// `sphere`, `chair`, `knot`, or the path of an OBJ file.
    pub scene: String,
    /// Output capture folder (must be empty or absent unless --force).
    #[arg(short, long = "out", alias = "output")]
    pub output: PathBuf,
    /// Image size, WxH.
    #[arg(long, default_value = "512x512", value_parser = parse_size)]
    pub size: (u32, u32),
    /// Number of light settings.
    #[arg(long, default_value_t = 16)]
    pub lights: usize,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Lens distortion k1,k2,p1,p2,k3 (OpenCV order).
    #[arg(long, value_parser = parse_dist, allow_hyphen_values = true)]
    pub distortion: Option<[f64; 5]>,
    /// Sensor noise standard deviation, 8-bit steps.
    #[arg(long, default_value_t = 1.0)]
    pub noise: f64,
    /// Sky light in lights/: white under the sky alone over a lit white.
    #[arg(long, default_value_t = 0.02)]
    pub ambient: f64,
    /// Bits per sample of the photos: 8 or 16.
    #[arg(long, default_value_t = 8)]
    pub bits: u8,
    /// Number of calib/ photos.
    #[arg(long, default_value_t = 12)]
    pub calib_views: usize,
    /// Gaussian blur of the calib/ photos, sigma in pixels (defocus; for the detector checks).
    #[arg(long, default_value_t = 0.0)]
    pub calib_blur: f64,
    /// Radius of a grey disc hiding part of the board in each calib/ photo, pixels.
    #[arg(long, default_value_t = 0.0)]
    pub calib_occluder: f64,
    /// Light radius in metres (soft shadows); 0 gives hard shadows.
    #[arg(long, default_value_t = 0.0)]
    pub light_radius: f64,
    /// Directional lights instead of point lights.
    #[arg(long)]
    pub directional: bool,
    /// Mirror balls on the table around the board in lightcal/ (with lightcal/spheres.png
    /// under ambient light); capture.toml then says [lights] method = "spheres".
    #[arg(long, default_value_t = 0)]
    pub spheres: usize,
    /// Radius of the mirror balls, metres.
    #[arg(long, default_value_t = umbra::synth::DEFAULT_SPHERE_RADIUS_M)]
    pub sphere_radius: f64,
    /// Write the true intrinsics into capture.toml.
    #[arg(long)]
    pub given_camera: bool,
    /// Write the true light positions (camera frame) into capture.toml.
    #[arg(long)]
    pub given_lights: bool,
    /// Samples per pixel for lights/, lightcal/, dark (rounded to a square).
    #[arg(long, default_value_t = 16)]
    pub spp: u32,
    /// Samples per pixel for ground, scene, calib/ (rounded to a square).
    #[arg(long, default_value_t = 64)]
    pub spp_ambient: u32,
    /// Albedo pattern over the object: `none` (uniform) or `mottled` (smooth blotches, albedo
    /// times 0.35..1, wavelengths 1-3 cm).
    #[arg(long, value_enum, default_value_t = Texture::None)]
    pub texture: Texture,
    /// Blinn-Phong lobe on the object (exponent 40, energy-normalised), weight relative to its
    /// mean albedo; 0 gives a Lambertian object.
    #[arg(long, default_value_t = 0.0)]
    pub gloss: f64,
    /// A smooth bumpy ground this high (mm, 0 to 50) around the board (its printed squares stay
    /// flat), in every photo of the fixed view; written as ground.obj (the whole table) and
    /// ground_depth.exr, with [ground] kind = "mesh".
    #[arg(long, default_value_t = 0.0, value_name = "MM")]
    pub ground_bumps: f64,
    /// Use an OBJ file's coordinates as they are (board frame, metres, z up).
    #[arg(long)]
    pub keep_obj_coords: bool,
    /// Lights per lights/ photo: each photo is the linear sum of this many one-light renders
    /// (lights i, i + N/K, ...), with `[lights] groups` in capture.toml; lightcal/ and
    /// gt/shadow/ stay one per light.
    #[arg(long, default_value_t = 1)]
    pub groups: usize,
    /// Replace the capture files in a non-empty output folder.
    #[arg(long)]
    pub force: bool,
    /// Camera and file layout: `rig` (a capture folder: camera at 45 degrees over a board) or
    /// `deepshadow` (DeepShadow's folder format and geometry: a camera one unit above the
    /// scene looking down, lights at `--light-distance`; read it with `umbra import
    /// deepshadow`). The DeepShadow layout renders the validation scenes (`relief`, `terrain`,
    /// `sine`, `objects`, `stems`, `blob`, `loaves`, `petals`, `arches`, `figures`) and uses
    /// `--size` (its width), `--lights`, `--seed`, `--noise`, `--elevation`, `--light-distance`.
    #[arg(long, value_enum, default_value_t = Layout::Rig)]
    pub layout: Layout,
    /// DeepShadow layout: light elevations above the floor, degrees, LO,HI.
    #[arg(long, value_parser = parse_pair, allow_hyphen_values = true, default_value = "10,56")]
    pub elevation: [f64; 2],
    /// DeepShadow layout: light distances from the scene centre, DeepShadow units, LO,HI.
    #[arg(long, value_parser = parse_pair, default_value = "10,40")]
    pub light_distance: [f64; 2],
}

/// Camera and file layout of `umbra synth`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Layout {
    /// A capture folder of the tabletop rig.
    Rig,
    /// DeepShadow's folder format and geometry.
    Deepshadow,
}

fn parse_pair(s: &str) -> Result<[f64; 2], String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("`{s}`: expected LO,HI"))?;
    let p = |v: &str| v.trim().parse::<f64>().map_err(|e| format!("`{s}`: {e}"));
    Ok([p(a)?, p(b)?])
}

fn run_deepshadow(a: &Args) -> Result<()> {
    use clap::ValueEnum;
    use umbra::synth::deepshadow::{write_deepshadow, DeepShadowOptions};
    use umbra::synth::valset::ValScene;
    let scene = ValScene::from_str(&a.scene, true).map_err(|_| {
        let names: Vec<String> = ValScene::value_variants()
            .iter()
            .filter_map(|v| v.to_possible_value())
            .map(|v| v.get_name().to_string())
            .collect();
        anyhow::anyhow!("`{}`: not a scene of the DeepShadow layout (one of {})", a.scene, names.join(", "))
    })?;
    if a.output.exists()
        && std::fs::read_dir(&a.output).map(|mut d| d.next().is_some()).unwrap_or(false)
        && !a.force
    {
        bail!("{}: the output folder is not empty (use --force to write into it)", a.output.display());
    }
    let o = DeepShadowOptions {
        scene,
        size: a.size.0,
        lights: a.lights,
        seed: a.seed,
        noise: a.noise,
        elevation_deg: a.elevation,
        distance: a.light_distance,
        ..DeepShadowOptions::default()
    };
    let start = Instant::now();
    let n = write_deepshadow(&o, &a.output)
        .with_context(|| format!("umbra synth {} --layout deepshadow", a.scene))?;
    println!(
        "{}: {} lights ({} x {}, DeepShadow layout) in {:.2} s",
        a.output.display(),
        n,
        o.size,
        o.size,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("`{s}`: expected WxH, e.g. 256x192"))?;
    let p = |v: &str| v.trim().parse::<u32>().map_err(|e| format!("`{s}`: {e}"));
    Ok((p(w)?, p(h)?))
}

fn parse_dist(s: &str) -> Result<[f64; 5], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| format!("`{x}`: {e}")))
        .collect::<Result<_, _>>()?;
    v.try_into()
        .map_err(|v: Vec<f64>| format!("expected 5 comma-separated numbers k1,k2,p1,p2,k3, got {}", v.len()))
}

/// What a capture folder may hold: replaced as a whole with --force, so no stale image of an
/// earlier run (say a 20th light) survives beside the new ones.
const CAPTURE_ENTRIES: [&str; 12] = [
    "capture.toml",
    "calib",
    "lights",
    "lightcal",
    "masks",
    "gt",
    "ground.png",
    "scene.png",
    "dark.png",
    "object_mask.png",
    "ground.obj",
    "ground_depth.exr",
];

fn prepare_output(dir: &Path, force: bool) -> Result<()> {
    if dir.exists() {
        let non_empty = std::fs::read_dir(dir)
            .with_context(|| format!("{}: cannot list the output folder", dir.display()))?
            .next()
            .is_some();
        if non_empty && !force {
            bail!(
                "{}: the output folder is not empty (use --force to replace the capture in it)",
                dir.display()
            );
        }
        for e in CAPTURE_ENTRIES {
            let p = dir.join(e);
            if p.is_dir() {
                std::fs::remove_dir_all(&p).with_context(|| format!("{}: cannot remove", p.display()))?;
            } else if p.exists() {
                std::fs::remove_file(&p).with_context(|| format!("{}: cannot remove", p.display()))?;
            }
        }
    }
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{}: cannot create the output folder", dir.display()))
}

pub fn run(a: Args) -> Result<()> {
    if a.layout == Layout::Deepshadow {
        return run_deepshadow(&a);
    }
    let opts = SynthOptions {
        scene: SceneKind::parse(&a.scene),
        keep_obj_coords: a.keep_obj_coords,
        width: a.size.0,
        height: a.size.1,
        lights: a.lights,
        seed: a.seed,
        distortion: a.distortion.unwrap_or([0.0; 5]),
        noise_sigma: a.noise,
        ambient: a.ambient,
        bits: a.bits,
        calib_views: a.calib_views,
        calib_blur_px: a.calib_blur,
        calib_occluder_px: a.calib_occluder,
        light_radius: a.light_radius,
        directional: a.directional,
        spheres: a.spheres,
        sphere_radius_m: a.sphere_radius,
        given_camera: a.given_camera,
        given_lights: a.given_lights,
        spp: a.spp,
        spp_ambient: a.spp_ambient,
        texture: a.texture,
        gloss: a.gloss,
        ground_bumps_mm: a.ground_bumps,
        ..SynthOptions::default()
    };
    prepare_output(&a.output, a.force)?;
    let start = Instant::now();
    let s = synthesize(&opts, &a.output).with_context(|| format!("umbra synth {}", a.scene))?;
    if a.groups > 1 {
        let g = umbra::synth::groups::group_lights(&a.output, a.groups, a.bits)
            .with_context(|| format!("umbra synth {} --groups {}", a.scene, a.groups))?;
        if g.clipped > 0 {
            tracing::warn!("{} samples of the grouped photos clipped at white", g.clipped);
        }
        tracing::info!("{} photos of {} lights each", g.groups.len(), a.groups);
    }
    tracing::info!(
        "wrote {} images, object of {} triangles, exposure {:.4}, in {:.2} s",
        s.files,
        s.triangles,
        s.exposure_lights,
        start.elapsed().as_secs_f64()
    );
    super::say!(
        "{}: {} images ({} x {}, {} lights) in {:.2} s",
        a.output.display(),
        s.files,
        a.size.0,
        a.size.1,
        a.lights,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
