//! Shadow masks from photos (issue 5): agreement with the true shadows away from edges.

use std::path::Path;

use umbra::capture::config::Encoding;
use umbra::capture::{image_io, Capture};
use umbra::masks::{score_light, score_silhouette, threshold, MaskOptions};
use umbra::raster::{otsu, remove_specks};
use umbra::recon::input::rig_from_truth;

mod common;

fn grey(p: &Path) -> Vec<f32> {
    image_io::load_linear(p, Encoding::Linear).unwrap().to_grey().data
}

/// (worst agreement, worst confident agreement, worst confident fraction) over the lights.
fn scores(cap: &Capture, with_rig: bool) -> (f64, f64, f64) {
    let rig = with_rig.then(|| rig_from_truth(cap).unwrap());
    let obs = threshold(cap, rig.as_ref(), &MaskOptions::default()).unwrap();
    assert!(!obs.given);
    let mut worst = (1.0f64, 1.0f64, 1.0f64);
    for (i, s) in cap.gt.shadows.iter().enumerate() {
        let sc = score_light(&obs.masks[i], &obs.confidence[i], &grey(&s.path), obs.width, obs.height, 1);
        worst = (
            worst.0.min(sc.agreement),
            worst.1.min(sc.confident_agreement),
            worst.2.min(sc.confident_fraction),
        );
        assert!(obs.confidence[i].iter().all(|c| (0.0..=1.0).contains(c)));
    }
    worst
}

#[test]
fn chair_fixture_with_truth_rig() {
    let cap = Capture::load(Path::new("fixtures/chair")).unwrap();
    let (a, c, f) = scores(&cap, true);
    // Measured: worst light 0.9944, confident 0.9977, confident fraction 0.9624 (before the
    // free-normal fit's offset: 0.9945, 0.9978, 0.9635).
    assert!(a >= 0.99, "worst agreement {a}");
    assert!(c >= 0.995, "worst confident agreement {c}");
    assert!(f >= 0.95, "worst confident fraction {f}");
}

/// rig-chair (independent Mitsuba path tracer: interreflections, 8-bit sRGB, noise, weak
/// ambient), put together from fixtures/rig-chair-lights and fixtures/masks/rig-chair.
#[test]
fn rig_chair_path_traced() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("rig-chair");
    common::rig_chair_with_object(&root);
    let cap = Capture::load(&root).unwrap();
    let (a, c, f) = scores(&cap, true);
    // Timing of the 16 masks of 512 x 512 (decoding included), best of 3: printed, not
    // asserted (the test machine is shared); CPU seconds from /proc where there is one.
    let rig = rig_from_truth(&cap).unwrap();
    let (mut wall, mut cpu) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..3 {
        let (t0, c0) = (std::time::Instant::now(), umbra::bench::process_cpu_seconds().unwrap_or(0.0));
        threshold(&cap, Some(&rig), &MaskOptions::default()).unwrap();
        wall = wall.min(t0.elapsed().as_secs_f64());
        cpu = cpu.min(umbra::bench::process_cpu_seconds().unwrap_or(0.0) - c0);
    }
    eprintln!("rig-chair masks: worst {a:.4}, confident {c:.4} of {f:.4}; {wall:.3} s wall, {cpu:.2} s CPU");
    // Measured (truth rig): worst light 0.9955 (001; 0.9834 before the free-normal fit had an
    // offset), confident 0.9992, confident fraction 0.9699 (009). Issue 5 asks 0.99 / 0.995 /
    // 0.95.
    assert!(a >= 0.99, "worst agreement {a}");
    assert!(c >= 0.995, "worst confident agreement {c}");
    assert!(f >= 0.95, "worst confident fraction {f}");
}

#[test]
fn chair_silhouette_misses_nothing() {
    let cap = Capture::load(Path::new("fixtures/chair")).unwrap();
    let sil = umbra::capture::silhouette::silhouette(&cap).unwrap().unwrap();
    let truth: Vec<bool> = grey(cap.gt.mask.as_ref().unwrap()).iter().map(|&v| v >= 0.5).collect();
    let s = score_silhouette(&sil, &truth);
    // Measured: 1 of 3876 object px missed (an outline pixel the photos show as ground), 5758 px
    // marked (6084 before ground the photos show was given back; the |scene - ground| outline
    // of recon::input marks 7740 before its own dilation).
    assert!(s.missed_fraction * s.object_px as f64 <= 3.0, "{s:?}");
    assert!(s.marked_px < 2 * s.object_px, "{s:?}");
}

