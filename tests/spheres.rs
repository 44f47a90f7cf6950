//! `[lights] method = "spheres"` on rendered mirror balls with exact truth
//! (`umbra::synth::spheres`): directional and point lights, and the bad inputs that must be
//! told (a ball out of the frame, a photo with no highlight, two equally strong highlights).

use std::path::PathBuf;

use nalgebra::Vector3;
use umbra::calib::lights::spheres::{calibrate_spheres, SpheresInput};
use umbra::capture::config::{LightKind, SphereSpec};
use umbra::geom::CameraModel;
use umbra::synth::spheres::{render_balls, Lamp, MirrorBall};

fn camera() -> CameraModel {
    CameraModel::pinhole(800, 600, 1200.0, 1200.0, 399.5, 299.5)
}

/// Two balls of 25 mm radius half a metre away: about 60 px in radius.
fn balls() -> Vec<MirrorBall> {
    vec![
        MirrorBall { centre_cam: Vector3::new(-0.07, 0.02, 0.5), radius_m: 0.025 },
        MirrorBall { centre_cam: Vector3::new(0.07, 0.03, 0.52), radius_m: 0.025 },
    ]
}

fn spec(radius_m: f64) -> SphereSpec {
    SphereSpec { radius_m: Some(radius_m), centre_px: None, radius_px: None, at: None }
}

/// Twelve directions toward lamps on the camera's side, 15 to 60 degrees off the view axis
/// (golden-angle azimuths).
fn directions() -> Vec<Vector3<f64>> {
    (0..12)
        .map(|k| {
            let off = (15.0 + 45.0 * k as f64 / 11.0_f64).to_radians();
            let az = (137.507_764 * k as f64).to_radians();
            Vector3::new(off.sin() * az.cos(), off.sin() * az.sin(), -off.cos())
        })
        .collect()
}

fn photos(cam: &CameraModel, balls: &[MirrorBall], lamps: &[Lamp]) -> Vec<(PathBuf, Vec<f32>)> {
    lamps
        .iter()
        .enumerate()
        .map(|(k, l)| (PathBuf::from(format!("lightcal/{k}.png")), render_balls(cam, balls, Some(l))))
        .collect()
}

#[test]
fn directional_lights_from_two_rendered_balls_within_half_a_degree() {
    let cam = camera();
    let balls = balls();
    let truth = directions();
    // A lamp of 3 degrees angular radius: the highlight is a blob of several pixels.
    let lamps: Vec<Lamp> = truth
        .iter()
        .map(|d| Lamp::Directional { dir_cam: *d, angular_radius_rad: 3f64.to_radians() })
        .collect();
    let photos = photos(&cam, &balls, &lamps);
    let specs = [spec(0.025), spec(0.025)];
    for with_ambient in [true, false] {
        let ambient =
            with_ambient.then(|| (PathBuf::from("lightcal/spheres.png"), render_balls(&cam, &balls, None)));
        let cal = calibrate_spheres(&SpheresInput {
            kind: LightKind::Directional,
            specs: &specs,
            camera: Some(&cam),
            cam_from_board: None,
            photos: &photos,
            ambient,
            size: (800, 600),
        });
        if !with_ambient {
            // The balls mirror a dark room: their outlines are not in the photos.
            assert!(cal.is_err());
            continue;
        }
        let cal = cal.unwrap();
        let mut worst: f64 = 0.0;
        for (l, t) in cal.lights.iter().zip(&truth) {
            let d = Vector3::from(l.direction_cam.unwrap());
            worst = worst.max(d.angle(t).to_degrees());
            assert_eq!(l.hits.len(), 2);
        }
        // Measured worst 0.12 deg over the twelve lights (0.29 deg when the centroid was taken
        // over the blob alone, without its ring of partly lit neighbours); the bar is the
        // issue's 0.5 deg.
        assert!(worst < 0.5, "worst {worst} deg");
        assert!(cal.warnings.is_empty(), "{:?}", cal.warnings);
        eprintln!("directional worst {worst:.3} deg");
    }
}

#[test]
fn point_lights_from_two_rendered_balls() {
    let cam = camera();
    let balls = balls();
    let mid = (balls[0].centre_cam + balls[1].centre_cam) / 2.0;
    let truth: Vec<Vector3<f64>> =
        directions().iter().enumerate().map(|(k, d)| mid + d * (0.3 + 0.3 * k as f64 / 11.0)).collect();
    let lamps: Vec<Lamp> = truth.iter().map(|p| Lamp::Point { pos_cam: *p, lamp_radius_m: 0.015 }).collect();
    let photos = photos(&cam, &balls, &lamps);
    let specs = [spec(0.025), spec(0.025)];
    let cal = calibrate_spheres(&SpheresInput {
        kind: LightKind::Point,
        specs: &specs,
        camera: Some(&cam),
        cam_from_board: None,
        photos: &photos,
        ambient: Some((PathBuf::from("lightcal/spheres.png"), render_balls(&cam, &balls, None))),
        size: (800, 600),
    })
    .unwrap();
    let mut rel: Vec<f64> = cal
        .lights
        .iter()
        .zip(&truth)
        .map(|(l, t)| (Vector3::from(l.position_cam.unwrap()) - t).norm() / (t - mid).norm())
        .collect();
    rel.sort_by(f64::total_cmp);
    let (median, worst) = (rel[rel.len() / 2], rel[rel.len() - 1]);
    eprintln!("point median {:.3} % worst {:.3} %", 100.0 * median, 100.0 * worst);
    // Measured median 0.81 %, worst 2.51 % of the distance (lamps 0.3-0.6 m from the balls,
    // 15 mm lamp radius; the highlight's centroid over the blob and its ring of neighbours).
    // The bars, 1 % and 3 %, leave 0.2 and 0.5 points of margin.
    assert!(median < 0.01 && worst < 0.03, "median {median} worst {worst}");
}

