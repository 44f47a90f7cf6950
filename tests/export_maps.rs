//! Depth and normal maps of an analytic sphere match the analytic ray-sphere answer.

use std::path::Path;

use nalgebra::{Point3, Vector3};
use umbra::export::maps::{
    depth_preview, normal_preview, render_maps, write_maps, NORMAL_STEP_SHADING, NORMAL_STEP_SHADOWS,
};
use umbra::export::marching::{Clip, Field};
use umbra::geom::{ray_sphere, CameraModel, Pose, Ray};
use umbra::recon::grid::SdfGrid;
use umbra::rig::{Ground, Rig};

fn camera_frame_rig(camera: CameraModel) -> Rig {
    Rig {
        camera,
        cam_from_world: Pose::identity(),
        has_board: false,
        ground: Ground::None,
        lights: vec![],
        bound: None,
    }
}

/// Renders a sphere in front of the camera and compares with ray_sphere; returns
/// (hit pixels, silhouette mismatches, worst depth error / voxel, worst normal angle deg),
/// the normals by central differences `step_voxels` either side.
fn compare(camera: CameraModel, step_voxels: f64) -> (usize, usize, f64, f64) {
    let (c, r) = (Vector3::new(0.03, -0.02, 0.5), 0.1);
    let n = 64;
    let voxel = 0.26 / (n - 1) as f64;
    let origin = [c.x - 0.13, c.y - 0.13, c.z - 0.13];
    let grid = SdfGrid::from_fn(origin, voxel, [n; 3], (4.0 * voxel) as f32, "camera", |p| {
        ((Vector3::from(p) - c).norm() - r) as f32
    });
    let rig = camera_frame_rig(camera.clone());
    let maps = render_maps(&Field::new(&grid, Clip::None), &rig, step_voxels * grid.voxel, 0.0);
    assert_eq!(maps.depth_m.len(), (camera.width * camera.height) as usize);
    let (mut hits, mut mismatch, mut worst_d, mut worst_a) = (0, 0, 0.0f64, 0.0f64);
    for v in 0..camera.height {
        for u in 0..camera.width {
            let i = (v * camera.width + u) as usize;
            let d = camera.pixel_ray(u as f64, v as f64).unwrap();
            let got = maps.depth_m[i] as f64;
            match ray_sphere(&Ray { origin: Vector3::zeros(), dir: d }, &c, r) {
                Some((t, _)) => {
                    let x = d * t;
                    let n_true = (x - c) / r;
                    // Grazing rays (within ~1 voxel of the silhouette) may miss the sampled sphere.
                    let cos = -n_true.dot(&d);
                    if got == 0.0 {
                        mismatch += 1;
                        assert!(cos < 0.3, "pixel ({u}, {v}) missed, cos {cos}");
                        continue;
                    }
                    hits += 1;
                    if cos > 0.3 {
                        worst_d = worst_d.max((got - x.z).abs() / voxel);
                        let nm = maps.normal_cam[i];
                        let ng = Vector3::new(nm[0] as f64, nm[1] as f64, nm[2] as f64);
                        assert!((ng.norm() - 1.0).abs() < 1e-5);
                        worst_a = worst_a.max(ng.dot(&n_true).clamp(-1.0, 1.0).acos().to_degrees());
                    }
                }
                None => {
                    if got != 0.0 {
                        mismatch += 1;
                        // Only just outside the silhouette.
                        let dist = (Point3::from(c) - Point3::from(d * d.dot(&c))).norm();
                        assert!(
                            dist < r + voxel,
                            "pixel ({u}, {v}) hit {got} m but the ray misses by {}",
                            dist - r
                        );
                    }
                }
            }
        }
    }
    (hits, mismatch, worst_d, worst_a)
}

