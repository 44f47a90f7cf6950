//! `write_all` on an analytic SDF: every file is written and reads back with the same
//! counts and bounds (glTF through the `gltf` crate, OBJ through `Mesh::read_obj`, PLY through
//! a minimal reader here).
#![allow(clippy::needless_range_loop)]

use std::path::Path;

use nalgebra::Vector3;
use umbra::export::marching::{Clip, Components};
use umbra::export::{export_folder, write_all, ExportError, ExportOptions, MeshFormat};
use umbra::geom::{pose_from_rt, CameraModel};
use umbra::mesh::Mesh;
use umbra::recon::grid::SdfGrid;
use umbra::rig::{Ground, Rig};

/// A camera 0.6 m from the board centre, 40 degrees above it, looking at (0, 0, 0.05).
fn board_rig() -> Rig {
    let eye = Vector3::new(0.0, -0.46, 0.39);
    let z = (Vector3::new(0.0, 0.0, 0.05) - eye).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let r = [[x.x, x.y, x.z], [y.x, y.y, y.z], [z.x, z.y, z.z]];
    let t = -(nalgebra::Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]) * eye);
    let cam_from_world = pose_from_rt(&r, &[t.x, t.y, t.z]);
    // The board plane z = 0 in the camera frame: n_cam = R e_z, d = -n_cam . t_cam... i.e.
    // n . X_cam + d = 0 for X_cam = R X_w + t with X_w.z = 0.
    let n_cam = cam_from_world.rotation * Vector3::z();
    let d = -n_cam.dot(&cam_from_world.translation.vector);
    Rig {
        camera: CameraModel::pinhole(96, 72, 110.0, 110.0, 47.5, 35.5),
        cam_from_world,
        has_board: true,
        ground: Ground::Plane { n_cam: [n_cam.x, n_cam.y, n_cam.z], d },
        lights: vec![],
        bound: None,
    }
}

/// A capsule-ish object standing on the board, partly below it (cut by the clip), with a
/// small separate blob (dropped as a minor component).
fn object_grid() -> SdfGrid {
    let n = 48;
    let voxel = 0.24 / (n - 1) as f64;
    SdfGrid::from_fn([-0.12, -0.12, -0.04], voxel, [n, n, n], (4.0 * voxel) as f32, "board", |p| {
        let body = ((p[0] * p[0] + p[1] * p[1] + (p[2] - 0.05).powi(2)).sqrt() - 0.07) as f32;
        let blob =
            (((p[0] - 0.1).powi(2) + (p[1] - 0.1).powi(2) + (p[2] - 0.1).powi(2)).sqrt() - 0.012) as f32;
        body.min(blob)
    })
}

fn read_ply(path: &Path) -> Mesh {
    let bytes = std::fs::read(path).unwrap();
    let end = b"end_header\n";
    let at = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
    let header = std::str::from_utf8(&bytes[..at]).unwrap();
    assert!(header.starts_with("ply\nformat binary_little_endian 1.0\n"));
    let count = |el: &str| -> usize {
        let line = header.lines().find(|l| l.starts_with(&format!("element {el} "))).unwrap();
        line.split_whitespace().nth(2).unwrap().parse().unwrap()
    };
    let (nv, nf) = (count("vertex"), count("face"));
    assert!(
        header.contains("property float nx\n") && header.contains("property list uchar uint vertex_indices")
    );
    let f32_at = |o: usize| f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()) as f64;
    let mut m = Mesh::default();
    let mut o = at;
    for _ in 0..nv {
        m.positions.push([f32_at(o), f32_at(o + 4), f32_at(o + 8)]);
        m.normals.push([f32_at(o + 12), f32_at(o + 16), f32_at(o + 20)]);
        o += 24;
    }
    for _ in 0..nf {
        assert_eq!(bytes[o], 3);
        let u = |k: usize| u32::from_le_bytes(bytes[o + 1 + 4 * k..o + 5 + 4 * k].try_into().unwrap());
        m.triangles.push([u(0), u(1), u(2)]);
        o += 13;
    }
    assert_eq!(o, bytes.len(), "trailing bytes");
    m
}

fn assert_bounds_close(a: ([f64; 3], [f64; 3]), b: ([f64; 3], [f64; 3]), tol: f64) {
    for k in 0..3 {
        assert!((a.0[k] - b.0[k]).abs() <= tol && (a.1[k] - b.1[k]).abs() <= tol, "{a:?} vs {b:?}");
    }
}

