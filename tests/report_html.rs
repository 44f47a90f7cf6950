//! `report.html` of a draft run of fixtures/chair, read as a browser would: every embedded
//! image decodes, nothing is fetched from the network, the viewer's mesh data is there and
//! complete, the board detections and the lights' sigmas are shown, no text says a stage that
//! exists is missing, and the page stays under 3 MB; and `calibration.html` of `umbra
//! calibrate`, the same checks on the calibration part alone.

use std::process::Command;

mod common;
use common::fixture;

/// Decodes standard base64 (RFC 4648, padded); `None` on a character outside the alphabet.
fn unbase64(s: &str) -> Option<Vec<u8>> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => Some(c - b'A'),
        b'a'..=b'z' => Some(c - b'a' + 26),
        b'0'..=b'9' => Some(c - b'0' + 52),
        b'+' => Some(62),
        b'/' => Some(63),
        _ => None,
    };
    let s = s.trim().trim_end_matches('=').as_bytes();
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0);
    for &c in s {
        acc = acc << 6 | val(c)? as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    Some(out)
}

/// The value of every `attr="..."` in `html`.
fn attr_values<'a>(html: &'a str, attr: &str) -> Vec<&'a str> {
    let key = format!(" {attr}=\"");
    html.match_indices(&key)
        .filter_map(|(i, _)| {
            let rest = &html[i + key.len()..];
            rest.find('"').map(|j| &rest[..j])
        })
        .collect()
}

/// Asserts that `html` loads nothing from the network (every src and href a data: URI or a
/// fragment, no URL anywhere) and that every embedded image decodes; returns their number.
fn assert_offline_with_images(html: &str) -> usize {
    for attr in ["src", "href"] {
        for v in attr_values(html, attr) {
            assert!(v.starts_with("data:") || v.starts_with('#'), "{attr}=\"{}...\"", &v[..v.len().min(60)]);
        }
    }
    // Nor from a stylesheet or a script: no URL at all.
    assert!(!html.contains("http://") && !html.contains("https://"), "a URL in the page");
    let images: Vec<&str> =
        attr_values(html, "src").into_iter().filter(|v| v.starts_with("data:image/")).collect();
    for uri in &images {
        let b64 = uri.split_once(";base64,").expect("base64 data URI").1;
        let data = unbase64(b64).expect("valid base64");
        let img = image::load_from_memory(&data).expect("an image that decodes");
        assert!(img.width() > 0 && img.height() > 0);
    }
    images.len()
}

/// The board detections: one SVG per calib/ view (fixtures/chair has 12, all drawn), each with
/// one residual arrow per corner (9 x 6 = 54) and a scale arrow; the magnification stated.
fn assert_board_views(html: &str) {
    let at = html.find("<h3>Board detections</h3>").expect("the board detections");
    let part = &html[at..at + html[at..].find("<h3>The rig</h3>").expect("the rig after them")];
    assert_eq!(part.matches("<svg").count(), 12, "one drawing per calib/ view");
    // 54 corner arrows and the scale arrow per view.
    assert_eq!(part.matches("marker-end=").count(), 12 * 55);
    assert!(part.contains("magnified ") && part.contains(" px of residual"), "the arrows' scale");
}

