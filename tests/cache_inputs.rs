//! The cache reruns what it must. For every file a stage reads, changing it in a copy of a
//! capture (one pixel of an image, a comment in a text file) and running `umbra run` again on
//! the same OUT reruns exactly the stages that read it, directly or through an upstream
//! output, and no others. A capture copied elsewhere with its OUT reruns only the report
//! (which names the capture's folder), and its warnings name the new folder. A second run on
//! an OUT that a live process has locked is refused; a stale lock is taken over.
//!
//! Three captures made from fixtures/chair, each run once per test process under
//! `CARGO_TARGET_TMPDIR` and copied into every test: `pins` (as it is, with `gt/`: the rig
//! calibration reads nearly every photo), `given` (no `gt/`; camera, board pose and lights given in
//! capture.toml, so calibration reads capture.toml alone) and `given-masks` (`given` with
//! `masks/`, the fixture's true shadows), and `given-mesh` (`given` with a known ground,
//! `[ground] kind = "mesh"`: a flat square at the board's height, read by the calibration to
//! make the rig's ground). Runs at the draft preset with the shadow cue alone.
//!
//! Every input is checked against the runner's own decision, [`pipeline::plan`] (what `run`
//! follows, told without running a stage: hashing and record checks, milliseconds). One input
//! per capture and per set of stages (`reruns_run`) is also run for real, which checks that
//! `run` does what the plan says; the reconstruction (3.5 s of a 4.3 s draft run of
//! fixtures/chair) is what made every input a real run cost 128 s of test time.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;

use umbra::capture::config::{CameraSpec, Frame, LightMethod};
use umbra::pipeline::{self, Quality, RunOptions, RunSummary, Settings, Silent, Stage, Status};

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/chair");

use Stage::{Calibration as Cal, Evaluation as Eval, Export, Masks, Reconstruction as Recon, Report};
const ALL: &[Stage] = &[Cal, Masks, Recon, Export, Eval, Report];
/// Everything but evaluation (skipped without `gt/`).
const ALL_NO_GT: &[Stage] = &[Cal, Masks, Recon, Export, Report];
const FROM_MASKS: &[Stage] = &[Masks, Recon, Export, Report];

fn copy_dir(from: &Path, to: &Path, skip: &[&str]) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if skip.iter().any(|s| e.file_name() == *s) {
            continue;
        }
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if e.file_type().unwrap().is_dir() {
            copy_dir(&src, &dst, &[]);
        } else {
            std::fs::copy(&src, &dst).unwrap();
        }
    }
}

fn settings() -> Settings {
    Settings { quality: Quality::Draft, cues: umbra::recon::Cues::Shadows, ..Settings::default() }
}

fn run(cap: &Path, out: &Path) -> RunSummary {
    let cancel = AtomicBool::new(false);
    let opts = RunOptions { settings: settings(), force: None, cancel: &cancel };
    pipeline::run(cap, out, &opts, &mut Silent).unwrap_or_else(|e| panic!("{}: {e}", cap.display()))
}

fn ran(s: &RunSummary) -> Vec<Stage> {
    s.stages.iter().filter(|x| x.status == Status::Ran).map(|x| x.stage).collect()
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Variant {
    Pins,
    Given,
    GivenMasks,
    GivenMesh,
}

/// capture.toml of the fixture with the truth's camera, board pose and lights given.
fn given_toml(cap: &Path) {
    let c = umbra::capture::Capture::load(Path::new(FIXTURE)).unwrap();
    let gt = c.ground_truth().unwrap().unwrap();
    let mut cfg = c.config.clone();
    let cam = gt.camera();
    cfg.camera = Some(CameraSpec {
        width: cam.width,
        height: cam.height,
        fx: cam.fx,
        fy: cam.fy,
        cx: cam.cx,
        cy: cam.cy,
        dist: cam.dist,
    });
    let (r, t) = umbra::geom::pose_to_rt(&gt.cam_from_board().unwrap());
    cfg.ground.r = Some(r);
    cfg.ground.t = Some(t);
    cfg.lights.method = LightMethod::Given;
    cfg.lights.frame = Frame::Camera;
    cfg.lights.positions = Some(gt.lights_camera.clone());
    cfg.lights.pins.clear();
    std::fs::write(cap.join("capture.toml"), toml::to_string(&cfg).unwrap()).unwrap();
}

/// `[ground] kind = "mesh"` with `ground.obj`: two triangles at z = 0 (board frame) reaching
/// 5 m each way, the board plane as a mesh.
fn ground_mesh(cap: &Path) {
    let s = 5.0;
    let mesh = umbra::mesh::Mesh {
        positions: vec![[-s, -s, 0.0], [s, -s, 0.0], [s, s, 0.0], [-s, s, 0.0]],
        normals: Vec::new(),
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    };
    mesh.write_obj(&cap.join("ground.obj")).unwrap();
    let toml_path = cap.join("capture.toml");
    let mut cfg: umbra::capture::config::CaptureConfig =
        toml::from_str(&std::fs::read_to_string(&toml_path).unwrap()).unwrap();
    cfg.ground.kind = umbra::capture::config::GroundKind::Mesh;
    cfg.ground.file = Some("ground.obj".into());
    std::fs::write(&toml_path, toml::to_string(&cfg).unwrap()).unwrap();
}

/// The variant's capture and OUT after one run, made once per test process.
fn base(v: Variant) -> &'static (PathBuf, PathBuf) {
    static BASES: [OnceLock<(PathBuf, PathBuf)>; 4] =
        [OnceLock::new(), OnceLock::new(), OnceLock::new(), OnceLock::new()];
    BASES[v as usize].get_or_init(|| {
        let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("cache_inputs/{v:?}"));
        let _ = std::fs::remove_dir_all(&root);
        let (cap, out) = (root.join("cap"), root.join("out"));
        match v {
            Variant::Pins => copy_dir(Path::new(FIXTURE), &cap, &[]),
            Variant::Given | Variant::GivenMasks | Variant::GivenMesh => {
                copy_dir(Path::new(FIXTURE), &cap, &["gt"]);
                given_toml(&cap);
            }
        }
        if v == Variant::GivenMesh {
            ground_mesh(&cap);
        }
        if v == Variant::GivenMasks {
            copy_dir(&Path::new(FIXTURE).join("gt/shadow"), &cap.join("masks"), &[]);
        }
        let s = run(&cap, &out);
        let all = if v == Variant::Pins { ALL } else { ALL_NO_GT };
        assert_eq!(ran(&s), all, "{v:?}: first run");
        (cap, out)
    })
}

