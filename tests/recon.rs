//! Reconstruction on the chair fixture (16 lights, 256 x 192, true calibration and masks):
//! the bars of the reconstruction issue, the carving baseline, re-rendered masks, and an
//! interrupted-and-resumed run that ends bit for bit like an uninterrupted one.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use umbra::capture::Capture;
use umbra::eval::{self, EvalOptions, Metrics};
use umbra::export::{self, ExportOptions};
use umbra::recon::checkpoint::Checkpoint;
use umbra::recon::input::{self, MaskSource};
use umbra::recon::{self as recon, Control, Outcome, ReconConfig, SdfGrid};

fn fixture() -> Capture {
    Capture::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/chair")).expect("fixture loads")
}

/// Exports `grid` as `umbra run` would (its normals at the step of the cues that fitted it,
/// `shading`) and scores it against the fixture's truth.
fn score(cap: &Capture, grid: &SdfGrid, rig: &umbra::rig::Rig, shading: bool, dir: &Path) -> Metrics {
    export::write_all(grid, rig, dir, &ExportOptions::default().fitted(shading)).expect("export");
    let opts = EvalOptions { board: cap.config.board.clone(), ..EvalOptions::default() };
    eval::evaluate(dir, &cap.gt, &opts).expect("evaluate")
}

#[test]
fn chair_meets_the_bars_and_beats_carving() {
    let cap = fixture();
    let inp = input::from_capture(&cap, MaskSource::Truth).unwrap();
    let cfg = ReconConfig::default();
    let out = recon::reconstruct(&inp, &cfg, |_, _, _| {}).unwrap();
    let diameter = 2.0 * inp.rig.bound.unwrap().radius;

    let tmp = tempfile::tempdir().unwrap();
    let (dir_opt, dir_carved) = (tmp.path().join("opt"), tmp.path().join("carved"));
    std::fs::create_dir_all(&dir_opt).unwrap();
    std::fs::create_dir_all(&dir_carved).unwrap();
    let m = score(&cap, &out.grid, &inp.rig, out.cues.shading, &dir_opt);
    let c = score(&cap, &out.carved, &inp.rig, false, &dir_carved);
    let depth = |m: &Metrics| m.depth.as_ref().unwrap().l1.l1_m.unwrap();
    let missing = |m: &Metrics| m.depth.as_ref().unwrap().l1.missing_fraction;
    let normal = |m: &Metrics| m.normal.as_ref().unwrap().mae_deg.unwrap();
    let chamfer = |m: &Metrics| m.mesh.as_ref().unwrap().chamfer_m;
    let fscore = |m: &Metrics| m.mesh.as_ref().unwrap().fscore;
    eprintln!(
        "optimised: depth L1 {:.2} mm ({:.2} % of diameter), missing {:.1} %, normal MAE {:.1} deg, \
         Chamfer {:.2} mm ({:.2} %), F {:.3}",
        depth(&m) * 1e3,
        depth(&m) / diameter * 100.0,
        missing(&m) * 100.0,
        normal(&m),
        chamfer(&m) * 1e3,
        chamfer(&m) / diameter * 100.0,
        fscore(&m)
    );
    eprintln!(
        "carved:    depth L1 {:.2} mm, normal MAE {:.1} deg, Chamfer {:.2} mm, F {:.3}",
        depth(&c) * 1e3,
        normal(&c),
        chamfer(&c) * 1e3,
        fscore(&c)
    );
    // The bars (2 %, 15 deg, 1.5 %). Measured with the default settings: 0.65 %,
    // 13.8 deg, 0.95 %; the run is deterministic, so these hold or the method changed.
    assert!(depth(&m) <= 0.02 * diameter);
    assert!(normal(&m) <= 15.0);
    assert!(chamfer(&m) <= 0.015 * diameter);
    // Holes would flatter the depth error: at most 5 % of object pixels unseen (measured 3 %).
    assert!(missing(&m) <= 0.05);
    // The optimisation must beat its carving start on every metric.
    assert!(
        depth(&m) < depth(&c)
            && normal(&m) < normal(&c)
            && chamfer(&m) < chamfer(&c)
            && fscore(&m) > fscore(&c)
    );

    // Re-rendered masks against the input masks, over every pixel and light.
    let rendered = recon::render_shadow_masks(&out.grid, &inp, &cfg);
    let (mut agree, mut total) = (0usize, 0usize);
    for (r, m) in rendered.iter().zip(&inp.masks) {
        for (a, b) in r.iter().zip(m) {
            total += 1;
            agree += usize::from((*a > 0.5) == (*b > 0.5));
        }
    }
    let agreement = agree as f64 / total as f64;
    eprintln!("re-rendered masks agree on {:.3} % of {total} pixel-lights", agreement * 100.0);
    assert!(agreement >= 0.98);
}

