//! `[lights] groups` (issue 22): a grouped capture loads with one name per light, and each bad
//! grouping is refused by `umbra info` with one line naming capture.toml and the problem.

use std::path::Path;
use std::process::Command;

use umbra::capture::image_io::write_png8;
use umbra::capture::Capture;

/// Four lights given in the camera frame, lit two by two in two photos.
fn toml(groups: &str) -> String {
    format!(
        r#"
[board]
inner_corners = [9, 6]
square = 0.02

[camera]
width = 8
height = 6
fx = 10.0
fy = 10.0
cx = 3.5
cy = 2.5

[lights]
method = "given"
positions = [[0.1, 0.2, 0.3], [0.2, 0.1, 0.3], [-0.1, 0.2, 0.3], [0.2, -0.1, 0.3]]
groups = {groups}
"#
    )
}

fn png(path: &Path) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let data: Vec<u8> = (0..48).map(|i| (i * 7 % 256) as u8).collect();
    write_png8(path, 8, 6, 1, &data).unwrap();
}

/// Two photos in lights/, `groups` as given.
fn capture(dir: &Path, groups: &str) {
    std::fs::write(dir.join("capture.toml"), toml(groups)).unwrap();
    png(&dir.join("lights/a.png"));
    png(&dir.join("lights/b.png"));
}

fn info_error(dir: &Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_umbra")).arg("info").arg(dir).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "expected failure; stdout:\n{}", String::from_utf8_lossy(&out.stdout));
    assert_ne!(out.status.code(), Some(101), "exit code 101 is a panic: {stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one error line expected: {stderr}");
    lines[0].to_string()
}

fn assert_has(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "`{p}` not in: {msg}");
    }
}

#[test]
fn a_grouped_capture_loads_with_one_name_per_light() {
    let t = tempfile::tempdir().unwrap();
    capture(t.path(), "[[0, 1], [2, 3]]");
    let cap = Capture::load(t.path()).unwrap();
    assert_eq!(cap.lights.len(), 2);
    assert_eq!(cap.light_count(), 4);
    assert_eq!(cap.light_names, ["light000", "light001", "light002", "light003"]);
    assert_eq!(cap.photo_lights(1), [2, 3]);
    // With lightcal/ the lights take its names.
    for n in ["p0", "p1", "p2", "p3"] {
        png(&t.path().join("lightcal").join(format!("{n}.png")));
    }
    let cap = Capture::load(t.path()).unwrap();
    assert_eq!(cap.light_names, ["p0", "p1", "p2", "p3"]);
}

#[test]
fn a_group_naming_a_light_that_does_not_exist() {
    let t = tempfile::tempdir().unwrap();
    capture(t.path(), "[[0, 1], [2, 4]]");
    assert_has(&info_error(t.path()), &["capture.toml", "groups[1] names light 4", "4 lights"]);
}

#[test]
fn a_light_in_no_group() {
    let t = tempfile::tempdir().unwrap();
    capture(t.path(), "[[0, 1], [2]]");
    assert_has(&info_error(t.path()), &["capture.toml", "light 3 in no group"]);
}

#[test]
fn groups_count_differs_from_the_photos() {
    let t = tempfile::tempdir().unwrap();
    capture(t.path(), "[[0], [1], [2, 3]]");
    assert_has(&info_error(t.path()), &["capture.toml", "3 groups", "lights/ has 2 images"]);
}

#[test]
fn an_empty_group() {
    let t = tempfile::tempdir().unwrap();
    capture(t.path(), "[[0, 1, 2, 3], []]");
    assert_has(&info_error(t.path()), &["capture.toml", "groups[1] is empty"]);
}

#[test]
fn a_light_twice_in_a_group() {
    let t = tempfile::tempdir().unwrap();
    capture(t.path(), "[[0, 1, 1], [2, 3]]");
    assert_has(&info_error(t.path()), &["capture.toml", "groups[0] names light 1 twice"]);
}

#[test]
fn lightcal_must_hold_one_photo_per_light() {
    let t = tempfile::tempdir().unwrap();
    capture(t.path(), "[[0, 1], [2, 3]]");
    let text = toml("[[0, 1], [2, 3]]").replace(
        "method = \"given\"\npositions = [[0.1, 0.2, 0.3], [0.2, 0.1, 0.3], [-0.1, 0.2, 0.3], [0.2, -0.1, 0.3]]",
        "method = \"pins\"",
    );
    std::fs::write(t.path().join("capture.toml"), text).unwrap();
    for n in ["p0", "p1", "p2"] {
        png(&t.path().join("lightcal").join(format!("{n}.png")));
    }
    // Three lights in lightcal/: light 3 does not exist.
    assert_has(&info_error(t.path()), &["capture.toml", "names light 3", "3 lights"]);
}
