//! Hostile inputs (issue 10, item 3): a seeded mutation fuzzer that runs in CI for a bounded
//! time (`cargo fuzz` needs nightly, which this project does not use).
//!
//! Each target starts from valid files (generated here or copied from `fixtures/`), mutates
//! them (bit flips, interesting bytes and u32s, truncation, insertion, deletion, duplication,
//! number tokens swapped for extreme ones, occasionally random bytes) and feeds them to a
//! reader. Every case must return `Ok` or a typed `Err`:
//! - never panic: each case runs under `catch_unwind`; the input is saved under
//!   `target/fuzz-failures/` and the test fails naming it;
//! - never hang: each case runs on its own thread and must finish within `CASE_TIMEOUT`;
//! - never allocate absurdly: a counting allocator records the largest single request of the
//!   case's thread, which must stay below `MAX_ALLOC` (1 GiB; the inputs are kilobytes).
//!
//! `UMBRA_FUZZ_ITERS` (cases per target; default 1000, about 10 s in all),
//! `UMBRA_FUZZ_SECS` (run each target for this many seconds instead), `UMBRA_FUZZ_SEED`.
//! Regression inputs for crashes found so far are replayed by `regressions` below.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use umbra::calib::synthetic::Rng;
use umbra::capture::config::{CaptureConfig, Encoding};
use umbra::capture::image_io::{image_size, load_linear, write_exr, write_png16, write_png8};
use umbra::capture::truth::GroundTruth;
use umbra::export::writers::{glb_bytes, ply_bytes, WorldFrame};
use umbra::mesh::Mesh;
use umbra::recon::grid::SdfGrid;

const MAX_ALLOC: usize = 1 << 30;
/// Above this the allocator refuses (the process would abort, but after printing which case).
const REFUSE_ALLOC: usize = 8 << 30;
const CASE_TIMEOUT: Duration = Duration::from_secs(10);

