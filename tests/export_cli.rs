//! `umbra export OUT` end to end on a folder holding sdf.bin and rig.json.

use std::process::Command;

use umbra::geom::{CameraModel, Pose};
use umbra::recon::grid::SdfGrid;
use umbra::rig::{Ground, Rig};

#[test]
fn cli_writes_the_requested_files() {
    let dir = tempfile::tempdir().unwrap();
    // No board: the world is the camera frame; a sphere 0.4 m in front of the camera.
    let rig = Rig {
        camera: CameraModel::pinhole(64, 48, 70.0, 70.0, 31.5, 23.5),
        cam_from_world: Pose::identity(),
        has_board: false,
        ground: Ground::None,
        lights: vec![],
        bound: None,
    };
    let grid = SdfGrid::from_fn([-0.1, -0.1, 0.3], 0.2 / 39.0, [40; 3], 0.02, "camera", |p| {
        ((p[0] * p[0] + p[1] * p[1] + (p[2] - 0.4).powi(2)).sqrt() - 0.07) as f32
    });
    grid.write(&dir.path().join("sdf.bin")).unwrap();
    rig.write_json(&dir.path().join("rig.json")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["export", dir.path().to_str().unwrap(), "--format", "ply,glb", "--resolution", "48"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("1 of 1 components kept"), "{stdout}");
    for name in ["mesh.ply", "mesh.glb", "depth.exr", "normal.exr", "depth.png", "normal.png"] {
        assert!(dir.path().join(name).is_file(), "{name} missing");
    }
    assert!(!dir.path().join("mesh.obj").exists());
    let bad = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["export", dir.path().to_str().unwrap(), "--format", "stl"])
        .output()
        .unwrap();
    // A usage error of clap's: exit 2, the choices listed.
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("[possible values: obj, ply, glb]"));
}
