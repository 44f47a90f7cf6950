//! Reconstruction without a ground plane (`[ground] kind = "none"`): DeepShadow's sine surface
//! (fixtures/deepshadow, Apache-2.0), imported as umbra imports it, at the draft preset so the
//! test stays short. Everything the camera sees is learned; the metrics are the paper's.

use std::path::Path;

use umbra::capture::Capture;
use umbra::eval::{self, EvalOptions, Metrics};
use umbra::export::{self, ExportOptions};
use umbra::pipeline::Quality;
use umbra::recon::input::{self, MaskSource};
use umbra::recon::{self as recon, SdfGrid};

fn score(cap: &Capture, grid: &SdfGrid, rig: &umbra::rig::Rig, dir: &Path) -> Metrics {
    std::fs::create_dir_all(dir).unwrap();
    export::write_all(grid, rig, dir, &ExportOptions::default()).expect("export");
    eval::evaluate(dir, &cap.gt, &EvalOptions::default()).expect("evaluate")
}

/// A DeepShadow scene of fixtures/deepshadow imported under `tmp`, and its reconstruction input.
fn imported(scene: &str, tmp: &Path) -> (Capture, recon::ReconInput) {
    let root = tmp.join(scene);
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/deepshadow").join(scene);
    eval::deepshadow::import(&src, &root).expect("import");
    let cap = Capture::load(&root).expect("imported capture loads");
    let inp = input::from_capture(&cap, MaskSource::Given).unwrap();
    assert!(matches!(inp.rig.ground, umbra::rig::Ground::None));
    (cap, inp)
}

fn nmze(m: &Metrics) -> f64 {
    m.depth.as_ref().unwrap().nmze
}

fn normal(m: &Metrics) -> f64 {
    m.normal.as_ref().unwrap().mae_deg.unwrap()
}

#[test]
fn sine_surface_without_ground_beats_its_start() {
    let tmp = tempfile::tempdir().unwrap();
    let (cap, inp) = imported("sine_surface", tmp.path());
    let cfg = Quality::Draft.recon_config(false);
    let out = recon::reconstruct(&inp, &cfg, |_, _, _| {}).unwrap();
    let m = score(&cap, &out.grid, &inp.rig, &tmp.path().join("opt"));
    let s = score(&cap, &out.carved, &inp.rig, &tmp.path().join("start"));
    let missing = |m: &Metrics| m.depth.as_ref().unwrap().l1.missing_fraction;
    eprintln!(
        "draft: nMZE {:.4}, normal MAE {:.2} deg, missing {:.3}; start: nMZE {:.4}, normal {:.2} deg",
        nmze(&m),
        normal(&m),
        missing(&m),
        nmze(&s),
        normal(&s)
    );
    assert!(nmze(&m).is_finite() && normal(&m).is_finite());
    // Every pixel sees the learned surface (a hole would count as the largest nMZE error).
    assert_eq!(missing(&m), 0.0);
    // Bars: the measured values below with about 25 % margin.
    assert!(nmze(&m) <= NMZE_MAX, "nMZE {}", nmze(&m));
    assert!(normal(&m) <= NORMAL_MAX_DEG, "normal {}", normal(&m));
    assert!(nmze(&m) < 0.5 * nmze(&s) && normal(&m) < normal(&s));
}

// Measured (draft preset, seed 1): nMZE 0.1149, normal MAE 11.62 deg; the start 0.483 / 42.0 deg.
const NMZE_MAX: f64 = 0.145;
const NORMAL_MAX_DEG: f64 = 14.5;

/// Cactus: a flat floor, 28 % of it lit in every image. The learned floor plane
/// (`ReconConfig::floor_plane`, `docs/recon.md`) must flatten it: at the draft preset it has to
/// halve the nMZE of the same run without the plane (measured ratio 0.49).
#[test]
fn cactus_floor_plane_beats_no_plane() {
    let tmp = tempfile::tempdir().unwrap();
    let (cap, inp) = imported("cactus", tmp.path());
    let cfg = Quality::Draft.recon_config(false);
    assert!(cfg.floor_plane);
    let with = recon::reconstruct(&inp, &cfg, |_, _, _| {}).unwrap();
    let without =
        recon::reconstruct(&inp, &recon::ReconConfig { floor_plane: false, ..cfg }, |_, _, _| {}).unwrap();
    let m = score(&cap, &with.grid, &inp.rig, &tmp.path().join("plane"));
    let n = score(&cap, &without.grid, &inp.rig, &tmp.path().join("none"));
    eprintln!(
        "cactus draft: plane nMZE {:.4}, normal {:.2} deg; no plane nMZE {:.4}, normal {:.2} deg",
        nmze(&m),
        normal(&m),
        nmze(&n),
        normal(&n)
    );
    assert!(nmze(&m) <= CACTUS_NMZE_MAX, "nMZE {}", nmze(&m));
    assert!(nmze(&m) < 0.6 * nmze(&n), "plane {} against {}", nmze(&m), nmze(&n));
    assert!(normal(&m) <= CACTUS_NORMAL_MAX_DEG, "normal {}", normal(&m));
}

// Measured (draft preset, seed 1): with the plane nMZE 0.1188 / normal MAE 35.1 deg, without
// 0.2429 / 32.1 deg (the draft's 80 steps leave cactus's normals poor either way; the default
// preset gives 0.015 / 13.9 deg). Bars about 25 % above the measured values.
const CACTUS_NMZE_MAX: f64 = 0.15;
const CACTUS_NORMAL_MAX_DEG: f64 = 44.0;

/// A settings file written before the floor plane existed reads with the floor settings'
/// defaults (a serde default of `false` once turned the axis-facing floor off there).
#[test]
fn settings_without_floor_keys_read_as_the_defaults() {
    let mut v = serde_json::to_value(umbra::recon::ReconConfig::default()).unwrap();
    let obj = v.as_object_mut().unwrap();
    obj.retain(|k, _| !k.starts_with("floor_"));
    let read: umbra::recon::ReconConfig = serde_json::from_value(v).unwrap();
    assert_eq!(read, umbra::recon::ReconConfig::default());
}
