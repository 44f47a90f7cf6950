//! The stage commands on a capture without `gt/` (every real capture): `umbra calibrate`,
//! `umbra masks` and `umbra recon`, one after another on the same OUT or each alone on a
//! fresh one, read the earlier stages' outputs from OUT or compute them there, and write the
//! cache records `umbra run` writes for what they made as it makes it; `umbra export`, like
//! them, refuses an OUT that another process is writing.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use umbra::capture::config::Encoding;
use umbra::capture::image_io;

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/chair");

/// Mean over the lights of the fraction of pixels where the written mask (binarised at 0.5)
/// agrees with the fixture's `gt/shadow/` (binarised the same way), every pixel counted, edges
/// too. Measured on the copy without `gt/`: mean 0.9957, worst light 0.9892, the same for
/// `umbra masks` after `umbra calibrate` and for `umbra masks` alone; the bars leave about half
/// a point (mean) and one point (worst light) of margin.
const MIN_MEAN_AGREEMENT: f64 = 0.99;
const MIN_WORST_AGREEMENT: f64 = 0.98;

/// fixtures/chair copied into `dir` without its `gt/`.
fn capture_without_truth(dir: &Path) -> PathBuf {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            let (src, dst) = (e.path(), to.join(e.file_name()));
            if e.file_type().unwrap().is_dir() {
                copy(&src, &dst);
            } else {
                std::fs::copy(&src, &dst).unwrap();
            }
        }
    }
    let cap = dir.join("cap");
    std::fs::create_dir_all(&cap).unwrap();
    for e in std::fs::read_dir(FIXTURE).unwrap() {
        let e = e.unwrap();
        if e.file_name() == "gt" {
            continue;
        }
        if e.file_type().unwrap().is_dir() {
            copy(&e.path(), &cap.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), cap.join(e.file_name())).unwrap();
        }
    }
    assert!(!cap.join("gt").exists());
    cap
}