#[test]
fn interrupted_run_resumes_to_the_same_grid() {
    let cap = fixture();
    let inp = input::from_capture(&cap, MaskSource::Truth).unwrap();
    let cfg =
        ReconConfig { levels: vec![32, 48], steps: vec![20, 20], batch: 2048, ..ReconConfig::default() };
    let control = Control { snapshot_every: SNAPSHOT_EVERY, ..Control::default() };
    let Outcome::Done(full) = recon::reconstruct_with(&inp, &cfg, control, |_, _, _| {}).unwrap() else {
        panic!("the run should finish")
    };
    // Every 10 steps and at the end of the first level (20), not at the start of the second.
    let steps: Vec<(usize, usize)> = full.snapshots.iter().map(|s| (s.level, s.step)).collect();
    assert_eq!(steps, [(0, 10), (0, 20), (1, 30)]);

    // Cancel during the second level; the run stops at the next checkpointable step.
    let ck = cancelled_at(&inp, &cfg, 24);
    assert_eq!((ck.level, ck.step_in_level, ck.global_step), (1, 10, 30));
    // Through the file format, as a real resume would read it.
    let ck = Checkpoint::from_bytes(&ck.to_bytes()).unwrap();
    assert_eq!(ck.snapshots.len(), 3, "the snapshots so far travel in the checkpoint");
    let control = Control { resume: Some(ck), snapshot_every: SNAPSHOT_EVERY, ..Control::default() };
    let Outcome::Done(resumed) = recon::reconstruct_with(&inp, &cfg, control, |_, _, _| {}).unwrap() else {
        panic!("the resumed run should finish")
    };
    assert_eq!(resumed.grid, full.grid, "resumed grid differs from the uninterrupted one");
    assert_eq!(resumed.snapshots.len(), full.snapshots.len());
    for (a, b) in resumed.snapshots.iter().zip(&full.snapshots) {
        assert_eq!((a.level, a.step), (b.level, b.step));
        assert_eq!(a.grid, b.grid, "snapshot at step {}", a.step);
    }
    assert_eq!(resumed.log.len(), full.log.len());
    for (a, b) in resumed.log.iter().zip(&full.log) {
        assert_eq!((a.step, a.shadow, a.eikonal, a.smooth), (b.step, b.shadow, b.eikonal, b.smooth));
    }

    // A checkpoint from other settings is refused, not silently used.
    let other = ReconConfig { seed: 99, ..cfg.clone() };
    let ck = Checkpoint::from_bytes(&resumed_checkpoint(&inp, &cfg).to_bytes()).unwrap();
    let control = Control { resume: Some(ck), ..Control::default() };
    assert!(matches!(
        recon::reconstruct_with(&inp, &other, control, |_, _, _| {}),
        Err(recon::ReconError::Resume(_))
    ));
}

/// Snapshot interval of the interrupted runs (their grids must not depend on it: the shading
/// test compares with a run that takes none).
const SNAPSHOT_EVERY: usize = 10;

/// The checkpoint of a run whose cancel flag is set after global step `step` (the run stops
/// at the next checkpointable step).
fn cancelled_at(inp: &recon::ReconInput, cfg: &ReconConfig, step: usize) -> Checkpoint {
    let cancel = AtomicBool::new(false);
    let control = Control { cancel: Some(&cancel), snapshot_every: SNAPSHOT_EVERY, ..Control::default() };
    let outcome = recon::reconstruct_with(inp, cfg, control, |s, _, _| {
        if s == step {
            cancel.store(true, Ordering::Relaxed);
        }
    })
    .unwrap();
    match outcome {
        Outcome::Cancelled(ck) => *ck,
        Outcome::Done(_) => panic!("the run should have been cancelled"),
    }
}

fn resumed_checkpoint(inp: &recon::ReconInput, cfg: &ReconConfig) -> Checkpoint {
    let cancel = AtomicBool::new(true);
    let control = Control { cancel: Some(&cancel), ..Control::default() };
    match recon::reconstruct_with(inp, cfg, control, |_, _, _| {}).unwrap() {
        Outcome::Cancelled(ck) => *ck,
        Outcome::Done(_) => panic!("a set cancel flag stops at step 0"),
    }
}