#[test]
fn pinhole_sphere_depth_and_normals() {
    let cam = CameraModel::pinhole(160, 120, 180.0, 180.0, 79.5, 59.5);
    let (hits, mismatch, worst_d, worst_a) = compare(cam, NORMAL_STEP_SHADOWS);
    eprintln!("pinhole: {hits} hits, {mismatch} mismatches, depth err {worst_d:.4} voxel, normal err {worst_a:.3} deg");
    assert!(hits > 3000);
    // Trilinear interpolation of the sampled SDF: depth error O(voxel^2 / r), measured
    // 0.032 voxel. The trilinear gradient's error is O(voxel / r), measured 1.61 degrees
    // (voxel / r = 0.04); the one-voxel central difference the maps take measures 0.08.
    assert!(worst_d < 0.06, "depth error {worst_d} voxel");
    assert!(worst_a < 2.5, "normal error {worst_a} deg");
    assert!(mismatch * 50 < hits, "{mismatch} silhouette mismatches");
}

/// The shading cue's step (0.6 voxel) on the same sphere. Measured 0.24 deg worst, against
/// 0.08 deg at one voxel: the narrower stencil sees more of the trilinear facets, which a
/// sphere (no edges for it to keep) only shows as error. The bar leaves twice that.
#[test]
fn shading_step_normals_on_a_sphere() {
    let cam = CameraModel::pinhole(160, 120, 180.0, 180.0, 79.5, 59.5);
    let (hits, mismatch, worst_d, worst_a) = compare(cam, NORMAL_STEP_SHADING);
    eprintln!("shading step: {hits} hits, {mismatch} mismatches, depth err {worst_d:.4} voxel, normal err {worst_a:.3} deg");
    assert!(hits > 3000 && worst_d < 0.06 && mismatch * 50 < hits);
    assert!(worst_a < 0.5, "normal error {worst_a} deg");
}

#[test]
fn distorted_camera_follows_the_lens_model() {
    let mut cam = CameraModel::pinhole(160, 120, 180.0, 181.0, 80.2, 58.7);
    cam.dist = [-0.25, 0.08, 0.001, -0.0005, 0.01];
    let (hits, mismatch, worst_d, worst_a) = compare(cam, NORMAL_STEP_SHADOWS);
    eprintln!("distorted: {hits} hits, {mismatch} mismatches, depth err {worst_d:.4} voxel, normal err {worst_a:.3} deg");
    assert!(hits > 3000 && worst_d < 0.06 && worst_a < 2.5 && mismatch * 50 < hits);
}

#[test]
fn files_and_previews() {
    let cam = CameraModel::pinhole(120, 90, 140.0, 140.0, 59.5, 44.5);
    let c = Vector3::new(0.0, 0.0, 0.4);
    let grid = SdfGrid::from_fn([-0.1, -0.1, 0.3], 0.2 / 47.0, [48; 3], 0.02, "camera", |p| {
        // A sphere with a dent, so the previews show some shape.
        let q = Vector3::from(p) - c;
        let dent = ((q - Vector3::new(0.05, -0.04, -0.06)).norm() - 0.04) as f32;
        ((q.norm() - 0.08) as f32).max(-dent)
    });
    let maps = render_maps(
        &Field::new(&grid, Clip::None),
        &camera_frame_rig(cam),
        NORMAL_STEP_SHADOWS * grid.voxel,
        0.0,
    );
    let dir = tempfile::tempdir().unwrap();
    let files = write_maps(&maps, dir.path()).unwrap();
    assert_eq!(files.len(), 4);
    let depth = umbra::capture::image_io::load_exr(&dir.path().join("depth.exr")).unwrap();
    assert_eq!((depth.width, depth.height, depth.channels), (120, 90, 1));
    assert_eq!(depth.data, maps.depth_m);
    let normal = umbra::capture::image_io::load_exr(&dir.path().join("normal.exr")).unwrap();
    assert_eq!(normal.channels, 3);
    let centre = (45 * 120 + 60) as usize;
    // Centre pixel: depth 0.4 - 0.08, normal toward the camera (0, 0, -1).
    assert!((maps.depth_m[centre] - 0.32).abs() < 1e-4);
    assert!(
        (normal.data[3 * centre + 2] + 1.0).abs() < 1e-3,
        "{:?}",
        &normal.data[3 * centre..3 * centre + 3]
    );
    assert_eq!(maps.depth_m[0], 0.0, "corner pixel sees nothing");
    let (pw, ph, rgb) = depth_preview(&maps);
    assert_eq!((pw, ph), (120, 90 + 18));
    assert_eq!(&rgb[..3], &[0, 0, 0]);
    let img = image::open(dir.path().join("depth.png")).unwrap();
    assert_eq!((img.width(), img.height()), (pw, ph));
    assert_eq!(normal_preview(&maps)[3 * centre + 2], 0, "n_z = -1 maps to 0");
    if let Ok(keep) = std::env::var("UMBRA_KEEP_MAPS") {
        for f in files {
            std::fs::copy(&f, Path::new(&keep).join(f.file_name().unwrap())).unwrap();
        }
    }
}