/// The knot's loops: ground seen through them is ground in every photo, so the silhouette
/// leaves it out although the filled outline holds it.
#[test]
fn knot_silhouette_leaves_out_the_ground_seen_through_its_loops() {
    let cap = Capture::load(Path::new("fixtures/knot")).unwrap();
    let (w, h) = (cap.image_size.0 as usize, cap.image_size.1 as usize);
    let sil = umbra::capture::silhouette::silhouette(&cap).unwrap().unwrap();
    let truth: Vec<bool> = grey(cap.gt.mask.as_ref().unwrap()).iter().map(|&v| v >= 0.5).collect();
    let s = score_silhouette(&sil, &truth);
    let loops = umbra::raster::fill_holes(&truth, w, h);
    let open = (0..w * h).filter(|&p| loops[p] && !truth[p] && !sil[p]).count();
    let ground_in_loops = (0..w * h).filter(|&p| loops[p] && !truth[p]).count();
    eprintln!("knot silhouette: {s:?}; {open} of {ground_in_loops} ground px in the loops left out");
    // Measured: 1 of 2073 object px missed, 3174 px marked (3387 before); 68 of the 410 ground
    // px inside the loops left out (none before).
    assert!(s.missed_fraction * s.object_px as f64 <= 3.0, "{s:?}");
    assert!(s.marked_px <= 3300, "{s:?}");
    assert!(open >= 45, "{open} of {ground_in_loops} ground px in the loops left out");
}

#[test]
fn harder_synth_capture() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cap");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["synth", "chair", "-o"])
        .arg(&out)
        .args(["--size", "192x144", "--lights", "8", "--ambient", "0.1", "--noise", "3", "--seed", "3"])
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let cap = Capture::load(&out).unwrap();
    let (a, c, _) = scores(&cap, true);
    // Measured: worst light 0.9721, confident 0.9727 (8 lights at 192 x 144; the same scene at
    // 512 x 512 with 16 lights, seed 1: worst 0.9934, 0.9936 before the free-normal fit's
    // offset). Before the silhouette dropped noise clumps: 0.923.
    assert!(a >= 0.965, "worst agreement {a}");
    assert!(c >= 0.965, "worst confident agreement {c}");
}

#[test]
fn deepshadow_cactus_thresholded_and_given() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cactus");
    umbra::eval::deepshadow::import(Path::new("fixtures/deepshadow/cactus"), &out).unwrap();
    // Given masks are used as they are.
    let cap = Capture::load(&out).unwrap();
    let obs = threshold(&cap, None, &MaskOptions::default()).unwrap();
    assert!(obs.given);
    let m0 = grey(&cap.masks[0].path);
    assert_eq!(obs.masks[0], m0);
    assert!(obs.confidence[0].iter().zip(&m0).all(|(c, m)| (c - (2.0 * m - 1.0).abs()).abs() < 1e-6));
    // Thresholded from *_img.png against *_shadow1.png.
    std::fs::remove_dir_all(out.join("masks")).unwrap();
    let cap = Capture::load(&out).unwrap();
    let (worst, _, _) = scores(&cap, true);
    // Measured: worst 0.9960 (log-Otsu floor split; the free-normal fit gave 0.916).
    assert!(worst >= 0.99, "worst agreement {worst}");
}

#[test]
fn deepshadow_sine_surface_thresholded() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sine");
    umbra::eval::deepshadow::import(Path::new("fixtures/deepshadow/sine_surface"), &out).unwrap();
    std::fs::remove_dir_all(out.join("masks")).unwrap();
    let cap = Capture::load(&out).unwrap();
    let (worst, _, _) = scores(&cap, true);
    // Measured: worst 0.9864 (issue 5 asks 0.98; the free-normal fit gave 0.750).
    assert!(worst >= 0.98, "worst agreement {worst}");
}

#[test]
fn otsu_splits_two_classes() {
    let v: Vec<f32> = (0..1000)
        .map(|i| if i % 3 == 0 { 0.05 + (i % 7) as f32 * 0.01 } else { 0.9 + (i % 5) as f32 * 0.01 })
        .collect();
    let (t, m0, m1) = otsu(v.into_iter(), 1.5).unwrap();
    assert!(t > 0.12 && t < 0.9, "{t}");
    assert!((m0 - 0.08).abs() < 0.02 && (m1 - 0.92).abs() < 0.02, "{m0} {m1}");
}

#[test]
fn specks_are_flipped() {
    let (w, h) = (10, 10);
    let mut m = vec![false; w * h];
    m[55] = true; // a one-pixel speck
    for p in m.iter_mut().take(30) {
        *p = true; // a large region
    }
    remove_specks(&mut m, w, h, 4);
    assert!(!m[55]);
    assert!(m[..30].iter().all(|&v| v));
}
