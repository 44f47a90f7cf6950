//! `umbra synth --groups K` (issue 22): each lights/ photo is the linear sum of K one-light
//! renders (the dark frame kept once), lightcal/ and gt/shadow/ stay per light, and
//! capture.toml names the groups.

use std::path::Path;
use std::process::Command;

use umbra::capture::config::Encoding;
use umbra::capture::image_io::{linear_to_srgb, load_linear};
use umbra::capture::Capture;

fn synth(dir: &Path, groups: usize) {
    let out = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["synth", "sphere", "--size", "64x48", "--lights", "4", "--spp", "1", "--spp-ambient", "1"])
        .args(["--calib-views", "0", "--seed", "3", "--groups", &groups.to_string(), "-q", "-o"])
        .arg(dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn grouped_photos_are_sums_of_the_one_light_renders() {
    let t = tempfile::tempdir().unwrap();
    let (one, two) = (t.path().join("one"), t.path().join("two"));
    synth(&one, 1);
    synth(&two, 2);
    let single = Capture::load(&one).unwrap();
    let grouped = Capture::load(&two).unwrap();
    assert_eq!(grouped.groups, Some(vec![vec![0, 2], vec![1, 3]]));
    assert_eq!(grouped.lights.len(), 2);
    assert_eq!(grouped.light_names, single.light_names);
    assert_eq!(grouped.lightcal.len(), 4);
    assert_eq!(grouped.gt.shadows.len(), 4);
    let lin = |p: &Path| load_linear(p, Encoding::Srgb).unwrap().data;
    let dark = lin(single.dark.as_ref().unwrap());
    for (g, grp) in grouped.groups.as_ref().unwrap().iter().enumerate() {
        let photo = lin(&grouped.lights[g].path);
        let parts: Vec<Vec<f32>> = grp.iter().map(|&j| lin(&single.lights[j].path)).collect();
        let mut worst = 0f32;
        for p in 0..photo.len() {
            let sum = dark[p] + parts.iter().map(|l| l[p] - dark[p]).sum::<f32>();
            let want = 255.0 * linear_to_srgb(sum.clamp(0.0, 1.0));
            worst = worst.max((255.0 * linear_to_srgb(photo[p]) - want).abs());
        }
        // Half a code step of the 8-bit rounding, plus f32 rounding in the sRGB round trip
        // (measured: worst 0.49998 steps over both photos).
        assert!(worst <= 0.51, "photo {g}: {worst} code steps from the sum");
    }
}