/// Box SDF (exact outside, the largest face distance inside).
fn box_sdf(p: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> f64 {
    let mut out = 0.0f64;
    let mut inside = f64::NEG_INFINITY;
    for a in 0..3 {
        let d = (lo[a] - p[a]).max(p[a] - hi[a]);
        out += d.max(0.0).powi(2);
        inside = inside.max(d);
    }
    if inside > 0.0 {
        out.sqrt()
    } else {
        inside
    }
}

#[test]
fn a_skin_on_the_board_is_ground_and_a_low_box_is_not() {
    use umbra::export::maps::{film_height_m, FILM_HEIGHT_VOXELS};
    // Board frame, z up; a camera 0.5 m off, looking down at the origin at about 50 degrees.
    let eye = Point3::new(0.0, -0.32, 0.38);
    let world_from_cam = Pose::face_towards(&eye, &Point3::origin(), &Vector3::new(0.0, 0.0, -1.0));
    let rig = Rig {
        camera: CameraModel::pinhole(160, 120, 260.0, 260.0, 79.5, 59.5),
        cam_from_world: world_from_cam.inverse(),
        has_board: true,
        ground: Ground::None,
        lights: vec![],
        bound: None,
    };
    let voxel = 0.2 / 63.0;
    // A skin half the rule's height on the board, and a box three times that beside it.
    let skin = ([-0.08, -0.06, -0.01], [-0.02, 0.02, 0.5 * FILM_HEIGHT_VOXELS * voxel]);
    let low_box = ([0.02, -0.06, -0.01], [0.08, 0.02, 3.0 * FILM_HEIGHT_VOXELS * voxel]);
    let grid =
        SdfGrid::from_fn([-0.1, -0.1, -0.02], voxel, [64, 64, 32], (4.0 * voxel) as f32, "board", |p| {
            box_sdf(p, skin.0, skin.1).min(box_sdf(p, low_box.0, low_box.1)) as f32
        });
    let field = Field::new(&grid, Clip::BoardZ);
    let step = NORMAL_STEP_SHADOWS * voxel;
    let all = render_maps(&field, &rig, step, 0.0);
    let kept = render_maps(&field, &rig, step, film_height_m(voxel));
    // Where each pixel's hit lies (board frame), from its depth.
    let hit_at = |maps: &umbra::export::maps::Maps, i: usize| {
        let (u, v) = ((i % 160) as f64, (i / 160) as f64);
        let d = rig.camera.pixel_ray(u, v).unwrap();
        let z = maps.depth_m[i] as f64;
        (z > 0.0).then(|| world_from_cam * Point3::from(d * (z / d.z)))
    };
    let (mut skin_all, mut skin_kept, mut box_all, mut box_same) = (0, 0, 0, 0);
    for i in 0..all.depth_m.len() {
        if let Some(p) = hit_at(&all, i) {
            let n = all.normal_cam[i];
            let up = (world_from_cam.rotation * Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64)).z;
            if p.x < 0.0 {
                // The skin's top; its low walls face sideways and are kept.
                if up > 0.5 {
                    skin_all += 1;
                    skin_kept += usize::from(kept.depth_m[i] > 0.0);
                }
            } else {
                box_all += 1;
                box_same +=
                    usize::from(kept.depth_m[i] == all.depth_m[i] && kept.normal_cam[i] == all.normal_cam[i]);
            }
        }
    }
    println!("skin top {skin_all} px, kept {skin_kept}; box {box_all} px, unchanged {box_same}");
    assert!(skin_all > 300, "the skin's top should cover pixels without the rule ({skin_all})");
    assert_eq!(skin_kept, 0, "no pixel of the skin should keep a depth");
    assert!(box_all > 300, "the box should cover pixels ({box_all})");
    assert_eq!(box_same, box_all, "the box's pixels should not change");
}