struct Counting;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = LARGEST.try_with(|c| c.set(c.get().max(layout.size())));
        if layout.size() > REFUSE_ALLOC {
            return std::ptr::null_mut();
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let _ = LARGEST.try_with(|c| c.set(c.get().max(layout.size())));
        if layout.size() > REFUSE_ALLOC {
            return std::ptr::null_mut();
        }
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = LARGEST.try_with(|c| c.set(c.get().max(new_size)));
        if new_size > REFUSE_ALLOC {
            return std::ptr::null_mut();
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

fn env_usize(name: &str) -> Option<usize> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

/// Tokens that break naive parsers: extremes, signs, non-finite spellings, overflows.
const NUMBERS: [&str; 16] = [
    "0",
    "-1",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "4294967295",
    "4294967296",
    "18446744073709551616",
    "2147483648",
    "-0",
    "65536",
    "1e400",
    "0.0000001",
    "99999999999",
];
const U32S: [u32; 8] = [0, 1, 0x7fff_ffff, 0x8000_0000, 0xffff_ffff, 0xffff_fffe, 0x0001_0000, 4096];

fn pick(rng: &mut Rng, n: usize) -> usize {
    ((rng.uniform() * n as f64) as usize).min(n.saturating_sub(1))
}

/// Replaces a run of digits (possibly signed, with a fraction) by one of [`NUMBERS`].
fn swap_number(rng: &mut Rng, v: &mut Vec<u8>) {
    let starts: Vec<usize> =
        (0..v.len()).filter(|&i| v[i].is_ascii_digit() && (i == 0 || !v[i - 1].is_ascii_digit())).collect();
    if starts.is_empty() {
        return;
    }
    let s = starts[pick(rng, starts.len())];
    let mut e = s;
    while e < v.len() && (v[e].is_ascii_digit() || v[e] == b'.' || v[e] == b'e') {
        e += 1;
    }
    let tok = NUMBERS[pick(rng, NUMBERS.len())].as_bytes();
    v.splice(s..e, tok.iter().copied());
}

fn mutate(rng: &mut Rng, seed: &[u8], text: bool) -> Vec<u8> {
    let mut v = seed.to_vec();
    if rng.uniform() < 0.02 {
        let n = pick(rng, 2 * seed.len() + 16);
        return (0..n).map(|_| pick(rng, 256) as u8).collect();
    }
    let ops = 1 + pick(rng, 4);
    for _ in 0..ops {
        let len = v.len();
        let at = pick(rng, len + 1);
        match pick(rng, if text { 9 } else { 8 }) {
            0 if len > 0 => {
                let i = pick(rng, len);
                v[i] ^= 1 << pick(rng, 8);
            }
            1 if len > 0 => {
                let i = pick(rng, len);
                v[i] = [0u8, 0xff, 0x7f, 0x80, b'\n', b'"', b'[', b'{'][pick(rng, 8)];
            }
            2 if len >= 4 => {
                let i = pick(rng, len - 3);
                v[i..i + 4].copy_from_slice(&U32S[pick(rng, U32S.len())].to_le_bytes());
            }
            3 => v.truncate(at),
            4 => {
                let n = 1 + pick(rng, 16);
                let bytes: Vec<u8> = (0..n).map(|_| pick(rng, 256) as u8).collect();
                v.splice(at..at, bytes);
            }
            5 if at < len => {
                let e = (at + 1 + pick(rng, 64)).min(len);
                v.drain(at..e);
            }
            6 if at < len => {
                let e = (at + 1 + pick(rng, 256)).min(len);
                let chunk = v[at..e].to_vec();
                let to = pick(rng, v.len() + 1);
                v.splice(to..to, chunk);
            }
            7 if len >= 4 => {
                // Big-endian u32 too: PNG and TIFF (MM) headers are big endian.
                let i = pick(rng, len - 3);
                v[i..i + 4].copy_from_slice(&U32S[pick(rng, U32S.len())].to_be_bytes());
            }
            _ => swap_number(rng, &mut v),
        }
    }
    v
}

/// Outcome of one case, as seen by the harness.
enum Verdict {
    Fine,
    Panicked(String),
    Hung,
    Allocated(usize),
    Wrong(String),
}

/// Runs `f` on its own thread with the panic caught, a time limit and the allocation check.
/// `f` returns `Err(msg)` when the reader's result is inconsistent (not a typed error).
fn run_case<F>(f: F) -> Verdict
where
    F: FnOnce() -> Result<(), String> + Send + 'static,
{
    let (tx, rx) = mpsc::channel();
    let spawned = std::thread::Builder::new().stack_size(8 << 20).spawn(move || {
        LARGEST.with(|c| c.set(0));
        let r = std::panic::catch_unwind(AssertUnwindSafe(f));
        let largest = LARGEST.with(|c| c.get());
        let _ = tx.send((r, largest));
    });
    if spawned.is_err() {
        return Verdict::Wrong("could not spawn a thread".into());
    }
    match rx.recv_timeout(CASE_TIMEOUT) {
        Ok((Err(p), _)) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            Verdict::Panicked(msg)
        }
        Ok((Ok(_), largest)) if largest > MAX_ALLOC => Verdict::Allocated(largest),
        Ok((Ok(Err(m)), _)) => Verdict::Wrong(m),
        Ok((Ok(Ok(())), _)) => Verdict::Fine,
        Err(_) => Verdict::Hung,
    }
}

/// A fuzz target: seeds, whether mutation should treat them as text, and the reader.
struct Target {
    name: &'static str,
    seeds: Vec<Vec<u8>>,
    text: bool,
    run: fn(Vec<u8>) -> Result<(), String>,
}

struct Stats {
    cases: usize,
    ok: usize,
    secs: f64,
    failures: Vec<String>,
}

fn failure_dir() -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-failures");
    let _ = std::fs::create_dir_all(&d);
    d
}

