//! Helpers shared by the integration tests (each test crate uses a subset, hence the allow).
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// A folder under `fixtures/`.
pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(name)
}

/// The `.jpg` and `.png` photos of the folder `dir` (relative to the crate root), by name,
/// decoded as sRGB to grey.
pub fn grey_photos(dir: &str) -> Vec<(String, umbra::capture::image_io::ImageF32)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    let mut files: Vec<_> = std::fs::read_dir(&root)
        .expect("fixture folder")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg" || e == "png"))
        .collect();
    files.sort();
    files
        .iter()
        .map(|f| {
            let name = f.file_name().unwrap().to_string_lossy().into_owned();
            let img = umbra::capture::image_io::load_linear(f, umbra::capture::config::Encoding::Srgb);
            (name, img.unwrap().to_grey())
        })
        .collect()
}

/// Copies `src` into `dst`, recursively, creating `dst`.
pub fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        let to = dst.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &to);
        } else {
            std::fs::copy(e.path(), &to).unwrap();
        }
    }
}

/// fixtures/rig-chair-lights (an independent Mitsuba render: pins on the board, no object) as
/// a capture in `root`: `capture.toml`, `lightcal/` also standing in for `lights/`, `gt/`,
/// and `ground.png` when `with_ground`.
pub fn rig_chair_pins(root: &Path, with_ground: bool) {
    let src = fixture("rig-chair-lights");
    std::fs::create_dir_all(root).unwrap();
    std::fs::copy(src.join("capture.toml"), root.join("capture.toml")).unwrap();
    if with_ground {
        std::fs::copy(src.join("ground.png"), root.join("ground.png")).unwrap();
    }
    copy_dir(&src.join("lightcal"), &root.join("lightcal"));
    copy_dir(&src.join("lightcal"), &root.join("lights"));
    copy_dir(&src.join("gt"), &root.join("gt"));
}

/// The whole of rig-chair as a capture in `root`: fixtures/rig-chair-lights with the chair's
/// `lights/`, `dark.png`, `scene.png` and `gt/shadow/` from fixtures/masks/rig-chair.
pub fn rig_chair_with_object(root: &Path) {
    copy_dir(&fixture("rig-chair-lights"), root);
    copy_dir(&fixture("masks/rig-chair"), root);
    std::fs::remove_file(root.join("SOURCE.md")).unwrap();
}
