//! `umbra run` end to end on fixtures/chair (draft preset): outputs, cache, partial reruns,
//! a failing stage, and an interrupted run.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;

mod common;
use common::{copy_dir, fixture};
use umbra::pipeline::{run, Quality, RunOptions, RunSummary, Settings, Silent, Stage, Status};

fn chair_copy(tmp: &Path) -> PathBuf {
    let cap = tmp.join("chair");
    copy_dir(&fixture("chair"), &cap);
    cap
}

fn status(s: &RunSummary, st: Stage) -> Status {
    s.stages.iter().find(|x| x.stage == st).unwrap().status
}

fn draft(resolution: Option<usize>) -> RunOptions<'static> {
    static NEVER: AtomicBool = AtomicBool::new(false);
    RunOptions {
        settings: Settings {
            quality: Quality::Draft,
            seed: None,
            export_resolution: resolution,
            ..Settings::default()
        },
        force: None,
        cancel: &NEVER,
    }
}

fn no_tmp_files(dir: &Path) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(!name.ends_with(".tmp"), "left a temporary file {}", p.display());
        if p.is_dir() {
            no_tmp_files(&p);
        }
    }
}

#[test]
fn run_cache_rerun_and_failure() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = chair_copy(tmp.path());
    let out = tmp.path().join("out");

    // 1. Everything runs.
    let s1 = run(&cap, &out, &draft(None), &mut Silent).unwrap();
    for st in Stage::ALL {
        assert_eq!(status(&s1, st), Status::Ran, "{st}");
    }
    for f in [
        "calibration.json",
        "rig.json",
        "masks/000.png",
        "sdf.bin",
        "mesh.obj",
        "mesh.ply",
        "mesh.glb",
        "depth.exr",
        "normal.exr",
        "metrics.json",
        "report.html",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    no_tmp_files(&out);
    // The rig calibration (board pose, pin lights) succeeds on chair: no ground-truth stand-in.
    assert!(!s1.warnings.iter().any(|w| w.contains("ground truth")), "{:?}", s1.warnings);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("data:image/png;base64,") && html.contains("<svg"));
    assert!(!html.contains("src=\"http"), "report must not load from the network");
    // Draft on chair measured: depth L1 6.4 mm, normal MAE 31.8 deg, Chamfer 9.2 mm (README);
    // the bars leave room for thread-count noise only in the last digits, the rest is margin.
    let m = s1.metrics.as_ref().unwrap();
    let l1 = m.pointer("/depth/l1/l1_m").unwrap().as_f64().unwrap();
    let mae = m.pointer("/normal/mae_deg").unwrap().as_f64().unwrap();
    assert!(l1 < 0.010, "depth L1 {l1} m");
    assert!(mae < 40.0, "normal MAE {mae} deg");

    // 2. Nothing changed: every stage cached, well under a second.
    let t = std::time::Instant::now();
    let s2 = run(&cap, &out, &draft(None), &mut Silent).unwrap();
    let secs = t.elapsed().as_secs_f64();
    for st in Stage::ALL {
        assert_eq!(status(&s2, st), Status::Cached, "{st}");
    }
    assert!(secs < 1.0, "cached run took {secs} s");

    // 3. An export setting: only export and what reads it rerun.
    let s3 = run(&cap, &out, &draft(Some(48)), &mut Silent).unwrap();
    for (st, want) in [
        (Stage::Calibration, Status::Cached),
        (Stage::Masks, Status::Cached),
        (Stage::Reconstruction, Status::Cached),
        (Stage::Export, Status::Ran),
        (Stage::Evaluation, Status::Ran),
        (Stage::Report, Status::Ran),
    ] {
        assert_eq!(status(&s3, st), want, "{st}");
    }

    // 4. --force export reruns export and what reads it, not the reconstruction.
    let mut f = draft(Some(48));
    f.force = Some(Stage::Export);
    let s4 = run(&cap, &out, &f, &mut Silent).unwrap();
    assert_eq!(status(&s4, Stage::Reconstruction), Status::Cached);
    assert_eq!(status(&s4, Stage::Export), Status::Ran);
    assert_eq!(status(&s4, Stage::Report), Status::Ran);

    // 5. A corrupt light photo (header intact, data cut): the masks stage fails naming the
    // stage and the file; earlier outputs are untouched.
    let sdf_before = std::fs::read(out.join("sdf.bin")).unwrap();
    let mesh_before = std::fs::read(out.join("mesh.obj")).unwrap();
    let bad = cap.join("lights/005.png");
    let bytes = std::fs::read(&bad).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() / 3]).unwrap();
    let e = run(&cap, &out, &draft(Some(48)), &mut Silent).unwrap_err().to_string();
    assert!(e.contains("stage masks") && e.contains("005.png"), "{e}");
    assert_eq!(std::fs::read(out.join("sdf.bin")).unwrap(), sdf_before);
    assert_eq!(std::fs::read(out.join("mesh.obj")).unwrap(), mesh_before);
    assert!(out.join("calibration.json").is_file() && out.join("report.html").is_file());
    no_tmp_files(&out);
}

#[test]
fn interrupted_run_resumes_with_the_unfinished_stages() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let cap = fixture("chair");
    let mut child = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["run", cap.to_str().unwrap(), "-o", out.to_str().unwrap(), "--quality", "draft", "-q"])
        .spawn()
        .unwrap();
    // Wait until the reconstruction has started (the masks record is written), then Ctrl-C.
    let t0 = std::time::Instant::now();
    while !out.join(".cache/masks.json").is_file() {
        assert!(t0.elapsed().as_secs() < 60, "masks stage never finished");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let pid = child.id().to_string();
    assert!(Command::new("kill").args(["-INT", &pid]).status().unwrap().success());
    let st = child.wait().unwrap();
    assert!(!st.success(), "an interrupted run must fail");
    assert!(!out.join("sdf.bin").exists() && !out.join(".cache/reconstruction.json").exists());
    no_tmp_files(&out);
    let s = run(&cap, &out, &draft(None), &mut Silent).unwrap();
    assert_eq!(status(&s, Stage::Calibration), Status::Cached);
    assert_eq!(status(&s, Stage::Masks), Status::Cached);
    assert_eq!(status(&s, Stage::Reconstruction), Status::Ran);
    assert_eq!(status(&s, Stage::Report), Status::Ran);
    no_tmp_files(&out);
    // The resumed run ends where an uninterrupted one does: the checkpoint carries the grid,
    // Adam's moments and the sampler's state. Measured: agreement to 1e-8 relative when
    // both runs have the machine alone, but once (full suite in parallel) beyond 1e-6, so
    // the bar is 1 % ("within noise"), far below any real difference between presets.
    let whole = run(&cap, &tmp.path().join("whole"), &draft(None), &mut Silent).unwrap();
    let (a, b) = (s.metrics.as_ref().unwrap(), whole.metrics.as_ref().unwrap());
    for key in ["/depth/l1/l1_m", "/normal/mae_deg", "/mesh/chamfer_m"] {
        let (x, y) = (a.pointer(key).unwrap().as_f64().unwrap(), b.pointer(key).unwrap().as_f64().unwrap());
        eprintln!("{key}: resumed {x}, uninterrupted {y}");
        assert!((x - y).abs() <= 1e-2 * y.abs().max(1e-9), "{key}: resumed {x}, uninterrupted {y}");
    }
}