#[test]
fn downsampled_view_keeps_rays_and_averages_masks() {
    let cap = fixture();
    let inp = input::from_capture(&cap, MaskSource::Truth).unwrap();
    for k in [2usize, 3] {
        let d = recon::downsample_input(&inp, k);
        assert_eq!((d.width, d.height), (inp.width / k as u32, inp.height / k as u32));
        for (u, v) in [(0usize, 0usize), (17, 9), (d.width as usize - 1, d.height as usize - 1)] {
            // The coarse pixel's ray is the ray through its block's centre.
            let centre = ((k * u) as f64 + (k as f64 - 1.0) / 2.0, (k * v) as f64 + (k as f64 - 1.0) / 2.0);
            let coarse = d.rig.camera.pixel_ray(u as f64, v as f64).unwrap();
            let fine = inp.rig.camera.pixel_ray(centre.0, centre.1).unwrap();
            assert!((coarse - fine).norm() < 1e-12, "k {k} pixel ({u}, {v})");
            let w = inp.width as usize;
            let mean: f32 =
                (0..k * k).map(|i| inp.masks[3][(k * v + i / k) * w + k * u + i % k]).sum::<f32>()
                    / (k * k) as f32;
            assert!((d.masks[3][v * d.width as usize + u] - mean).abs() < 1e-6);
        }
    }
}

/// The shading cue on the chair fixture's photos (true rig and masks, default settings,
/// `auto`): it must be chosen, and it must set the normals far better than the shadows
/// alone. Measured: normal MAE 4.62 deg with shading (its normals exported at the shading
/// step, `NORMAL_STEP_SHADING`) against 14.05 deg with shadows only (`umbra recon
/// fixtures/chair --gt-masks --truth-rig --cues shading|shadows`), depth L1 0.377 mm against
/// 1.04 mm; the run is deterministic, the bars leave about 1 deg and 20 % of margin.
#[test]
fn chair_shading_cue_sets_the_normals() {
    let cap = fixture();
    let mut inp = input::from_capture(&cap, MaskSource::Truth).unwrap();
    inp.shading = input::shading_images(&cap).unwrap();
    assert!(inp.shading.is_some(), "the fixture's lights/ photos load for shading");
    let cfg = ReconConfig::default();
    let out = recon::reconstruct(&inp, &cfg, |_, _, _| {}).unwrap();
    eprintln!("cues: {} (fit residual {:?})", out.cues.reason, out.cues.fit_residual);
    assert!(out.cues.shading, "auto must choose shading on rendered Lambertian photos");
    let tmp = tempfile::tempdir().unwrap();
    let m = score(&cap, &out.grid, &inp.rig, out.cues.shading, tmp.path());
    let normal = m.normal.as_ref().unwrap().mae_deg.unwrap();
    let depth = m.depth.as_ref().unwrap().l1.l1_m.unwrap();
    eprintln!("shading + shadows: normal MAE {normal:.2} deg, depth L1 {:.3} mm", depth * 1e3);
    assert!(normal <= 5.6, "normal MAE {normal:.2} deg");
    assert!(depth <= 0.45e-3, "depth L1 {:.3} mm", depth * 1e3);
}

/// An interrupted run with the shading cue resumes to the same grid, and the cue decision
/// travels in the checkpoint.
#[test]
fn interrupted_shading_run_resumes_to_the_same_grid() {
    let cap = fixture();
    let mut inp = input::from_capture(&cap, MaskSource::Truth).unwrap();
    inp.shading = input::shading_images(&cap).unwrap();
    let cfg =
        ReconConfig { levels: vec![32, 48], steps: vec![20, 20], batch: 2048, ..ReconConfig::default() };
    let full = recon::reconstruct(&inp, &cfg, |_, _, _| {}).unwrap();
    assert!(full.cues.shading);
    let ck = cancelled_at(&inp, &cfg, 24);
    let ck = Checkpoint::from_bytes(&ck.to_bytes()).unwrap();
    assert_eq!(ck.cues, full.cues);
    let control = Control { resume: Some(ck), ..Control::default() };
    let Outcome::Done(resumed) = recon::reconstruct_with(&inp, &cfg, control, |_, _, _| {}).unwrap() else {
        panic!("the resumed run should finish")
    };
    assert_eq!(resumed.grid, full.grid, "resumed grid differs from the uninterrupted one");
    assert!(full.log.iter().skip(20).all(|r| r.shading > 0.0), "the shading loss is logged from level 1");
}