#[test]
fn bad_inputs_are_told() {
    let cam = camera();
    let lamp = Lamp::Directional { dir_cam: directions()[3], angular_radius_rad: 3f64.to_radians() };
    let run = |balls: &[MirrorBall], photo: Vec<f32>| {
        calibrate_spheres(&SpheresInput {
            kind: LightKind::Directional,
            specs: &[spec(0.025)],
            camera: Some(&cam),
            cam_from_board: None,
            photos: &[(PathBuf::from("lightcal/0.png"), photo)],
            ambient: Some((PathBuf::from("lightcal/spheres.png"), render_balls(&cam, balls, None))),
            size: (800, 600),
        })
    };
    // A ball cut by the right edge of the frame.
    let cut = [MirrorBall { centre_cam: Vector3::new(0.17, 0.0, 0.5), radius_m: 0.025 }];
    let e = run(&cut, render_balls(&cam, &cut, Some(&lamp))).unwrap_err().to_string();
    assert!(e.contains("out of the frame") && e.contains("spheres.png"), "{e}");
    // A photo whose lamp is behind the ball: no highlight.
    let one = [balls()[0]];
    let away = Lamp::Directional { dir_cam: Vector3::new(0.0, 0.0, 1.0), angular_radius_rad: 0.01 };
    let e = run(&one, render_balls(&cam, &one, Some(&away))).unwrap_err().to_string();
    assert!(e.contains("lightcal/0.png") && e.contains("no light found"), "{e}");
    // Two lamps of the same size: two equally strong highlights, a warning naming both.
    let other = Lamp::Directional { dir_cam: directions()[8], angular_radius_rad: 3f64.to_radians() };
    let a = render_balls(&cam, &one, Some(&lamp));
    let b = render_balls(&cam, &one, Some(&other));
    let both: Vec<f32> = a.iter().zip(&b).map(|(x, y)| x.max(*y)).collect();
    let cal = run(&one, both).unwrap();
    assert!(cal.warnings.iter().any(|w| w.contains("two equally strong highlights")), "{:?}", cal.warnings);
}

#[test]
fn sphere_tables_are_checked_with_the_file_and_the_reason() {
    use umbra::capture::config::CaptureConfig;
    let path = std::path::Path::new("cap/capture.toml");
    let parse = |t: &str| CaptureConfig::parse(t, path).map_err(|e| e.to_string());
    let head = "[lights]\nkind = \"directional\"\nmethod = \"spheres\"\n[ground]\nkind = \"none\"\n";
    // Board-less directional spheres need no camera.
    let ok = parse(&format!("{head}[[lights.spheres]]\n")).unwrap();
    assert_eq!(ok.lights.spheres.len(), 1);
    let e = parse(head).unwrap_err();
    assert!(e.contains("capture.toml") && e.contains("at least one [[lights.spheres]]"), "{e}");
    let e = parse(&format!("{head}[[lights.spheres]]\ncentre_px = [10.0, 20.0]\n")).unwrap_err();
    assert!(e.contains("centre_px and radius_px must be given together"), "{e}");
    let e = parse(&format!("{head}[[lights.spheres]]\nradius_m = -1.0\n")).unwrap_err();
    assert!(e.contains("must be positive"), "{e}");
    let e = parse(&format!("{head}[[lights.spheres]]\nradius_m = 0.02\nat = [0.1, 0.1]\n")).unwrap_err();
    assert!(e.contains("`at` is a board point"), "{e}");
    let point = "[lights]\nkind = \"point\"\nmethod = \"spheres\"\n[ground]\nkind = \"none\"\n[[lights.spheres]]\nradius_m = 0.02\n";
    let e = parse(point).unwrap_err();
    assert!(e.contains("[board] is missing"), "{e}");
    let cam = "[camera]\nwidth = 8\nheight = 8\nfx = 8.0\nfy = 8.0\ncx = 3.5\ncy = 3.5\n";
    let e = parse(&format!("{cam}{point}")).unwrap_err();
    assert!(e.contains("two or more [[lights.spheres]]"), "{e}");
    let e =
        parse("[lights]\nmethod = \"given\"\ndirections = []\nkind = \"directional\"\n[[lights.spheres]]\n")
            .unwrap_err();
    assert!(e.contains("spheres need method = \"spheres\"") || e.contains("[board]"), "{e}");
}