#[test]
fn a_skin_on_a_known_sloped_ground_is_ground() {
    use umbra::capture::config::GroundKind;
    use umbra::export::maps::{film_height_m, FILM_HEIGHT_VOXELS};
    use umbra::ground::{GroundSurface, SurfaceSource};
    use umbra::mesh::Mesh;
    let eye = Point3::new(0.0, -0.32, 0.38);
    let world_from_cam = Pose::face_towards(&eye, &Point3::origin(), &Vector3::new(0.0, 0.0, -1.0));
    let camera = CameraModel::pinhole(160, 120, 260.0, 260.0, 79.5, 59.5);
    // A ground rising along x at 0.2 (11 degrees): z = 0.2 x, as a board-frame mesh.
    let z_at = |x: f64| 0.2 * x;
    let corners = [[-0.3, -0.3], [0.3, -0.3], [0.3, 0.3], [-0.3, 0.3]];
    let mesh = Mesh {
        positions: corners.iter().map(|c| [c[0], c[1], z_at(c[0])]).collect(),
        normals: vec![],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    };
    let source = SurfaceSource { kind: GroundKind::Mesh, file: "ground.obj".into(), capture: ".".into() };
    let surface = GroundSurface::from_mesh(&mesh, &camera, &world_from_cam.inverse(), source).unwrap();
    let rig = Rig {
        camera,
        cam_from_world: world_from_cam.inverse(),
        has_board: true,
        ground: Ground::Surface(std::sync::Arc::new(surface)),
        lights: vec![],
        bound: None,
    };
    let voxel = 0.2 / 63.0;
    // Along the ground's normal: a skin at half the rule's height on it (x < 0), a slab at
    // three times it (x > 0); nothing under the ground.
    let n = Vector3::new(-0.2, 0.0, 1.0).normalize();
    let above = |p: [f64; 3]| (p[2] - z_at(p[0])) * n.z;
    let grid =
        SdfGrid::from_fn([-0.1, -0.1, -0.04], voxel, [64, 64, 40], (4.0 * voxel) as f32, "board", |p| {
            let h = above(p);
            let top = if p[0] < 0.0 { 0.5 } else { 3.0 } * FILM_HEIGHT_VOXELS * voxel;
            let sides = (p[0].abs() - 0.08).max(-0.06 - p[1]).max(p[1] - 0.02);
            (h - top).max(-h - voxel).max(sides) as f32
        });
    // A known surface has no clip: its hull ends at the surface.
    let field = Field::new(&grid, Clip::None);
    let step = NORMAL_STEP_SHADOWS * voxel;
    let all = render_maps(&field, &rig, step, 0.0);
    let kept = render_maps(&field, &rig, step, film_height_m(voxel));
    let (mut skin, mut skin_kept, mut slab, mut slab_same) = (0, 0, 0, 0);
    for i in 0..all.depth_m.len() {
        let z = all.depth_m[i] as f64;
        if z <= 0.0 {
            continue;
        }
        let d = rig.camera.pixel_ray((i % 160) as f64, (i / 160) as f64).unwrap();
        let p = world_from_cam * Point3::from(d * (z / d.z));
        let nm = all.normal_cam[i];
        let up = (world_from_cam.rotation * Vector3::new(nm[0] as f64, nm[1] as f64, nm[2] as f64)).dot(&n);
        if p.x < 0.0 && up > 0.9 {
            skin += 1;
            skin_kept += usize::from(kept.depth_m[i] > 0.0);
        } else if p.x > 0.0 {
            slab += 1;
            slab_same += usize::from(kept.depth_m[i] == all.depth_m[i]);
        }
    }
    println!("skin top {skin} px, kept {skin_kept}; slab {slab} px, unchanged {slab_same}");
    assert!(skin > 300, "the skin's top should cover pixels without the rule ({skin})");
    assert_eq!(skin_kept, 0, "no pixel of the skin's top should keep a depth");
    assert!(slab > 300, "the slab should cover pixels ({slab})");
    assert_eq!(slab_same, slab, "the slab's pixels should not change");
}