fn fuzz(t: &Target, iters: usize, secs: Option<f64>, seed: u64) -> Stats {
    let mut rng =
        Rng::new(seed ^ t.name.bytes().fold(0u64, |h, b| h.wrapping_mul(131).wrapping_add(b as u64)));
    let t0 = Instant::now();
    let mut s = Stats { cases: 0, ok: 0, secs: 0.0, failures: Vec::new() };
    loop {
        let done = match secs {
            Some(lim) => t0.elapsed().as_secs_f64() >= lim,
            None => s.cases >= iters,
        };
        if done || s.failures.len() >= 5 {
            break;
        }
        let base = &t.seeds[pick(&mut rng, t.seeds.len())];
        let input =
            if s.cases < t.seeds.len() { t.seeds[s.cases].clone() } else { mutate(&mut rng, base, t.text) };
        let run = t.run;
        let copy = input.clone();
        let verdict = run_case(move || run(copy));
        s.cases += 1;
        let what = match verdict {
            Verdict::Fine => {
                s.ok += 1;
                continue;
            }
            Verdict::Panicked(m) => format!("panic: {m}"),
            Verdict::Hung => format!("no answer within {CASE_TIMEOUT:?}"),
            Verdict::Allocated(n) => format!("allocated {n} bytes at once"),
            Verdict::Wrong(m) => format!("inconsistent result: {m}"),
        };
        let file = failure_dir().join(format!("{}-{}.bin", t.name, s.cases));
        let _ = std::fs::write(&file, &input);
        s.failures.push(format!("{}: {what} (input saved to {})", t.name, file.display()));
    }
    s.secs = t0.elapsed().as_secs_f64();
    s
}

// ---------------------------------------------------------------------------------------
// Readers

fn toml_case(bytes: Vec<u8>) -> Result<(), String> {
    let text = String::from_utf8_lossy(&bytes);
    if let Ok(cfg) = CaptureConfig::parse(&text, Path::new("capture.toml")) {
        // What parses must serialise and parse again.
        let again = cfg.to_toml();
        CaptureConfig::parse(&again, Path::new("capture.toml")).map_err(|e| format!("re-parse: {e}"))?;
    }
    Ok(())
}

fn image_case(ext: &'static str, bytes: Vec<u8>) -> Result<(), String> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let p = dir.path().join(format!("x.{ext}"));
    std::fs::write(&p, &bytes).map_err(|e| e.to_string())?;
    let size = image_size(&p);
    for enc in [Encoding::Srgb, Encoding::Linear] {
        if let Ok(img) = load_linear(&p, enc) {
            let n = img.width as usize * img.height as usize * img.channels as usize;
            if img.data.len() != n {
                return Err(format!(
                    "{} samples for {} x {} x {}",
                    img.data.len(),
                    img.width,
                    img.height,
                    img.channels
                ));
            }
            if let Ok((w, h)) = size {
                if (w, h) != (img.width, img.height) {
                    return Err(format!("image_size {w} x {h} but decoded {} x {}", img.width, img.height));
                }
            }
        }
    }
    Ok(())
}

fn sdf_case(bytes: Vec<u8>) -> Result<(), String> {
    if let Ok(g) = SdfGrid::from_bytes(&bytes) {
        // Whatever loads must evaluate to finite values everywhere and write back unchanged.
        let (lo, hi) = g.extent();
        for k in 0..5 {
            let t = k as f64 / 4.0;
            let p = [lo[0] + t * (hi[0] - lo[0]), lo[1] + t * (hi[1] - lo[1]), lo[2] + t * (hi[2] - lo[2])];
            let (v, gr) = g.eval_grad(p);
            if !v.is_finite() || gr.iter().any(|x| !x.is_finite()) {
                return Err(format!("non-finite value at {p:?}"));
            }
        }
        // The JSON header may be spelled differently (whitespace, number forms), so compare
        // what the written bytes read back as, not the bytes.
        match SdfGrid::from_bytes(&g.to_bytes()) {
            Ok(back) if back == g => {}
            Ok(_) => return Err("the grid changed in a write/read round trip".into()),
            Err(e) => return Err(format!("the grid as written does not read back: {e}")),
        }
    }
    Ok(())
}

fn obj_case(bytes: Vec<u8>) -> Result<(), String> {
    let text = String::from_utf8_lossy(&bytes);
    if let Ok(m) = Mesh::parse_obj(&text) {
        let n = m.positions.len() as u32;
        if m.triangles.iter().flatten().any(|&i| i >= n) {
            return Err("face index out of range accepted".into());
        }
        if m.positions.iter().flatten().any(|x| !x.is_finite()) {
            return Err("non-finite position accepted".into());
        }
        let back = Mesh::parse_obj(&m.to_obj()).map_err(|e| format!("re-parse: {e:?}"))?;
        if back.triangles != m.triangles {
            return Err("triangles changed in the round trip".into());
        }
    }
    Ok(())
}