/// Runs `umbra ARGS`, asserts it exits 0, and returns its output.
fn umbra(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let o = Command::new(env!("CARGO_BIN_EXE_umbra")).args(args.iter().map(|a| a.as_ref())).output().unwrap();
    assert!(
        o.status.success(),
        "umbra {:?}: {}\n{}",
        args.iter().map(|a| a.as_ref().to_string_lossy().into_owned()).collect::<Vec<_>>(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn binary(p: &Path) -> Vec<bool> {
    image_io::load_linear(p, Encoding::Linear).unwrap().to_grey().data.iter().map(|&v| v >= 0.5).collect()
}

/// (mean, worst) agreement of `out/masks/<name>.png` with the fixture's `gt/shadow/<name>.png`.
fn agreement(out: &Path) -> (f64, f64) {
    let truth = Path::new(FIXTURE).join("gt/shadow");
    let mut names: Vec<String> = std::fs::read_dir(&truth)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 16);
    let per_light: Vec<f64> = names
        .iter()
        .map(|n| {
            let (m, t) = (binary(&out.join("masks").join(n)), binary(&truth.join(n)));
            assert_eq!(m.len(), t.len(), "{n}");
            m.iter().zip(&t).filter(|(a, b)| a == b).count() as f64 / m.len() as f64
        })
        .collect();
    let mean = per_light.iter().sum::<f64>() / per_light.len() as f64;
    (mean, per_light.iter().copied().fold(1.0, f64::min))
}

#[test]
fn calibrate_masks_recon_on_one_out() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = capture_without_truth(tmp.path());
    let out = tmp.path().join("out");

    umbra(&[&"calibrate", &cap, &"-o", &out]);
    assert!(out.join("calibration.json").is_file() && out.join("rig.json").is_file());

    let o = umbra(&[&"masks", &cap, &"-o", &out]);
    assert!(stderr(&o).contains("calibration: from"), "masks did not read OUT's calibration: {}", stderr(&o));
    for f in ["masks.json", "masks/000.png", "masks/015.png", "silhouette.png", "masks_overlay.png"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let (mean, worst) = agreement(&out);
    println!("masks after calibrate: mean agreement {mean:.4}, worst light {worst:.4}");
    assert!(mean >= MIN_MEAN_AGREEMENT, "mean agreement {mean:.4} (worst {worst:.4})");
    assert!(worst >= MIN_WORST_AGREEMENT, "worst light agreement {worst:.4} (mean {mean:.4})");

    // Not `-q`: it silences everything but errors, and the stage lines are what is checked.
    let o = umbra(&[&"recon", &cap, &"-o", &out, &"--levels", &"24,32", &"--steps", &"10,10"]);
    let e = stderr(&o);
    assert!(e.contains("calibration: from") && e.contains("masks: from"), "recon recomputed a stage: {e}");
    for f in ["sdf.bin", "sdf_carved.bin", "recon_log.csv", "recon.json", "depth.exr"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert!(!out.join("checkpoint.bin").exists());
    let log = std::fs::read_to_string(out.join("recon_log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 20, "{log}");
}

#[test]
fn masks_alone_calibrates_first() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = capture_without_truth(tmp.path());
    let out = tmp.path().join("out");
    let o = umbra(&[&"masks", &cap, &"-o", &out]);
    assert!(stderr(&o).contains("running the calibration stage"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("no-geometry"), "{}", stderr(&o));
    for f in ["calibration.json", "rig.json", "masks.json", "masks/000.png"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let (mean, worst) = agreement(&out);
    println!("masks alone: mean agreement {mean:.4}, worst light {worst:.4}");
    assert!(mean >= MIN_MEAN_AGREEMENT, "mean agreement {mean:.4} (worst {worst:.4})");
    assert!(worst >= MIN_WORST_AGREEMENT, "worst light agreement {worst:.4} (mean {mean:.4})");
}

#[test]
fn recon_alone_runs_the_earlier_stages() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = capture_without_truth(tmp.path());
    let out = tmp.path().join("out");
    let o = umbra(&[&"recon", &cap, &"-o", &out, &"--levels", &"24,32", &"--steps", &"10,10"]);
    let e = stderr(&o);
    assert!(e.contains("running the calibration stage") && e.contains("running the mask stage"), "{e}");
    for f in ["calibration.json", "rig.json", "masks.json", "masks/000.png", "sdf.bin"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // --resume needs a checkpoint; the error names it.
    let o = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .arg("recon")
        .arg(&cap)
        .arg("-o")
        .arg(&out)
        .args(["--levels", "24,32", "--steps", "10,10", "--resume", "-q"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("checkpoint.bin"), "{}", stderr(&o));
}

/// Outputs of other inputs in OUT are not reused: after a photo of `lights/` changes, `umbra
/// recon` on the same OUT makes the masks again; after one pixel of `ground.png` changes, the
/// calibration and the masks.
#[test]
fn recon_redoes_what_a_changed_capture_made_stale() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = capture_without_truth(tmp.path());
    let out = tmp.path().join("out");
    let draft = ["--levels", "16", "--steps", "2"];
    let recon = || stderr(&umbra(&[&"recon", &cap, &"-o", &out, &draft[0], &draft[1], &draft[2], &draft[3]]));
    let e = recon();
    assert!(e.contains("running the calibration stage") && e.contains("running the mask stage"), "{e}");
    let e = recon();
    assert!(e.contains("calibration: from") && e.contains("masks: from"), "{e}");
    std::fs::copy(cap.join("lights/001.png"), cap.join("lights/000.png")).unwrap();
    let e = recon();
    assert!(e.contains("masks.json was made from other inputs"), "{e}");
    // One pixel of the ground photo in a corner, away from the board and the pins.
    let mut ground = image::open(cap.join("ground.png")).unwrap().to_rgb8();
    let p = ground.get_pixel_mut(0, 0);
    p.0[0] = p.0[0].wrapping_add(7);
    ground.save(cap.join("ground.png")).unwrap();
    let e = recon();
    assert!(e.contains("calibration.json was made from other inputs"), "{e}");
    assert!(e.contains("masks.json was made from other inputs"), "{e}");
}

#[test]
fn recon_with_truth_rig_and_masks() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let args: [&dyn AsRef<std::ffi::OsStr>; 12] = [
        &"recon",
        &FIXTURE,
        &"-o",
        &out,
        &"--truth-rig",
        &"--gt-masks",
        &"--levels",
        &"24,32",
        &"--steps",
        &"10,10",
        &"--cues",
        &"shadows",
    ];
    umbra(&args);
    // Nothing calibrated or thresholded: the rig is the truth's, written for `umbra export`.
    assert!(out.join("sdf.bin").is_file() && out.join("rig.json").is_file());
    assert!(!out.join("calibration.json").exists() && !out.join("masks.json").exists());
}

#[test]
fn masks_without_a_board_say_they_split_by_intensity() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = tmp.path().join("cactus");
    umbra::eval::deepshadow::import(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/deepshadow/cactus"),
        &cap,
    )
    .unwrap();
    std::fs::remove_dir_all(cap.join("masks")).unwrap();
    let out = tmp.path().join("out");
    let o = umbra(&[&"masks", &cap, &"-o", &out]);
    assert!(stderr(&o).contains("no-geometry split"), "{}", stderr(&o));
    assert!(!out.join("calibration.json").exists());
    assert!(out.join("masks.json").is_file());
}

#[test]
fn masks_never_split_a_checkerboard_without_geometry() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = capture_without_truth(tmp.path());
    let out = tmp.path().join("out");
    umbra(&[&"calibrate", &cap, &"-o", &out]);
    // The calibrated rig with its ground plane taken away.
    let mut rig: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("rig.json")).unwrap()).unwrap();
    rig["ground"] = serde_json::json!("None");
    let flat = tmp.path().join("no_ground_rig.json");
    std::fs::write(&flat, rig.to_string()).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .arg("masks")
        .arg(&cap)
        .arg("-o")
        .arg(&out)
        .arg("--rig")
        .arg(&flat)
        .output()
        .unwrap();
    assert!(!o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("no ground plane") && stderr(&o).contains("capture.toml"), "{}", stderr(&o));
    assert!(!out.join("masks.json").exists());
}

#[test]
fn testing_options_say_so() {
    let help = |cmd: &str| {
        let o = Command::new(env!("CARGO_BIN_EXE_umbra")).args([cmd, "--help"]).output().unwrap();
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    // The flag's line and the description lines under it (up to the next option).
    let flag_help = |text: &str, flag: &str| -> String {
        let mut lines = text.lines().skip_while(|l| !l.contains(flag));
        let mut s = lines.next().unwrap_or_else(|| panic!("{flag} not in help:\n{text}")).to_string();
        s.extend(lines.take_while(|l| !l.trim_start().starts_with('-')));
        s
    };
    let recon = help("recon");
    for flag in ["--gt-masks", "--truth-rig"] {
        assert!(flag_help(&recon, flag).contains("for testing"), "{flag}: {recon}");
    }
    assert!(flag_help(&help("masks"), "--truth-rig").contains("for testing"));
}

#[test]
fn chain_equals_run_at_draft_settings() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = capture_without_truth(tmp.path());
    let (chain, run) = (tmp.path().join("chain"), tmp.path().join("run"));
    umbra(&[&"calibrate", &cap, &"-o", &chain]);
    umbra(&[&"masks", &cap, &"-o", &chain]);
    // The draft preset's reconstruction settings (pipeline::Quality::Draft with a ground plane).
    let args: [&dyn AsRef<std::ffi::OsStr>; 11] = [
        &"recon",
        &cap,
        &"-o",
        &chain,
        &"--levels",
        &"32,64",
        &"--steps",
        &"30,30",
        &"--set",
        &"batch=8192",
        &"-q",
    ];
    umbra(&args);
    umbra(&[&"export", &chain]);
    umbra(&[&"run", &cap, &"-o", &run, &"--quality", &"draft", &"-q"]);
    for f in [
        "rig.json",
        "masks/000.png",
        "masks/012.png",
        "masks/012_confidence.png",
        "sdf.bin",
        "sdf_carved.bin",
        "mesh.obj",
    ] {
        let (a, b) = (std::fs::read(chain.join(f)).unwrap(), std::fs::read(run.join(f)).unwrap());
        assert!(a == b, "{f} differs between the stage commands and umbra run");
    }
    // `umbra calibrate` writes the calibration stage's calibration.json (the same apart from
    // the intrinsics' timings).
    let without_timings = |out: &Path| {
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("calibration.json")).unwrap()).unwrap();
        for k in ["detect_s", "solve_s"] {
            v["intrinsics"].as_object_mut().unwrap().remove(k);
        }
        v
    };
    assert_eq!(without_timings(&chain), without_timings(&run));
    // The masks and the SDF of the stage commands have the records of the run's.
    for stage in ["calibration", "masks", "reconstruction"] {
        assert_eq!(record(&chain, stage)["hash"], record(&run, stage)["hash"], "{stage}");
    }
    // `umbra export` removed the export stage's record (its options need not be the run's).
    assert!(!chain.join(".cache/export.json").exists());
    // So `umbra run` on the chain's OUT keeps the calibration, the masks and the SDF, and
    // exports again.
    let o = umbra(&[&"run", &cap, &"-o", &chain, &"--quality", &"draft"]);
    let e = stderr(&o);
    for stage in ["calibration", "masks", "reconstruction"] {
        assert!(e.contains(&format!("{stage} cached")), "{stage} not cached: {e}");
    }
    assert!(e.contains("export ran"), "{e}");
    assert!(std::fs::read(chain.join("sdf.bin")).unwrap() == std::fs::read(run.join("sdf.bin")).unwrap());

    // `umbra masks` alone on a fresh OUT calibrates first, and records both as the run does.
    let alone = tmp.path().join("alone");
    umbra(&[&"masks", &cap, &"-o", &alone]);
    for stage in ["calibration", "masks"] {
        assert_eq!(record(&alone, stage)["hash"], record(&run, stage)["hash"], "{stage}");
    }
    // Masks made with options the run does not use replace the run's and remove its record,
    // as does an SDF made with other settings: the next `umbra run` remakes them.
    let o = umbra(&[&"masks", &cap, &"-o", &chain, &"--speck-px", &"3"]);
    assert!(stderr(&o).contains("no cache record written"), "{}", stderr(&o));
    assert!(!chain.join(".cache/masks.json").exists());
    let o = umbra(&[&"recon", &cap, &"-o", &alone, &"--levels", &"24,32", &"--steps", &"10,10"]);
    assert!(stderr(&o).contains("no cache record written"), "{}", stderr(&o));
    assert!(!alone.join(".cache/reconstruction.json").exists());
}