#[test]
fn calibrate_writes_a_whole_offline_calibration_page() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["calibrate", "-q", "-o"])
        .arg(&out)
        .arg(fixture("chair"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let html = std::fs::read_to_string(out.join("calibration.html")).unwrap();
    // The ground image with its corner residuals (calib/board_corners.png).
    assert_eq!(assert_offline_with_images(&html), 1);
    assert!(
        html.contains("id='calibration'") && html.contains("<summary>Lights (16"),
        "the calibration section"
    );
    assert_board_views(&html);
    // No stale text.
    let lower = html.to_lowercase();
    for stale in ["not available", "until the", "not implemented", "lands"] {
        assert!(!lower.contains(stale), "the page says `{stale}`");
    }
}

#[test]
fn report_of_a_draft_run_is_whole_and_offline() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["run", "--quality", "draft", "-q", "-o"])
        .arg(&out)
        .arg(fixture("chair"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(out.join("report.html")).unwrap();
    // 0.76 MB measured (mesh 0.30 MB of base64, mask sheet 0.33 MB); the bound is 3 MB.
    assert!(bytes.len() < 3_000_000, "report.html is {} bytes", bytes.len());
    let html = String::from_utf8(bytes).unwrap();

    // Nothing from the network; every embedded image decodes; the page has at least the
    // photo, depth, normals, two error maps, the mask sheet and the mesh's still picture.
    let images = assert_offline_with_images(&html);
    assert!(images >= 7, "{images} images");

    // The viewer's mesh: as many bytes as its attributes say (u16 positions padded to 4
    // bytes, u32 indices), every index in range.
    let start = html.find("id=\"mesh-data\"").expect("mesh data block");
    let tag_end = start + html[start..].find('>').unwrap();
    let tag = &html[start..tag_end];
    let num = |name: &str| -> usize { attr_values(tag, name)[0].parse().unwrap() };
    let (nv, nt) = (num("data-vertices"), num("data-triangles"));
    let body_end = tag_end + html[tag_end..].find("</script>").unwrap();
    let data = unbase64(&html[tag_end + 1..body_end]).expect("mesh base64");
    let off = (6 * nv).div_ceil(4) * 4;
    assert_eq!(data.len(), off + 12 * nt);
    assert!(nt > 1000, "{nt} triangles");
    let max_index =
        data[off..].chunks(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).max().unwrap();
    assert!((max_index as usize) < nv);
    assert!(html.contains("getContext('webgl'"), "the viewer's script");

    // Result first: the headline errors come before the warnings and the calibration.
    let pos = |s: &str| html.find(s).unwrap_or_else(|| panic!("no `{s}`"));
    assert!(pos("class='cards'") < pos("id='warnings'"));
    assert!(pos("id=\"mesh-view\"") < pos("id='calibration'"));

    assert_board_views(&html);

    // Each light with its sigma: calibration.json keeps the rig calibration's, and the
    // report's light table shows them (position sigma in mm, as printed there).
    let cal: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("calibration.json")).unwrap()).unwrap();
    let lights = cal["lights"].as_array().expect("lights in calibration.json");
    assert_eq!(lights.len(), 16);
    let table = &html[html.find("<summary>Lights (").expect("the lights table")..];
    for (i, l) in lights.iter().enumerate() {
        let sigma_m = l["sigma_m"].as_f64().unwrap_or_else(|| panic!("light {i}: no sigma_m"));
        assert!(sigma_m > 0.0 && sigma_m < 0.05, "light {i}: sigma {sigma_m} m");
        let row = format!("<tr><td>{i:03}</td>");
        let at = table.find(&row).unwrap_or_else(|| panic!("no row for light {i:03}"));
        let row_end = at + table[at..].find("</tr>").unwrap();
        let cell = format!("<td>{:.1} mm (", sigma_m * 1e3);
        assert!(table[at..row_end].contains(&cell), "light {i:03}: no `{cell}` in its row");
    }

    // The carved hull beside the result: metrics.json scores it, the headline shows it, and
    // the optimisation beats it (on the default preset's chair the hull's normal MAE is
    // 32.9 deg against 8.2; the draft's margin is smaller but the order holds).
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let (ours, hull) =
        (metrics["normal"]["mae_deg"].as_f64().unwrap(), metrics["hull"]["normal"]["mae_deg"].as_f64());
    let hull = hull.expect("metrics.json scores the carved hull");
    assert!(ours < hull, "normal MAE {ours} deg, carved hull {hull} deg");
    assert!(html.contains("carved hull"), "the headline shows the hull's errors");
    assert!(!out.join(".hull-eval").exists(), "the hull's scratch folder is removed");

    // The error against time: metrics.json's series runs from the hull to the result through
    // the snapshots (draft: the end of level 0 at step 30 and step 50), and its last point is
    // the result's own score.
    let series = metrics["error_vs_time"].as_array().expect("metrics.json error_vs_time");
    let labels: Vec<&str> = series.iter().map(|p| p["label"].as_str().unwrap()).collect();
    assert_eq!(labels, ["hull", "snapshot", "snapshot", "final"]);
    let steps: Vec<u64> = series.iter().map(|p| p["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, [0, 30, 50, 60]);
    let secs: Vec<f64> = series.iter().map(|p| p["secs"].as_f64().unwrap()).collect();
    assert!(secs.windows(2).all(|w| w[0] <= w[1]), "time runs forward: {secs:?}");
    let last = series.last().unwrap();
    assert_eq!(last["normal_deg"].as_f64(), Some(ours));
    assert_eq!(last["depth_l1_mm"].as_f64(), metrics["depth"]["l1"]["l1_m"].as_f64().map(|m| m * 1e3));
    for p in series {
        let deg = p["normal_deg"].as_f64().expect("every point has a normal MAE");
        assert!(deg > 0.0 && deg < 90.0, "{p}");
    }
    let dir = out.join("recon_snapshots");
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("index.json")).unwrap()).unwrap();
    assert_eq!(index["snapshots"].as_array().map(Vec::len), Some(2));

    // ... and the report draws it: one panel per metric, a point per entry, well-formed SVG.
    let at = html.find("<div id='recon-error'>").expect("the error-against-time plot");
    let plot = &html[at..at + html[at..].find("</svg>").expect("the plot's end") + "</svg>".len()];
    assert!(pos("id='recon'") < at, "in the reconstruction section");
    assert_eq!(plot.matches("<polyline").count(), 3, "normal MAE, depth L1, missing");
    assert_eq!(plot.matches("<circle").count(), 3 * series.len());
    assert_balanced_svg(&plot[plot.find("<svg").unwrap()..]);

    // No stale text, no doubled light names.
    let lower = html.to_lowercase();
    for stale in ["not available", "until the", "not implemented", "lands", "0 000", "1 001"] {
        assert!(!lower.contains(stale), "the report says `{stale}`");
    }

    // The snapshots are the cached reconstruction's outputs: a rerun evaluation scores them
    // again to the same series.
    let o = Command::new(env!("CARGO_BIN_EXE_umbra"))
        .args(["run", "--quality", "draft", "--rerun", "evaluation", "--json", "-q", "-o"])
        .arg(&out)
        .arg(fixture("chair"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).expect("the --json summary");
    let status = |name: &str| {
        let stages = summary["stages"].as_array().unwrap();
        stages.iter().find(|s| s["stage"] == name).unwrap()["status"].as_str().unwrap().to_string()
    };
    assert_eq!((status("reconstruction"), status("evaluation")), ("cached".into(), "ran".into()));
    let again: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(again["error_vs_time"], metrics["error_vs_time"]);
}