fn truth_case(bytes: Vec<u8>) -> Result<(), String> {
    let text = String::from_utf8_lossy(&bytes);
    if let Ok(t) = serde_json::from_str::<GroundTruth>(&text) {
        let _cam = t.camera();
        if let Some(pose) = t.cam_from_board() {
            let m = pose.rotation.to_rotation_matrix().into_inner();
            let finite_in = t.r.iter().flatten().flatten().all(|x| x.is_finite());
            if finite_in && m.iter().all(|x| x.is_finite()) && (m.determinant() - 1.0).abs() > 1e-6 {
                return Err(format!("cam_from_board is not a rotation (det {})", m.determinant()));
            }
        }
    }
    Ok(())
}

/// Random meshes (from the bytes): any positions including non-finite, any normal count,
/// triangles within range (the `Mesh` invariant the writers rely on).
fn writers_case(bytes: Vec<u8>) -> Result<(), String> {
    let h = bytes.iter().fold(0x1234_5678u64, |h, &b| h.wrapping_mul(1_000_003).wrapping_add(b as u64));
    let mut rng = Rng::new(h);
    let nv = pick(&mut rng, 200);
    let special = [0.0, -0.0, 1e30, -1e30, f64::NAN, f64::INFINITY, 1e-40, 3.4e38, 1e39];
    let val = |rng: &mut Rng| {
        if rng.uniform() < 0.05 {
            special[pick(rng, special.len())]
        } else {
            (rng.uniform() - 0.5) * 10f64.powi(pick(rng, 8) as i32 - 4)
        }
    };
    let positions: Vec<[f64; 3]> = (0..nv).map(|_| [val(&mut rng), val(&mut rng), val(&mut rng)]).collect();
    let nn = match pick(&mut rng, 3) {
        0 => 0,
        1 => nv,
        _ => pick(&mut rng, 2 * nv + 1),
    };
    let normals: Vec<[f64; 3]> = (0..nn).map(|_| [val(&mut rng), val(&mut rng), val(&mut rng)]).collect();
    let nt = if nv == 0 { 0 } else { pick(&mut rng, 400) };
    let triangles: Vec<[u32; 3]> = (0..nt)
        .map(|_| [pick(&mut rng, nv) as u32, pick(&mut rng, nv) as u32, pick(&mut rng, nv) as u32])
        .collect();
    let mesh = Mesh { positions, normals, triangles };
    let ply = ply_bytes(&mesh);
    let with_n = mesh.normals.len() == mesh.positions.len() && !mesh.normals.is_empty();
    let end = ply.windows(11).position(|w| w == b"end_header\n").ok_or("PLY without end_header")? + 11;
    let expect = (if with_n { 24 } else { 12 }) * nv + 13 * mesh.triangles.len();
    if ply.len() - end != expect {
        return Err(format!("PLY body {} bytes, expected {expect}", ply.len() - end));
    }
    for frame in [WorldFrame::Board, WorldFrame::Camera] {
        if let Some(glb) = glb_bytes(&mesh, frame) {
            let finite = mesh.positions.iter().flatten().all(|x| x.is_finite() && x.abs() < 3e38);
            if finite {
                gltf::Gltf::from_slice(&glb).map_err(|e| format!("glb does not parse: {e}"))?;
            }
        } else if !mesh.triangles.is_empty() {
            return Err("glb refused a mesh with triangles".into());
        }
    }
    let obj = mesh.to_obj();
    let finite = mesh.positions.iter().flatten().all(|x| x.is_finite());
    if finite {
        Mesh::parse_obj(&obj).map_err(|e| format!("OBJ written does not parse: {e:?}"))?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Seeds

fn png_seeds() -> Vec<Vec<u8>> {
    let dir = tempfile::tempdir().unwrap();
    let grey: Vec<u8> = (0..12 * 9).map(|i| (i * 37 % 256) as u8).collect();
    let rgb16: Vec<u16> = (0..7 * 5 * 3).map(|i| (i * 4099 % 65536) as u16).collect();
    let a = dir.path().join("a.png");
    let b = dir.path().join("b.png");
    write_png8(&a, 12, 9, 1, &grey).unwrap();
    write_png16(&b, 7, 5, 3, &rgb16).unwrap();
    vec![std::fs::read(a).unwrap(), std::fs::read(b).unwrap()]
}

fn image_crate_seed(fmt: image::ImageFormat) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let rgb = image::RgbImage::from_fn(16, 12, |x, y| {
        image::Rgb([(x * 16) as u8, (y * 20) as u8, ((x + y) * 7) as u8])
    });
    let grey = image::GrayImage::from_fn(9, 7, |x, y| image::Luma([(x * y * 3) as u8]));
    for img in [image::DynamicImage::ImageRgb8(rgb), image::DynamicImage::ImageLuma8(grey)] {
        let mut c = std::io::Cursor::new(Vec::new());
        img.write_to(&mut c, fmt).unwrap();
        out.push(c.into_inner());
    }
    if fmt == image::ImageFormat::Tiff {
        let g16 = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(6, 5, |x, y| {
            image::Luma([(x * 9000 + y) as u16])
        });
        let mut c = std::io::Cursor::new(Vec::new());
        image::DynamicImage::ImageLuma16(g16).write_to(&mut c, fmt).unwrap();
        out.push(c.into_inner());
    }
    out
}

fn exr_seeds() -> Vec<Vec<u8>> {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.exr");
    let b = dir.path().join("b.exr");
    let y: Vec<f32> = (0..8 * 6).map(|i| i as f32 * 0.1).collect();
    write_exr(&a, 8, 6, &["Y"], &[&y]).unwrap();
    let r: Vec<f32> = (0..5 * 4).map(|i| i as f32).collect();
    write_exr(&b, 5, 4, &["B", "G", "R"], &[&r, &r, &r]).unwrap();
    vec![std::fs::read(a).unwrap(), std::fs::read(b).unwrap()]
}

const SMALL_TOML: &str = r#"
encoding = "linear"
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
dist = [0.1, 0.0, 0.0, 0.0, 0.0]
[lights]
kind = "directional"
method = "given"
frame = "board"
positions = [[0.1, 0.2, 0.3], [0.2, 0.1, 0.3]]
[object]
center = [0.0, 0.0, 0.05]
radius = 0.1
"#;

fn sdf_seeds() -> Vec<Vec<u8>> {
    let sphere = |p: [f64; 3]| {
        (((p[0] - 0.1).powi(2) + (p[1] - 0.1).powi(2) + (p[2] - 0.1).powi(2)).sqrt() - 0.06) as f32
    };
    let a = SdfGrid::from_fn([0.0; 3], 0.01, [24, 24, 24], 0.03, "board", sphere);
    let b = SdfGrid::from_fn([-0.1, 0.0, 0.2], 0.02, [8, 16, 8], 0.05, "camera", |p| (p[0] + 0.02) as f32);
    vec![a.to_bytes(), b.to_bytes()]
}

fn obj_seeds() -> Vec<Vec<u8>> {
    let m = Mesh {
        positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        normals: vec![[0.0, 0.0, 1.0]; 4],
        triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    };
    let quad = "o q\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1 3/1/1 -1/1/1\n";
    vec![m.to_obj().into_bytes(), quad.as_bytes().to_vec()]
}

const SMALL_TRUTH: &str = r#"{"K": [[600, 0, 320], [0, 600, 240], [0, 0, 1]], "dist": [0, 0, 0, 0, 0],
 "width": 640, "height": 480, "R": [[1, 0, 0], [0, -1, 0], [0, 0, -1]], "t": [0.0, 0.05, 0.5],
 "lights_camera": [[0.3, -0.2, 0.1]], "light_kind": "point", "object_bound": {"center": [0, 0, 0.04], "radius": 0.05}}"#;

