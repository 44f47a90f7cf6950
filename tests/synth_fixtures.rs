//! The committed fixtures are reproducible: regenerating each with the command recorded in
//! `fixtures/README.md` gives byte-identical files, and `umbra info` finds no problem in them.

use std::path::{Path, PathBuf};
use std::process::Command;

/// (folder, arguments after `umbra synth`, before `-o`), as in `fixtures/README.md`.
const FIXTURES: [(&str, &str); 2] = [
    ("chair", "chair --size 256x192 --lights 16 --seed 1"),
    ("knot", "knot --size 200x150 --lights 8 --seed 2"),
];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn list(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().to_string_lossy().into_owned());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn fixtures_regenerate_byte_identical() {
    let readme = std::fs::read_to_string(root().join("fixtures/README.md")).unwrap();
    for (name, args) in FIXTURES {
        let (scene, rest) = args.split_once(' ').unwrap();
        let recorded = format!("umbra synth {scene} -o fixtures/{name} {rest}");
        assert!(readme.contains(&recorded), "fixtures/README.md should record `{recorded}`");
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join(name);
        let out_s = out.to_string_lossy().into_owned();
        let mut argv = vec!["synth", scene, "-o", &out_s];
        argv.extend(rest.split_whitespace());
        let st = Command::new(env!("CARGO_BIN_EXE_umbra")).args(&argv).output().unwrap();
        assert!(st.status.success(), "umbra {argv:?}: {}", String::from_utf8_lossy(&st.stderr));
        let fixture = root().join("fixtures").join(name);
        let (want, got) = (list(&fixture), list(&out));
        assert_eq!(want, got, "{name}: file lists differ");
        for f in &want {
            let same = std::fs::read(fixture.join(f)).unwrap() == std::fs::read(out.join(f)).unwrap();
            assert!(same, "fixtures/{name}/{f} differs from a fresh render");
        }
    }
}

#[test]
fn info_finds_no_problem_in_the_fixtures() {
    for (name, _) in FIXTURES {
        let dir = root().join("fixtures").join(name);
        let out = Command::new(env!("CARGO_BIN_EXE_umbra")).arg("info").arg(&dir).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "umbra info fixtures/{name}: {text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(text.contains("problems  none"), "{text}");
        assert!(text.contains("to be calibrated from pins: 3 pins"), "{text}");
        assert!(text.contains("12 calibration photos"), "{text}");
    }
}

#[test]
fn synth_refuses_a_non_empty_folder_without_force() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("keep.txt"), "x").unwrap();
    let run = |force: bool| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_umbra"));
        c.args(["synth", "sphere", "-o"]).arg(tmp.path());
        c.args([
            "--size",
            "32x24",
            "--lights",
            "1",
            "--calib-views",
            "0",
            "--spp",
            "1",
            "--spp-ambient",
            "1",
        ]);
        if force {
            c.arg("--force");
        }
        c.output().unwrap()
    };
    let refused = run(false);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("not empty"));
    assert!(!tmp.path().join("capture.toml").exists());
    assert!(run(true).status.success());
    assert!(tmp.path().join("capture.toml").exists() && tmp.path().join("keep.txt").exists());
}