/// Asserts that `svg` is one `<svg>` element whose tags open and close in order (what an XML
/// parser needs of it: no text with a bare `<` or `&`, every element closed).
fn assert_balanced_svg(svg: &str) {
    let mut stack: Vec<String> = Vec::new();
    let mut rest = svg;
    let mut first = true;
    while let Some(i) = rest.find('<') {
        let text = &rest[..i];
        assert!(!text.contains('>'), "a stray `>` in `{text}`");
        for (j, _) in text.match_indices('&') {
            let ent = &text[j..];
            assert!(
                ["&amp;", "&lt;", "&gt;", "&quot;"].iter().any(|e| ent.starts_with(e)),
                "a bare & in `{text}`"
            );
        }
        let end = rest[i..].find('>').expect("an unclosed tag") + i;
        let tag = &rest[i + 1..end];
        let name: String =
            tag.trim_start_matches('/').chars().take_while(|c| c.is_ascii_alphanumeric()).collect();
        if first {
            assert_eq!(name, "svg", "the plot starts with <svg>");
            first = false;
        }
        if tag.starts_with('/') {
            assert_eq!(stack.pop().as_deref(), Some(name.as_str()), "</{name}> closes another element");
            if stack.is_empty() {
                assert!(rest[end + 1..].trim().is_empty(), "content after </svg>");
                return;
            }
        } else if !tag.ends_with('/') {
            stack.push(name);
        }
        rest = &rest[end + 1..];
    }
    panic!("the svg is not closed: {stack:?} open");
}
