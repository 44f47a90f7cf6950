//! `umbra eval` end to end: an imported DeepShadow capture scored against a result whose depth
//! is the truth plus a constant and whose normals are the truth.

use std::path::Path;
use std::process::Command;

use umbra::capture::image_io::write_exr;
use umbra::eval::{read_depth, read_normals};

#[test]
fn eval_writes_metrics_for_an_offset_depth() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = tmp.path().join("cap");
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/deepshadow/cactus");
    umbra::eval::deepshadow::import(&scene, &cap).unwrap();
    let out = tmp.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let depth = read_depth(&cap.join("gt/depth.exr")).unwrap();
    let offset = 0.05f32;
    let shifted: Vec<f32> = depth.data.iter().map(|d| d + offset).collect();
    write_exr(&out.join("depth.exr"), depth.width, depth.height, &["Z"], &[&shifted]).unwrap();
    let n = read_normals(&cap.join("gt/normal.exr")).unwrap();
    let ch = |k: usize| n.data.iter().map(|v| v[k]).collect::<Vec<f32>>();
    let (r, g, b) = (ch(0), ch(1), ch(2));
    write_exr(&out.join("normal.exr"), n.width, n.height, &["R", "G", "B"], &[&r, &g, &b]).unwrap();

    let run = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .arg("eval")
        .arg(&out)
        .arg("--gt")
        .arg(cap.join("gt"))
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let get = |p: &str| m.pointer(p).and_then(|v| v.as_f64()).unwrap_or_else(|| panic!("{p} missing: {m}"));
    // f32 depths near 8 carry ~5e-7 of round-off.
    assert!((get("/depth/l1/l1_m") - offset as f64).abs() < 1e-5);
    // Measured 8.9e-4 (1.8 % of the offset): the offset also scales the cloud by (d + c) / d.
    assert!(get("/depth/l1_icp/l1_m") < 0.1 * offset as f64);
    // Min-max normalisation removes a constant offset exactly (up to f32 round-off).
    assert!(get("/depth/nmze") < 1e-5);
    assert!(get("/normal/mae_deg") < 1e-3);
    assert!(m.get("mesh").is_none() && m.get("shadow").is_none());
}

/// With `sdf_carved.bin` and `rig.json` in OUT (as `umbra recon` leaves them), `umbra eval`
/// scores the carved hull beside the result, as `umbra run`'s evaluation stage does.
#[test]
fn eval_scores_the_carved_hull_beside_the_result() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let chair = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/chair");
    let umbra = |args: &[&dyn AsRef<std::ffi::OsStr>]| {
        let o =
            Command::new(env!("CARGO_BIN_EXE_umbra")).args(args.iter().map(|a| a.as_ref())).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        o
    };
    umbra(&[
        &"recon",
        &chair,
        &"-o",
        &out,
        &"--truth-rig",
        &"--gt-masks",
        &"--levels",
        &"24,32",
        &"--steps",
        &"20,20",
        &"-q",
    ]);
    umbra(&[&"export", &out, &"-q"]);
    let o = umbra(&[&"eval", &out, &"--gt", &chair.join("gt")]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("carved hull"));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let get = |p: &str| m.pointer(p).and_then(|v| v.as_f64()).unwrap_or_else(|| panic!("{p} missing: {m}"));
    // 40 steps already beat the hull's normals (the hull's are 32.9 deg on fixtures/chair at the default preset).
    assert!(get("/normal/mae_deg") < get("/hull/normal/mae_deg"));
    assert!(get("/hull/depth/l1/l1_m") > 0.0 && get("/hull/mesh/chamfer_m") > 0.0);
    assert!(!out.join(".hull-eval").exists());
}
