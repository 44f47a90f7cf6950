//! The command line's conventions: `-o/--out` (and `--output`) on every subcommand with an
//! output, clap's exit status 2 with the choices for a wrong enumerated value, no colour
//! escapes in a piped log, `--version` with the commit, completions and the man page, and
//! Ctrl-C during `umbra recon`: exit 130, a checkpoint, and `--resume` finishing it to the
//! sdf.bin of an uninterrupted run.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{copy_dir, fixture};

fn umbra(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_umbra")).args(args).output().unwrap()
}

#[test]
fn every_output_flag_is_out_with_output_as_alias() {
    // (subcommand path, needs) per subcommand with an output; `--help` lists the flag.
    for sub in [
        &["run"][..],
        &["recon"],
        &["masks"],
        &["calibrate"],
        &["calibrate", "intrinsics"],
        &["synth"],
        &["import", "deepshadow"],
        &["bench"],
        &["bench", "recon"],
    ] {
        let mut args = sub.to_vec();
        args.push("--help");
        let o = umbra(&args);
        let help = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{sub:?}");
        assert!(help.contains("-o, --out <"), "{sub:?} --help:\n{help}");
    }
    // The alias parses: a missing capture is the error, not the flag.
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("none");
    let o = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["run", "--output"])
        .arg(tmp.path().join("out"))
        .arg(&missing)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_wrong_choice_exits_2_and_lists_the_choices() {
    for (args, choices) in [
        (&["run", "fixtures/chair", "-o", "x", "--quality", "best"][..], "draft, default, high"),
        (&["bench", "--quality", "best"][..], "draft, default, high"),
        (
            &["run", "fixtures/chair", "-o", "x", "--rerun", "meshing"][..],
            "calibration, masks, reconstruction",
        ),
        (&["export", "x", "--format", "stl"][..], "obj, ply, glb"),
        (&["--color", "sometimes", "info", "x"][..], "auto, always, never"),
        (
            &[
                "calibrate",
                "intrinsics",
                "--board",
                "9x6",
                "--square",
                "0.025",
                "-o",
                "x",
                "--detector",
                "cv",
                "y",
            ][..],
            "builtin, opencv",
        ),
    ] {
        let o = umbra(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(choices), "{args:?}: {err}");
    }
    // Several stages to rerun parse.
    let o = umbra(&["run", "--help"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("--rerun <STAGE>..."));
}

#[cfg(not(feature = "opencv"))]
#[test]
fn the_opencv_detector_without_the_feature_says_how_to_build_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("camera.json");
    let o = umbra(&[
        "calibrate",
        "intrinsics",
        "--board",
        "9x6",
        "--square",
        "0.025",
        "-o",
        out.to_str().unwrap(),
        "--detector",
        "opencv",
        "fixtures/opencv-left/left01.jpg",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("cargo build --release --features opencv") && err.contains("libopencv-dev"),
        "{err}"
    );
    assert!(!out.exists());
}

#[test]
fn help_is_plain_text_and_version_names_the_commit() {
    let commands: [&[&str]; 12] = [
        &["run"],
        &["calibrate"],
        &["masks"],
        &["recon"],
        &["export"],
        &["eval"],
        &["bench"],
        &["synth"],
        &["import"],
        &["import", "deepshadow"],
        &["info"],
        &["completions"],
    ];
    for cmd in commands {
        let o = umbra(&[cmd, &["--help"]].concat());
        let help = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{cmd:?} --help failed");
        assert!(!help.contains("[`"), "a rustdoc link in {cmd:?} --help:\n{help}");
    }
    let v = String::from_utf8_lossy(&umbra(&["--version"]).stdout).into_owned();
    assert!(v.starts_with(&format!("umbra {} (commit ", env!("CARGO_PKG_VERSION"))), "{v}");
    let bash = umbra(&["completions", "bash"]);
    assert!(bash.status.success() && String::from_utf8_lossy(&bash.stdout).contains("umbra"));
    let man = umbra(&["completions", "man"]);
    assert!(String::from_utf8_lossy(&man.stdout).contains(".TH umbra"));
}

#[test]
fn a_piped_log_has_no_escapes_and_quiet_leaves_only_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["-v", "calibrate", "-o"])
        .arg(&out)
        .arg(fixture("chair"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!o.stderr.contains(&0x1b) && !o.stdout.contains(&0x1b), "an escape byte in a pipe");
    // The calibration's warnings go to stderr, its results to stdout.
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(stderr.contains("warning: ") && !stdout.contains("warning"), "{stdout}");
    assert!(stdout.contains("light "));
    let o = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["-q", "calibrate", "-o"])
        .arg(&out)
        .arg(fixture("chair"))
        .output()
        .unwrap();
    assert!(o.status.success());
    assert!(o.stdout.is_empty() && o.stderr.is_empty(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// `umbra recon` of `cap` into `out` with small settings, `extra` appended.
fn recon(cap: &Path, out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_umbra"));
    c.args(["-q", "recon", "--levels", "32,48", "--steps", "40,40", "--checkpoint-every", "10", "-o"])
        .arg(out)
        .arg(cap)
        .args(extra);
    c
}

#[test]
fn ctrl_c_in_recon_exits_130_at_a_checkpoint_that_resumes_to_the_same_sdf() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = tmp.path().join("chair");
    copy_dir(&fixture("chair"), &cap);
    let (whole, cut) = (tmp.path().join("whole"), tmp.path().join("cut"));
    // Calibration and masks first, so the signal lands in the reconstruction.
    let o = umbra(&["-q", "masks", "-o", whole.to_str().unwrap(), cap.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    copy_dir(&whole, &cut);
    assert!(recon(&cap, &whole, &[]).status().unwrap().success());

    let child = recon(&cap, &cut, &[]).stderr(Stdio::piped()).spawn().unwrap();
    // The first checkpoint (10 steps) says the reconstruction is under way.
    let t0 = Instant::now();
    while !cut.join("checkpoint.bin").exists() {
        assert!(t0.elapsed() < Duration::from_secs(300), "no checkpoint after 300 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    let pid = child.id().to_string();
    assert!(Command::new("kill").args(["-INT", &pid]).status().unwrap().success());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{err}");
    assert!(err.contains("--resume"), "{err}");
    assert!(cut.join("checkpoint.bin").exists() && !cut.join("sdf.bin").exists());

    let o = recon(&cap, &cut, &["--resume"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (a, b) = (std::fs::read(whole.join("sdf.bin")).unwrap(), std::fs::read(cut.join("sdf.bin")).unwrap());
    assert!(a == b, "the resumed sdf.bin differs from the uninterrupted one");
}
