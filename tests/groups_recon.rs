//! The shading cue on photos lit by two lights each (`[lights] groups`, issue 22): the
//! reconstruction predicts each photo as the sum of its lights' shading, so with the true
//! rig and the true per-light masks the grouped chair's normals come out as the one-light
//! chair's do (`tests/recon.rs`, `chair_shading_cue_sets_the_normals`).

use std::process::Command;

use umbra::capture::Capture;
use umbra::eval::{self, EvalOptions};
use umbra::export::{self, ExportOptions};
use umbra::recon::input::{self, MaskSource};
use umbra::recon::{self as recon, ReconConfig};

#[test]
fn grouped_photos_shading_sets_the_normals() {
    let t = tempfile::tempdir().unwrap();
    let dir = t.path().join("g2");
    // fixtures/chair's scene and lights, each photo the sum of two of its lights.
    let out = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["synth", "chair", "--size", "256x192", "--lights", "16", "--seed", "1", "--groups", "2", "-q"])
        .arg("-o")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cap = Capture::load(&dir).unwrap();
    assert_eq!(cap.lights.len(), 8);
    let mut inp = input::from_capture(&cap, MaskSource::Truth).unwrap();
    inp.shading = input::shading_images(&cap).unwrap();
    let images = inp.shading.as_ref().expect("grouped photos load for shading");
    assert_eq!((images.intensity.len(), images.light_scale.len()), (8, 16));
    let res = recon::reconstruct(&inp, &ReconConfig::default(), |_, _, _| {}).unwrap();
    eprintln!("cues: {} (fit residual {:?})", res.cues.reason, res.cues.fit_residual);
    assert!(res.cues.shading, "auto must choose shading on grouped Lambertian renders");
    let out_dir = t.path().join("out");
    std::fs::create_dir_all(&out_dir).unwrap();
    export::write_all(&res.grid, &inp.rig, &out_dir, &ExportOptions::default().fitted(res.cues.shading))
        .unwrap();
    let opts = EvalOptions { board: cap.config.board.clone(), ..EvalOptions::default() };
    let m = eval::evaluate(&out_dir, &cap.gt, &opts).unwrap_or_else(|e| panic!("evaluate: {e}"));
    let normal = m.normal.as_ref().unwrap().mae_deg.unwrap();
    let depth = m.depth.as_ref().unwrap().l1.l1_m.unwrap();
    eprintln!("grouped, shading + shadows: normal MAE {normal:.2} deg, depth L1 {:.3} mm", depth * 1e3);
    // Measured: 5.35 deg and 0.372 mm (deterministic; 2048 shading pixels a step, the normals
    // at the shading step). The same photos and true masks with the shadows alone gave
    // 1.08 mm / 14.1 deg (`umbra recon g2 --gt-masks --cues shadows`, docs/recon.md, light
    // groups). The bars leave about 1.2 deg and 20 %.
    assert!(normal <= 6.5, "normal MAE {normal:.2} deg");
    assert!(depth <= 0.45e-3, "depth L1 {:.3} mm", depth * 1e3);
}