fn targets() -> Vec<Target> {
    vec![
        Target {
            name: "capture_toml",
            seeds: vec![SMALL_TOML.into(), include_bytes!("../fixtures/knot/capture.toml").to_vec()],
            text: true,
            run: toml_case,
        },
        Target { name: "png", seeds: png_seeds(), text: false, run: |b| image_case("png", b) },
        Target {
            name: "jpeg",
            seeds: image_crate_seed(image::ImageFormat::Jpeg),
            text: false,
            run: |b| image_case("jpg", b),
        },
        Target {
            name: "tiff",
            seeds: image_crate_seed(image::ImageFormat::Tiff),
            text: false,
            run: |b| image_case("tif", b),
        },
        Target { name: "exr", seeds: exr_seeds(), text: false, run: |b| image_case("exr", b) },
        Target { name: "sdf_bin", seeds: sdf_seeds(), text: false, run: sdf_case },
        Target { name: "obj", seeds: obj_seeds(), text: true, run: obj_case },
        Target {
            name: "truth_json",
            seeds: vec![SMALL_TRUTH.into(), include_bytes!("../fixtures/knot/gt/truth.json").to_vec()],
            text: true,
            run: truth_case,
        },
        Target {
            name: "mesh_writers",
            seeds: vec![vec![0u8; 8], b"umbra".to_vec()],
            text: false,
            run: writers_case,
        },
    ]
}