/// `OUT/.cache/<stage>.json`.
fn record(out: &Path, stage: &str) -> serde_json::Value {
    let p = out.join(".cache").join(format!("{stage}.json"));
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap()
}

#[test]
fn export_refuses_an_out_another_process_writes() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    // This test's process is alive: the lock is held.
    let lock = out.join(".lock");
    let pid = std::process::id();
    std::fs::write(&lock, format!("{pid}\n")).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_umbra")).arg("export").arg(&out).output().unwrap();
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains(&*lock.to_string_lossy()) && err.contains(&format!("held by process {pid}")),
        "{err}"
    );
    assert!(lock.is_file(), "the refused export removed the other process's lock");
    assert!(!out.join("mesh.obj").exists());
}

#[test]
fn rig_json_reads_back_bit_for_bit() {
    let cap = umbra::capture::Capture::load(Path::new(FIXTURE)).unwrap();
    let c = umbra::pipeline::calibrate(&cap).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    umbra::pipeline::write_calibration(&c, tmp.path()).unwrap();
    let back = umbra::pipeline::read_calibration(tmp.path()).unwrap();
    assert!(back.rig == c.rig, "{:?}\n{:?}", back.rig, c.rig);
    // An edited R wins over the quaternion it no longer matches.
    let p = tmp.path().join("rig.json");
    let mut f: umbra::rig::RigFile = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    let turn = nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), 0.1);
    let r = turn.matrix() * nalgebra::Matrix3::from_fn(|i, j| f.r[i][j]);
    f.r = std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]));
    let edited = f.rig(&p).unwrap();
    assert!(edited.cam_from_world == umbra::geom::pose_from_rt(&f.r, &f.t));
}