/// A fresh copy of the variant's capture and OUT in a temporary folder, run once: only the
/// report reruns (it names the capture's folder, which moved), and the warnings name the
/// copy's folder.
struct Case {
    _tmp: tempfile::TempDir,
    cap: PathBuf,
    out: PathBuf,
}

fn case(v: Variant) -> Case {
    let (base_cap, base_out) = base(v);
    let tmp = tempfile::tempdir().unwrap();
    let (cap, out) = (tmp.path().join("cap"), tmp.path().join("out"));
    copy_dir(base_cap, &cap, &[]);
    copy_dir(base_out, &out, &[]);
    let s = run(&cap, &out);
    assert_eq!(ran(&s), [Report], "{v:?}: a copied capture and OUT rerun the report alone");
    for w in &s.warnings {
        assert!(!w.contains(&*base_cap.to_string_lossy()), "{v:?}: a warning names the old folder: {w}");
    }
    Case { _tmp: tmp, cap, out }
}

/// The stages the next run of `cap` into `out` would run ([`pipeline::plan`]).
fn planned(cap: &Path, out: &Path) -> Vec<Stage> {
    let c = umbra::capture::Capture::load(cap).unwrap();
    let plan = pipeline::plan(&c, out, &settings(), None).unwrap();
    plan.into_iter().filter(|(_, _, d)| *d == pipeline::Decision::Run).map(|(s, _, _)| s).collect()
}

/// Changes one file of a copy of `v` and checks which stages the next run would rerun.
fn reruns(v: Variant, change: impl FnOnce(&Path), expected: &[Stage]) -> Case {
    let c = case(v);
    change(&c.cap);
    assert_eq!(planned(&c.cap, &c.out), expected, "{v:?}: planned");
    c
}

/// [`reruns`], then the run itself: it reruns what was planned.
fn reruns_run(v: Variant, change: impl FnOnce(&Path), expected: &[Stage]) {
    let c = reruns(v, change, expected);
    let s = run(&c.cap, &c.out);
    assert_eq!(ran(&s), expected, "{v:?}: ran");
    assert!(planned(&c.cap, &c.out).is_empty(), "{v:?}: a run leaves nothing to rerun");
}