#[test]
fn write_all_files_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let rig = board_rig();
    let grid = object_grid();
    grid.write(&dir.path().join("sdf.bin")).unwrap();
    rig.write_json(&dir.path().join("rig.json")).unwrap();
    let report = export_folder(dir.path(), &ExportOptions::default()).unwrap();
    assert_eq!(report.clip, Clip::BoardZ);
    assert_eq!((report.components.found, report.components.kept), (2, 1));
    for name in ["mesh.obj", "mesh.ply", "mesh.glb", "depth.exr", "normal.exr", "depth.png", "normal.png"] {
        assert!(dir.path().join(name).is_file(), "{name} missing");
    }
    // No temporary file left behind by the atomic writers.
    assert!(std::fs::read_dir(dir.path()).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .ends_with(".tmp")));
    let (lo, hi) = report.bounds;
    assert_eq!(lo[2], 0.0, "the base is cut flat at the board");
    assert!((hi[2] - 0.12).abs() < 0.002 && (lo[0] + 0.07).abs() < 0.002, "{lo:?} {hi:?}");

    let obj = Mesh::read_obj(&dir.path().join("mesh.obj")).unwrap();
    assert_eq!((obj.positions.len(), obj.triangles.len()), (report.vertices, report.triangles));
    assert_eq!(obj.normals.len(), obj.positions.len());
    // OBJ keeps 7 decimals: 5e-8 m.
    assert_bounds_close(obj.bounds().unwrap(), report.bounds, 1e-7);

    let ply = read_ply(&dir.path().join("mesh.ply"));
    assert_eq!((ply.positions.len(), ply.triangles.len()), (report.vertices, report.triangles));
    assert_eq!(ply.triangles, obj.triangles);
    // f32 near 0.1 m: 7.5e-9 m.
    assert_bounds_close(ply.bounds().unwrap(), report.bounds, 1e-7);

    let bytes = std::fs::read(dir.path().join("mesh.glb")).unwrap();
    let gltf = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = gltf.blob.as_deref().unwrap();
    assert_eq!(gltf.meshes().count(), 1);
    assert_eq!(gltf.nodes().count(), 1);
    let prim = gltf.meshes().next().unwrap().primitives().next().unwrap();
    assert_eq!(prim.mode(), gltf::mesh::Mode::Triangles);
    let reader = prim.reader(|_| Some(blob));
    let pos: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    let nrm: Vec<[f32; 3]> = reader.read_normals().unwrap().collect();
    let idx: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
    assert_eq!((pos.len(), nrm.len(), idx.len()), (report.vertices, report.vertices, 3 * report.triangles));
    for (t, chunk) in obj.triangles.iter().zip(idx.chunks(3)) {
        assert_eq!(&t[..], chunk);
    }
    // y-up: glTF (x, y, z) = board (x, z, -y).
    let bb = prim.bounding_box();
    let want_lo = [lo[0], lo[2], -hi[1]];
    let want_hi = [hi[0], hi[2], -lo[1]];
    for k in 0..3 {
        assert!((bb.min[k] as f64 - want_lo[k]).abs() < 1e-7 && (bb.max[k] as f64 - want_hi[k]).abs() < 1e-7);
    }
    for (p, n) in pos.iter().zip(&nrm) {
        let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        assert!((l - 1.0).abs() < 1e-5);
        for k in 0..3 {
            assert!(p[k] >= bb.min[k] && p[k] <= bb.max[k]);
        }
    }
    // The cap faces down: -y in glTF.
    let cap: Vec<_> = pos.iter().zip(&nrm).filter(|(p, _)| p[1] == 0.0).collect();
    assert!(!cap.is_empty() && cap.iter().filter(|(_, n)| n[1] < -0.99).count() * 2 > cap.len());
}

#[test]
fn options_formats_components_and_errors() {
    let dir = tempfile::tempdir().unwrap();
    let rig = board_rig();
    let grid = object_grid();
    let opts = ExportOptions {
        formats: vec![MeshFormat::Ply],
        components: Components::AtLeast(0),
        maps: false,
        ..ExportOptions::default()
    };
    let r = write_all(&grid, &rig, dir.path(), &opts).unwrap();
    assert_eq!((r.components.found, r.components.kept), (2, 2));
    assert!(dir.path().join("mesh.ply").is_file() && !dir.path().join("mesh.obj").exists());
    assert!(!dir.path().join("depth.exr").exists());
    // Resampling to 97 samples along the longest axis halves the voxel.
    let opts = ExportOptions { resolution: Some(95), maps: false, ..ExportOptions::default() };
    let r2 = write_all(&grid, &rig, dir.path(), &opts).unwrap();
    assert_eq!(r2.dims[0], 96);
    assert!((r2.voxel - grid.voxel / 2.0).abs() < 1e-12);
    let vol_err = r2.volume_m3 / r.volume_m3 - 1.0;
    assert!(vol_err.abs() < 0.01, "resampled volume differs by {vol_err}");
    assert!(matches!(
        write_all(&grid, &rig, dir.path(), &ExportOptions { resolution: Some(3), ..opts.clone() }),
        Err(ExportError::Resolution(3))
    ));
    let mut no_board = rig.clone();
    no_board.has_board = false;
    assert!(matches!(write_all(&grid, &no_board, dir.path(), &opts), Err(ExportError::FrameMismatch { .. })));
    let empty = SdfGrid::from_fn([0.0; 3], 0.01, [8; 3], 0.05, "board", |_| 1.0);
    assert!(matches!(write_all(&empty, &rig, dir.path(), &opts), Err(ExportError::EmptyMesh)));
    assert!(matches!(export_folder(&dir.path().join("nope"), &opts), Err(ExportError::Grid(_))));
}
