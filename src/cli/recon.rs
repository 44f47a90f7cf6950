//! `umbra recon <capture> -o OUT`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use umbra::capture::Capture;
use umbra::recon::input::{self, MaskSource};
use umbra::recon::{reconstruct, ReconConfig};

/// Arguments of `umbra recon`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The capture folder.
    pub capture: PathBuf,
    /// Output folder.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Use ground-truth masks (gt/shadow) and silhouette (gt/mask) instead of masks/.
    #[arg(long)]
    pub gt_masks: bool,
    /// Grid resolutions, coarse to fine (samples along the longest axis).
    #[arg(long, value_delimiter = ',')]
    pub levels: Option<Vec<usize>>,
    /// Steps per level.
    #[arg(long, value_delimiter = ',')]
    pub steps: Option<Vec<usize>>,
    /// Seed of the ray sampler.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Only compare an existing OUT/sdf.bin with the capture's ground truth.
    #[arg(long, hide = true)]
    pub check_only: bool,
}

pub fn run(a: Args, quiet: bool) -> Result<()> {
    let cap = Capture::load(&a.capture)?;
    let source = if a.gt_masks { MaskSource::Truth } else { MaskSource::Given };
    let inp = input::from_capture(&cap, source)?;
    if a.check_only {
        let grid = umbra::recon::SdfGrid::read(&a.out.join("sdf.bin"))?;
        if let Some((l1, mae, miss)) = quick_truth_check(&cap, &grid, &inp.rig) {
            eprintln!(
                "check: depth L1 {:.2} mm, normal MAE {:.1} deg, missed {:.1} %",
                l1 * 1e3,
                mae,
                miss * 100.0
            );
        }
        return Ok(());
    }
    let mut cfg = ReconConfig { seed: a.seed, ..ReconConfig::default() };
    if let Some(l) = a.levels {
        cfg.levels = l;
    }
    if let Some(s) = a.steps {
        cfg.steps = s;
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let total: usize = cfg.steps.iter().sum();
    let bar = if quiet { ProgressBar::hidden() } else { ProgressBar::new(total as u64) };
    bar.set_style(
        ProgressStyle::with_template("recon {bar:30} {pos}/{len} {msg} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let out = reconstruct(&inp, &cfg, |_, _, row| {
        bar.set_message(format!("L{} loss {:.4} agree {:.3}", row.level, row.shadow, row.agreement));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    out.grid.write(&a.out.join("sdf.bin"))?;
    out.carved.write(&a.out.join("sdf_carved.bin"))?;
    inp.rig.write_json(&a.out.join("rig.json"))?;
    write_view_maps(&out.grid, &inp.rig, &a.out)?;
    let mut csv = String::from("level,step,seconds,shadow,eikonal,smooth,agreement\n");
    for r in &out.log {
        csv += &format!(
            "{},{},{:.3},{},{},{},{}\n",
            r.level, r.step, r.seconds, r.shadow, r.eikonal, r.smooth, r.agreement
        );
    }
    umbra::capture::image_io::write_atomic(&a.out.join("recon_log.csv"), csv.as_bytes())?;
    for (name, g) in [("carved", &out.carved), ("optimised", &out.grid)] {
        if let Some((l1, mae, miss)) = quick_truth_check(&cap, g, &inp.rig) {
            eprintln!(
                "recon: {name}: depth L1 {:.2} mm, normal MAE {:.1} deg, object pixels missed {:.1} %",
                l1 * 1e3,
                mae,
                miss * 100.0
            );
        }
    }
    if let Some(last) = out.log.last() {
        eprintln!(
            "recon: {} steps in {:.1} s, final shadow loss {:.4}, batch agreement {:.3}; wrote {}",
            out.log.len(),
            last.seconds,
            last.shadow,
            last.agreement,
            a.out.display()
        );
    }
    Ok(())
}

/// Quick comparison with gt/ depth and normals on the true object mask (full metrics are
/// `umbra eval`): depth L1 in metres and normal MAE in degrees.
pub fn quick_truth_check(
    cap: &Capture,
    grid: &umbra::recon::SdfGrid,
    rig: &umbra::rig::Rig,
) -> Option<(f64, f64, f64)> {
    use umbra::capture::{config::Encoding, image_io};
    let depth_gt = image_io::load_exr(cap.gt.depth.as_ref()?).ok()?;
    let normal_gt = image_io::load_exr(cap.gt.normal.as_ref()?).ok()?;
    let mask = image_io::load_linear(cap.gt.mask.as_ref()?, Encoding::Linear).ok()?.to_grey();
    let (depth, normal) = umbra::recon::render::view_maps(grid, rig);
    let (mut l1, mut ang, mut n, mut miss) = (0.0f64, 0.0f64, 0usize, 0usize);
    for p in 0..depth.len() {
        if mask.data[p] < 0.5 {
            continue;
        }
        n += 1;
        if depth[p] <= 0.0 {
            miss += 1;
            continue;
        }
        l1 += (depth[p] - depth_gt.data[p]).abs() as f64;
        let g = &normal_gt.data[p * 3..p * 3 + 3];
        let dot = (normal[p][0] * g[0] + normal[p][1] * g[1] + normal[p][2] * g[2]).clamp(-1.0, 1.0);
        ang += (dot as f64).acos().to_degrees();
    }
    let hit = (n - miss).max(1) as f64;
    Some((l1 / hit, ang / hit, miss as f64 / n.max(1) as f64))
}

/// `OUT/depth.exr` (channel `Z`, camera z-depth in metres, 0 where no surface) and
/// `OUT/normal.exr` (`R G B` = camera-frame unit normal) of the fixed view.
pub fn write_view_maps(grid: &umbra::recon::SdfGrid, rig: &umbra::rig::Rig, out: &std::path::Path) -> Result<()> {
    let (depth, normal) = umbra::recon::render::view_maps(grid, rig);
    let (w, h) = (rig.camera.width, rig.camera.height);
    umbra::capture::image_io::write_exr(&out.join("depth.exr"), w, h, &["Z"], &[&depth])?;
    let chan = |c: usize| normal.iter().map(|n| n[c]).collect::<Vec<f32>>();
    let (r, g, b) = (chan(0), chan(1), chan(2));
    umbra::capture::image_io::write_exr(&out.join("normal.exr"), w, h, &["R", "G", "B"], &[&r, &g, &b])?;
    Ok(())
}