/// Flips the lowest bit of the first channel of pixel (0, 0).
fn nudge_png(p: &Path) {
    use image::{GenericImage, GenericImageView};
    let mut im = image::open(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut px = im.get_pixel(0, 0);
    px.0[0] ^= 1;
    im.put_pixel(0, 0, px);
    im.save(p).unwrap();
}

fn append(p: &Path, text: &str) {
    let mut s = std::fs::read_to_string(p).unwrap();
    s.push_str(text);
    std::fs::write(p, s).unwrap();
}

// The pins capture: the rig calibration reads capture.toml, calib/, ground, dark, lightcal/,
// and (for its shading cross-check's silhouette) scene and lights/, so each reruns everything.

#[test]
fn pins_capture_toml() {
    reruns(Variant::Pins, |c| append(&c.join("capture.toml"), "\n# edited\n"), ALL);
}

#[test]
fn pins_calib() {
    reruns(Variant::Pins, |c| nudge_png(&c.join("calib/003.png")), ALL);
}

#[test]
fn pins_ground() {
    reruns(Variant::Pins, |c| nudge_png(&c.join("ground.png")), ALL);
}

#[test]
fn pins_dark() {
    reruns(Variant::Pins, |c| nudge_png(&c.join("dark.png")), ALL);
}

#[test]
fn pins_scene() {
    reruns(Variant::Pins, |c| nudge_png(&c.join("scene.png")), ALL);
}

#[test]
fn pins_lightcal() {
    reruns(Variant::Pins, |c| nudge_png(&c.join("lightcal/007.png")), ALL);
}

#[test]
fn pins_lights() {
    reruns_run(Variant::Pins, |c| nudge_png(&c.join("lights/007.png")), ALL);
}

#[test]
fn pins_truth_json() {
    // Parsed by the calibration stage (its fallback) and by the evaluation.
    reruns(Variant::Pins, |c| append(&c.join("gt/truth.json"), "\n"), ALL);
}

#[test]
fn pins_gt_mask() {
    reruns(Variant::Pins, |c| nudge_png(&c.join("gt/mask.png")), &[Eval, Report]);
}

#[test]
fn pins_gt_shadow() {
    reruns_run(Variant::Pins, |c| nudge_png(&c.join("gt/shadow/005.png")), &[Eval, Report]);
}

// The given capture: calibration reads capture.toml alone; the masks read lights/, dark and
// the silhouette's ground, scene, lightcal/.

#[test]
fn given_capture_toml() {
    reruns_run(Variant::Given, |c| append(&c.join("capture.toml"), "\n# edited\n"), ALL_NO_GT);
}

#[test]
fn given_calib_is_read_by_no_stage() {
    reruns_run(Variant::Given, |c| nudge_png(&c.join("calib/003.png")), &[]);
}

#[test]
fn given_ground() {
    reruns_run(Variant::Given, |c| nudge_png(&c.join("ground.png")), FROM_MASKS);
}

#[test]
fn given_dark() {
    reruns(Variant::Given, |c| nudge_png(&c.join("dark.png")), FROM_MASKS);
}

#[test]
fn given_scene() {
    reruns(Variant::Given, |c| nudge_png(&c.join("scene.png")), FROM_MASKS);
}

#[test]
fn given_lightcal() {
    reruns(Variant::Given, |c| nudge_png(&c.join("lightcal/007.png")), FROM_MASKS);
}

#[test]
fn given_lights() {
    reruns(Variant::Given, |c| nudge_png(&c.join("lights/007.png")), FROM_MASKS);
}

// The given capture with a known ground mesh: the calibration reads ground.obj (the rig's
// ground is that mesh, seen with the given camera and pose), so editing it reruns every stage.

#[test]
fn given_mesh_ground_obj() {
    reruns_run(Variant::GivenMesh, |c| append(&c.join("ground.obj"), "\n# edited\n"), ALL_NO_GT);
}

#[test]
fn given_mesh_capture_toml() {
    reruns(Variant::GivenMesh, |c| append(&c.join("capture.toml"), "\n# edited\n"), ALL_NO_GT);
}

#[test]
fn given_masks() {
    reruns_run(Variant::GivenMasks, |c| nudge_png(&c.join("masks/007.png")), FROM_MASKS);
}

#[test]
fn warnings_name_the_capture_as_it_is_now() {
    let c = case(Variant::Pins);
    let s = run(&c.cap, &c.out);
    assert!(ran(&s).is_empty());
    let named: Vec<&String> = s.warnings.iter().filter(|w| w.contains("lightcal/")).collect();
    assert!(!named.is_empty(), "the pins capture has warnings naming lightcal/ photos: {:?}", s.warnings);
    let now = format!("{}/lightcal/", c.cap.display());
    for w in named {
        assert!(w.contains(&now), "{w} does not name {now}");
    }
    let report = std::fs::read_to_string(c.out.join("report.html")).unwrap();
    assert!(report.contains(&now), "report.html does not name {now}");
    // calibration.json keeps them relative to the capture.
    let cal = std::fs::read_to_string(c.out.join("calibration.json")).unwrap();
    assert!(cal.contains("$CAPTURE/lightcal/") && !cal.contains(&now));
}

fn umbra_run(cap: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_umbra"))
        .arg("run")
        .arg(cap)
        .arg("-o")
        .arg(out)
        .args(["--quality", "draft", "--cues", "shadows"])
        .output()
        .unwrap()
}

#[test]
fn a_locked_out_is_refused() {
    let c = case(Variant::Given);
    // This test's process is alive: the lock is held.
    let lock = c.out.join(".lock");
    let pid = std::process::id();
    std::fs::write(&lock, format!("{pid}\n")).unwrap();
    let o = umbra_run(&c.cap, &c.out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains(&*lock.to_string_lossy()) && err.contains(&format!("process {pid}")), "{err}");
    assert!(lock.is_file(), "the refused run removed the other run's lock");
}

#[test]
fn a_stale_lock_is_taken_over() {
    let c = case(Variant::Given);
    // A process that has exited: its id names no live process (ids are not reused this soon).
    let mut child = Command::new("true").spawn().unwrap();
    child.wait().unwrap();
    let lock = c.out.join(".lock");
    std::fs::write(&lock, format!("{}\n", child.id())).unwrap();
    let o = umbra_run(&c.cap, &c.out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("stale lock") && err.contains(&*lock.to_string_lossy()), "{err}");
    assert!(!lock.exists(), "the run left its lock behind");
}
