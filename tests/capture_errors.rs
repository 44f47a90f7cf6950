//! Bad capture folders: `umbra info` must fail with a non-zero exit, no panic, and one line of
//! error that names the file and the problem (issue 2, item 3).

use std::path::Path;
use std::process::Command;

use umbra::capture::image_io::write_png8;

const GOOD_TOML: &str = r#"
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
positions = [[0.1, 0.2, 0.3], [0.2, 0.1, 0.3]]
"#;

fn png(path: &Path, w: u32, h: u32) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let data: Vec<u8> = (0..w * h).map(|i| (i * 7 % 256) as u8).collect();
    write_png8(path, w, h, 1, &data).unwrap();
}

/// A valid two-light capture of 8 x 6 images.
fn good(dir: &Path) {
    std::fs::write(dir.join("capture.toml"), GOOD_TOML).unwrap();
    png(&dir.join("lights/1.png"), 8, 6);
    png(&dir.join("lights/2.png"), 8, 6);
}

/// Runs `umbra info` and returns the error line, after checking the exit, the absence of a
/// panic, and that stderr is a single line.
fn info_error(dir: &Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_umbra")).arg("info").arg(dir).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "expected failure; stdout:\n{}", String::from_utf8_lossy(&out.stdout));
    assert_ne!(out.status.code(), Some(101), "exit code 101 is a panic: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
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
fn the_good_capture_passes() {
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    let out = Command::new(env!("CARGO_BIN_EXE_umbra")).arg("info").arg(t.path()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stdout));
}

#[test]
fn missing_capture_toml() {
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    std::fs::remove_file(t.path().join("capture.toml")).unwrap();
    assert_has(&info_error(t.path()), &["capture.toml", "not found"]);
}

#[test]
fn toml_syntax_error_has_line_and_column() {
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    // Line 3 is `inner_corners = [9, 6` with the bracket never closed.
    let text = GOOD_TOML.replace("inner_corners = [9, 6]", "inner_corners = [9, 6");
    std::fs::write(t.path().join("capture.toml"), text).unwrap();
    let msg = info_error(t.path());
    assert_has(&msg, &["capture.toml:"]);
    let loc = msg.split("capture.toml:").nth(1).unwrap();
    let mut it = loc.split(':');
    let line: usize = it.next().unwrap().parse().unwrap();
    let col: usize = it.next().unwrap().parse().unwrap();
    assert!((3..=4).contains(&line) && col >= 1, "{msg}");
}

#[test]
fn unknown_key_is_named() {
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    let text = GOOD_TOML.replace("square = 0.02", "square = 0.02\nsqaure_size = 0.02");
    std::fs::write(t.path().join("capture.toml"), text).unwrap();
    assert_has(&info_error(t.path()), &["capture.toml:5:", "sqaure_size"]);
}

#[test]
fn lights_folder_empty() {
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    std::fs::remove_dir_all(t.path().join("lights")).unwrap();
    std::fs::create_dir(t.path().join("lights")).unwrap();
    std::fs::write(t.path().join("lights/notes.txt"), "not an image").unwrap();
    assert_has(&info_error(t.path()), &["lights", "no images"]);
}

#[test]
fn lights_folder_absent() {
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    std::fs::remove_dir_all(t.path().join("lights")).unwrap();
    assert_has(&info_error(t.path()), &["lights", "not found"]);
}

#[test]
fn images_of_different_sizes_name_both() {
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    png(&t.path().join("lights/2.png"), 9, 6);
    assert_has(&info_error(t.path()), &["1.png", "8x6", "2.png", "9x6"]);
}

#[test]
fn truncated_image_is_named() {
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    let p = t.path().join("lights/2.png");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    assert_has(&info_error(t.path()), &["2.png"]);
}

#[test]
fn corrupt_image_is_named() {
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    std::fs::write(t.path().join("lights/2.png"), b"this is not a png at all").unwrap();
    assert_has(&info_error(t.path()), &["2.png", "cannot read image"]);
}

#[test]
fn corrupt_pixel_data_is_named() {
    // A valid header (so sizes check out) with damaged compressed data: found when decoding.
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    let p = t.path().join("lights/2.png");
    let mut bytes = std::fs::read(&p).unwrap();
    let idat = bytes.windows(4).position(|w| w == b"IDAT").unwrap();
    for b in &mut bytes[idat + 4..idat + 12] {
        *b ^= 0xA5;
    }
    std::fs::write(&p, &bytes).unwrap();
    assert_has(&info_error(t.path()), &["2.png"]);
}

#[test]
fn lightcal_names_must_match_lights() {
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    png(&t.path().join("lightcal/1.png"), 8, 6);
    png(&t.path().join("lightcal/3.png"), 8, 6);
    assert_has(&info_error(t.path()), &["lightcal", "missing 2", "3"]);
}

#[test]
fn positions_count_must_match_lights() {
    let t = tempfile::tempdir().unwrap();
    good(t.path());
    png(&t.path().join("lights/3.png"), 8, 6);
    assert_has(&info_error(t.path()), &["capture.toml", "positions has 2 entries", "3 images"]);
}

#[test]
fn board_with_both_counts_even_or_both_odd() {
    for (corners, parity) in [("[8, 6]", "even"), ("[9, 7]", "odd")] {
        let t = tempfile::tempdir().unwrap();
        good(t.path());
        let text = GOOD_TOML.replace("[9, 6]", corners);
        std::fs::write(t.path().join("capture.toml"), text).unwrap();
        assert_has(&info_error(t.path()), &["capture.toml", "inner_corners", parity, "ambiguous"]);
    }
}
