//! Mirror spheres in a rendered rig (`umbra synth --spheres 2`): the balls stand on the
//! table beside the board in every `lightcal/` photo, with the pins, and `umbra calibrate`
//! finds the lights from the spheres alone and from the spheres and the pins together.

use std::path::Path;

use nalgebra::Vector3;
use umbra::capture::Capture;
use umbra::rig::Light;
use umbra::synth::scenes::SceneKind;
use umbra::synth::{synthesize, SynthOptions};

/// Each light's error as a share of its true distance from the object's centre.
fn light_errors(dir: &Path, lights: &[Light]) -> Vec<f64> {
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("gt/truth.json")).unwrap()).unwrap();
    let v = |x: &serde_json::Value| {
        Vector3::new(x[0].as_f64().unwrap(), x[1].as_f64().unwrap(), x[2].as_f64().unwrap())
    };
    let r = &truth["R"];
    let rot = nalgebra::Matrix3::from_fn(|i, j| r[i][j].as_f64().unwrap());
    let centre_cam = rot * v(&truth["object_bound"]["center"]) + v(&truth["t"]);
    lights
        .iter()
        .zip(truth["lights_camera"].as_array().unwrap())
        .map(|(l, t)| {
            let Light::Point { position } = l else { panic!("not a point light") };
            (Vector3::from(*position) - v(t)).norm() / (v(t) - centre_cam).norm()
        })
        .collect()
}

fn median_worst(mut e: Vec<f64>) -> (f64, f64) {
    e.sort_by(f64::total_cmp);
    (e[e.len() / 2], e[e.len() - 1])
}

#[test]
fn point_lights_from_two_mirror_balls_in_a_rendered_rig() {
    let dir = tempfile::tempdir().unwrap();
    let opts = SynthOptions {
        scene: SceneKind::Sphere,
        width: 768,
        height: 768,
        lights: 6,
        spp: 4,
        spp_ambient: 4,
        calib_views: 0,
        given_camera: true,
        spheres: 2,
        ..SynthOptions::default()
    };
    synthesize(&opts, dir.path()).unwrap();
    let toml = std::fs::read_to_string(dir.path().join("capture.toml")).unwrap();
    assert!(toml.contains("method = \"spheres\"") && toml.contains("[[lights.spheres]]"), "{toml}");
    assert!(dir.path().join("lightcal/spheres.png").exists());

    // Spheres and pins together (the capture as written).
    let cap = Capture::load(dir.path()).unwrap();
    let both = umbra::pipeline::calibrate(&cap).unwrap();
    assert_eq!(both.sources.lights, "spheres");
    let report = both.spheres.as_ref().expect("the spheres' report");
    assert_eq!(report.outlines.len(), 2);
    assert!(report
        .lights
        .iter()
        .all(|l| l.hits.len() == 2 && l.hits.iter().all(|h| h.predicted_px.is_some())));
    let (m_both, w_both) = median_worst(light_errors(dir.path(), &both.rig.lights));

    // The spheres alone: the same capture without its pins.
    let start = toml.find("[[lights.pins]]").unwrap();
    let end = toml.find("[[lights.spheres]]").unwrap();
    std::fs::write(dir.path().join("capture.toml"), format!("{}{}", &toml[..start], &toml[end..])).unwrap();
    let cap = Capture::load(dir.path()).unwrap();
    let alone = umbra::pipeline::calibrate(&cap).unwrap();
    let (m_alone, w_alone) = median_worst(light_errors(dir.path(), &alone.rig.lights));
    // The pins alone: no spheres, and no ambient photo of them in lightcal/.
    let pins_toml = format!("{}{}", &toml[..end], &toml[toml.find("[object]").unwrap()..])
        .replace("method = \"spheres\"", "method = \"pins\"");
    std::fs::write(dir.path().join("capture.toml"), pins_toml).unwrap();
    std::fs::remove_file(dir.path().join("lightcal/spheres.png")).unwrap();
    let cap_pins = Capture::load(dir.path()).unwrap();
    let pins = umbra::pipeline::calibrate(&cap_pins).unwrap();
    assert_eq!(pins.sources.lights, "pins");
    let (m_pins, w_pins) = median_worst(light_errors(dir.path(), &pins.rig.lights));
    eprintln!(
        "spheres alone: median {:.3} % worst {:.3} %; pins alone (with their shading check): median {:.3} % \
         worst {:.3} %; spheres and pins: median {:.3} % worst {:.3} %",
        100.0 * m_alone,
        100.0 * w_alone,
        100.0 * m_pins,
        100.0 * w_pins,
        100.0 * m_both,
        100.0 * w_both
    );
    // Measured at 768 x 768 (balls of 50 mm, 99-158 px across; highlights 1-8 px): spheres
    // alone median 0.55 %, worst 1.45 %; pins alone median 0.29 %, worst 0.47 %; both median
    // 0.28 %, worst 1.03 %. The bounds are the bars for point lights from two
    // spheres, 1 % and 3 %; with the pins, the result must be no worse than the spheres
    // alone (the pins' sigmas are 2-5 times their errors here, so the weighting leans to the
    // spheres and the pins' better worst case is not reached: docs/calib.md).
    assert!(m_alone < 0.01 && w_alone < 0.03, "spheres alone: median {m_alone} worst {w_alone}");
    assert!(m_both < 0.01 && w_both < 0.03, "with the pins: median {m_both} worst {w_both}");
    assert!(m_both <= m_alone && w_both <= w_alone, "with the pins worse than the spheres alone");
    assert!(m_pins < 0.01, "pins alone: median {m_pins}");

    // The picture of the spheres.
    let out = tempfile::tempdir().unwrap();
    let name = umbra::calib::report::write_spheres_picture(report, &cap, out.path()).unwrap();
    assert_eq!(name, "calib/spheres.png");
    assert!(out.path().join(&name).metadata().unwrap().len() > 1000);
}
