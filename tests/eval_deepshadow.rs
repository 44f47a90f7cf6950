//! The DeepShadow importer on the two committed scenes (`fixtures/deepshadow/`, Apache-2.0):
//! the light conversion is checked against the given shadow masks, and the imported capture
//! loads cleanly and passes `umbra info`.

use std::path::{Path, PathBuf};
use std::process::Command;

use umbra::capture::Capture;
use umbra::eval::deepshadow::{
    agreement, cast_shadows, import, world_to_camera, CastOptions, DeepShadowScene, PrincipalPoint,
};

fn scene(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/deepshadow").join(name)
}

/// Mean and worst agreement of the cast shadows with the given masks, over every `step`-th light.
fn agreement_stats(
    s: &DeepShadowScene,
    pp: PrincipalPoint,
    step: usize,
    to_cam: impl Fn([f64; 3]) -> [f64; 3],
) -> (f64, f64) {
    let cam = s.camera(pp);
    let depth = s.read_depth().unwrap();
    let normals = s.read_normals().unwrap();
    let opts = CastOptions::default();
    let (mut sum, mut worst, mut n) = (0.0, 1.0f64, 0);
    for (i, l) in s.lights_world.iter().enumerate().step_by(step) {
        let lit = cast_shadows(&cam, &depth, Some(&normals), to_cam(*l), &opts);
        let a = agreement(&lit, &s.read_shadow(i).unwrap());
        sum += a;
        worst = worst.min(a);
        n += 1;
    }
    (sum / n as f64, worst)
}

#[test]
fn light_conversion_reproduces_the_given_shadows() {
    for name in ["cactus", "sine_surface"] {
        let s = DeepShadowScene::read(&scene(name)).unwrap();
        let (ours, worst) = agreement_stats(&s, PrincipalPoint::PixelCentre, 1, world_to_camera);
        // The alternatives on every 4th light (enough to rank them, and quick).
        let (half, _) = agreement_stats(&s, PrincipalPoint::HalfSize, 4, world_to_camera);
        let (ours4, _) = agreement_stats(&s, PrincipalPoint::PixelCentre, 4, world_to_camera);
        let (as_cam, _) = agreement_stats(&s, PrincipalPoint::PixelCentre, 4, |p| p);
        let (no_flip, _) = agreement_stats(&s, PrincipalPoint::PixelCentre, 4, |p| [p[0], p[1], 1.0 - p[2]]);
        eprintln!(
            "{name}: agreement {ours:.4} (worst light {worst:.4}); every 4th light: (W-1)/2 {ours4:.4}, \
             W/2 {half:.4}, lights as camera frame {as_cam:.4}, y not flipped {no_flip:.4}"
        );
        // Measured: cactus 0.976 (worst 0.970), sine_surface 0.960 (worst 0.930).
        assert!(ours >= 0.95 && worst >= 0.92, "{name}: {ours} {worst}");
        // The inverted mask reading would agree on 1 - ours: 255 means lit.
        assert!(1.0 - ours < 0.05);
        // Measured: as camera frame ~0.5, y not flipped ~0.8.
        assert!(ours4 > as_cam + 0.1 && ours4 > no_flip + 0.05, "{as_cam} {no_flip}");
        // The principal point choice is invisible in the shadows (measured difference < 1e-4).
        assert!((ours4 - half).abs() < 1e-3);
    }
}

#[test]
fn imported_capture_loads_and_passes_info() {
    let tmp = tempfile::tempdir().unwrap();
    for name in ["cactus", "sine_surface"] {
        let out = tmp.path().join(name);
        let rep = import(&scene(name), &out).unwrap();
        let cap = Capture::load(&out).unwrap();
        assert_eq!(cap.lights.len(), rep.lights);
        assert_eq!(cap.masks.len(), rep.lights);
        assert_eq!(cap.gt.shadows.len(), rep.lights);
        assert_eq!(cap.image_size, (128, 128));
        assert!(cap.verify_images().is_empty());
        let truth = cap.ground_truth().unwrap().unwrap();
        assert_eq!(truth.lights_camera.len(), rep.lights);
        assert!(truth.r.is_none() && truth.t.is_none());
        let given = cap.config.lights.positions.as_ref().unwrap();
        let s = DeepShadowScene::read(&scene(name)).unwrap();
        for ((g, t), w) in given.iter().zip(&truth.lights_camera).zip(&s.lights_world) {
            let c = world_to_camera(*w);
            // TOML and JSON round-trips keep f64 to the last ulp or so.
            for k in 0..3 {
                assert!((g[k] - c[k]).abs() < 1e-12 && (t[k] - c[k]).abs() < 1e-12);
            }
        }
        assert_eq!(cap.config.camera.as_ref().unwrap().cx, 63.5);
        let run = Command::new(env!("CARGO_BIN_EXE_umbra")).arg("info").arg(&out).output().unwrap();
        let stdout = String::from_utf8_lossy(&run.stdout);
        assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
        assert!(stdout.contains("problems  none"), "{stdout}");
    }
}
