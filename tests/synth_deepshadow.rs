//! `umbra synth --layout deepshadow` writes a folder that `umbra import deepshadow` reads as it
//! reads the published scenes (kept here, not in `synth`, which sits below `eval`).

use umbra::eval::deepshadow::{world_to_camera, DeepShadowScene};
use umbra::synth::deepshadow::{light_positions, write_deepshadow, DeepShadowOptions, CAMERA_HEIGHT};

/// The written folder reads back through the DeepShadow reader, with the lights in the
/// frame the importer expects: a light's camera-frame position is the board position seen
/// by the camera.
#[test]
fn writes_a_folder_the_importer_reads() {
    let dir = tempfile::tempdir().unwrap();
    let o = DeepShadowOptions { size: 32, focal_px: 44.4, lights: 4, spp_side: 1, ..Default::default() };
    assert_eq!(write_deepshadow(&o, dir.path()).unwrap(), 4);
    let s = DeepShadowScene::read(dir.path()).unwrap();
    assert_eq!((s.width, s.height, s.names.len()), (32, 32, 4));
    let want = light_positions(&o);
    for (got, b) in s.lights_world.iter().zip(&want) {
        let cam = world_to_camera(*got);
        let expect = [b.x, -b.y, CAMERA_HEIGHT - b.z];
        for a in 0..3 {
            assert!((cam[a] - expect[a]).abs() < 1e-9, "{cam:?} vs {expect:?}");
        }
    }
    let depth = s.read_depth().unwrap();
    // The blob (radius 1.5, lumps up to +20 %) stands on the floor at depth 8: the centre
    // pixel sees its top, 3 to 3.7 units nearer.
    let centre = depth.data[(16 * 32 + 16) as usize];
    assert!(centre > 4.3 && centre < 5.0, "centre depth {centre}");
    assert!(depth.data.iter().all(|d| *d > 0.0 && *d <= 8.0 + 1e-4));
}