#[test]
fn fuzz_all_targets() {
    let iters = env_usize("UMBRA_FUZZ_ITERS").unwrap_or(1000);
    let secs = std::env::var("UMBRA_FUZZ_SECS").ok().and_then(|v| v.parse::<f64>().ok());
    let seed = env_usize("UMBRA_FUZZ_SEED").unwrap_or(1) as u64;
    let only = std::env::var("UMBRA_FUZZ_ONLY").ok();
    let mut failures = Vec::new();
    for t in targets() {
        if only.as_deref().is_some_and(|o| !o.split(',').any(|n| n == t.name)) {
            continue;
        }
        let s = fuzz(&t, iters, secs, seed);
        println!(
            "fuzz {:<13} {:>8} cases {:>8} ok {:>8.1} s {} failures",
            t.name,
            s.cases,
            s.ok,
            s.secs,
            s.failures.len()
        );
        failures.extend(s.failures);
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Inputs that crashed (or misbehaved) once, replayed on every run.
#[test]
fn regressions() {
    // mesh_writers: meshes with NaN normals were written as `vn NaN ...`, which the OBJ
    // reader (rightly) refuses; the writer now writes such normals as 0 0 0.
    let cases = [
        ("mesh_writers", "062f797341f736c78143000000001000000086062f797341f736c781430000000010000000"),
        ("mesh_writers", "75b23afb59ea84e39b13ffa38cbebd31579ffe5f5215c0d26ea48b9d49dd841ff06d627269"),
        ("mesh_writers", "0042d62388fba9e8c7eddd7c77000039a5"),
    ];
    let mut inputs: Vec<(&str, Vec<u8>)> = cases
        .iter()
        .map(|(name, hex)| {
            (
                *name,
                (0..hex.len() / 2).map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap()).collect(),
            )
        })
        .collect();
    // exr: a 439-byte file whose header made the exr crate allocate over 1 GiB (and, in a
    // sibling case, abort on 9 GB); `load_exr` now checks the header sizes first.
    inputs.push(("exr", include_bytes!("../fixtures/stress/exr-huge-alloc.exr").to_vec()));
    // sdf_bin: a stored value of about 1e38 (a flipped exponent bit) made `eval_grad` return
    // inf; `from_bytes` now refuses values above 1e6 m and voxels below 1e-9 m.
    inputs.push(("sdf_bin", include_bytes!("../fixtures/stress/sdf-huge-value.bin").to_vec()));
    for (name, input) in inputs {
        let t = targets().into_iter().find(|t| t.name == name).unwrap();
        let run = t.run;
        match run_case(move || run(input)) {
            Verdict::Fine => {}
            Verdict::Panicked(m) => panic!("{name}: panic {m}"),
            Verdict::Hung => panic!("{name}: hang"),
            Verdict::Allocated(n) => panic!("{name}: {n} bytes"),
            Verdict::Wrong(m) => panic!("{name}: {m}"),
        }
    }
}
