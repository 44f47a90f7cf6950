//! The library's layers: no module reaches a module later in the data flow.
//!
//! Every `src/**/*.rs` is read as text and each `crate::X` path (in `use` items, grouped
//! `use crate::{a, b}` included, and in expressions) is an edge from the file's top-level
//! module to `X`. Line comments are skipped, so doc links do not count. The order is
//! [`LAYERS`]; an edge to a module in a later layer fails the test, naming the file and line.
//! The binary (`src/main.rs`, `src/cli/`) sits above everything and is not checked.

use std::path::{Path, PathBuf};

/// The layers, first to last. Modules in one layer may use each other.
///
/// - bottom: maths, random numbers, atomic writes, raster operations, meshes, SVG plots;
/// - `capture`: the capture folder and its images;
/// - `rig`: the calibrated rig record (camera, ground, lights) every later stage reads;
/// - `calib`: camera, ground and light calibration;
/// - `synth`: renders capture folders with exact truth (a generator: it may use the types of
///   the layers before it, and no stage uses it);
/// - `masks`, `recon`, `export`, `eval`: the stages in flow order;
/// - `pipeline`: the cached runner of the stages;
/// - `bench`: runs the pipeline over captures and tabulates it.
const LAYERS: &[&[&str]] = &[
    &["geom", "rng", "io", "raster", "mesh", "plot", "bvh"],
    &["capture"],
    &["ground", "rig"],
    &["calib"],
    &["synth"],
    &["masks"],
    &["recon"],
    &["export"],
    &["eval"],
    &["pipeline"],
    &["bench"],
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|layer| layer.contains(&module))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap_or_else(|e| panic!("{}: {e}", dir.display())).path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Top-level module names a `crate::` path at the start of `rest` refers to: one name, or
/// the first segment of each item of a braced group (which may span lines; `rest` runs to the
/// end of the file). Returns (name, byte offset of the name in `rest`).
fn targets(rest: &str) -> Vec<(String, usize)> {
    let ident =
        |s: &str| s.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect::<String>();
    if !rest.starts_with('{') {
        return vec![(ident(rest), 0)];
    }
    let mut out = Vec::new();
    let mut depth = 0usize;
    let mut item_start = true;
    for (i, c) in rest.char_indices() {
        match c {
            '{' => {
                depth += 1;
                item_start = depth == 1;
            }
            '}' => {
                depth -= 1;
                if depth == 0 {
                    break;
                }
            }
            ',' if depth == 1 => item_start = true,
            c if item_start && depth == 1 && (c.is_ascii_alphabetic() || c == '_') => {
                out.push((ident(&rest[i..]), i));
                item_start = false;
            }
            _ => {}
        }
    }
    out
}

/// The text with line comments blanked (kept the same length, so offsets are lines).
fn without_comments(text: &str) -> String {
    text.lines()
        .map(|l| match l.find("//") {
            Some(i) => format!("{}{}", &l[..i], " ".repeat(l.len() - i)),
            None => l.to_string(),
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn no_module_imports_a_later_one() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut problems = Vec::new();
    let mut edges = 0usize;
    for file in &files {
        let rel = file.strip_prefix(&src).unwrap_or_else(|_| panic!("{} outside src/", file.display()));
        let first = rel.components().next().map(|c| c.as_os_str().to_string_lossy().into_owned());
        let top = first.unwrap_or_default().trim_end_matches(".rs").to_string();
        if matches!(top.as_str(), "main" | "cli" | "lib") {
            continue;
        }
        let Some(from) = layer_of(&top) else {
            problems
                .push(format!("src/{}: module `{top}` is in no layer of tests/layering.rs", rel.display()));
            continue;
        };
        let text = std::fs::read_to_string(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let code = without_comments(&text);
        for (at, _) in code.match_indices("crate::") {
            // `umbra_crate::` or `$crate::` are not this crate's root.
            if code[..at]
                .chars()
                .next_back()
                .is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == '$')
            {
                continue;
            }
            let rest = &code[at + "crate::".len()..];
            for (target, offset) in targets(rest) {
                edges += 1;
                let line = code[..at + "crate::".len() + offset].matches('\n').count() + 1;
                match layer_of(&target) {
                    Some(to) if to <= from => {}
                    Some(to) => problems.push(format!(
                        "src/{}:{line}: `{top}` (layer {from}) uses `crate::{target}` (layer {to}), later in the flow",
                        rel.display()
                    )),
                    None => problems.push(format!(
                        "src/{}:{line}: `crate::{target}` is in no layer of tests/layering.rs",
                        rel.display()
                    )),
                }
            }
        }
    }
    // The parse must see the crate's edges at all (240 when this test was written).
    assert!(edges > 100, "only {edges} crate:: edges found under {}", src.display());
    assert!(problems.is_empty(), "{} layering problems:\n{}", problems.len(), problems.join("\n"));
}

#[test]
fn grouped_uses_give_every_item() {
    let t: Vec<String> =
        targets("{geom::Pose, rig::{Light, Rig},\n    capture};").into_iter().map(|t| t.0).collect();
    assert_eq!(t, ["geom", "rig", "capture"]);
    assert_eq!(targets("masks::dilate(&m)")[0].0, "masks");
}
