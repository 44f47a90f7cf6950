//! The masks part of the report: the contact sheet of every light's photo with its shadow
//! tinted (written by the mask stage as `masks_overlay.png`) and, with ground truth, each
//! light's agreement with the true shadow (`metrics.json` `shadow.per_light`).

use std::fmt::Write as _;
use std::path::Path;

use super::{err, esc, file_uri, to_display, ReportError};
use crate::capture::Capture;
use crate::pipeline::MaskSet;

/// The contact sheet of every light's photo with its shadow tinted red, 4 per row, thumbnails
/// at most 160 px wide. Returns (width, height, RGB).
pub fn overlay_sheet(cap: &Capture, m: &MaskSet) -> Result<(u32, u32, Vec<u8>), ReportError> {
    use rayon::prelude::*;
    let (w, h) = (m.width as usize, m.height as usize);
    let k = w.div_ceil(160).max(1);
    let (tw, th) = (w / k, h / k);
    let thumbs: Vec<Vec<u8>> = cap
        .lights
        .par_iter()
        .zip(&m.masks)
        .map(|(l, mask)| {
            let img = cap.load_grey(&l.path).map_err(|e| err(&l.path, e))?;
            if img.data.len() != w * h {
                return Err(err(&l.path, "size differs from the masks"));
            }
            let mut rgb = vec![0u8; tw * th * 3];
            for y in 0..th {
                for x in 0..tw {
                    let (mut v, mut s) = (0.0f32, 0.0f32);
                    for dy in 0..k {
                        for dx in 0..k {
                            let p = (y * k + dy) * w + x * k + dx;
                            v += img.data[p];
                            s += mask[p];
                        }
                    }
                    let n = (k * k) as f32;
                    let g = to_display(v / n) as f32;
                    let shadow = 1.0 - (s / n).clamp(0.0, 1.0);
                    let px = [
                        g * (1.0 - 0.5 * shadow) + 255.0 * 0.5 * shadow,
                        g * (1.0 - 0.6 * shadow),
                        g * (1.0 - 0.6 * shadow),
                    ];
                    rgb[3 * (y * tw + x)..3 * (y * tw + x) + 3].copy_from_slice(&px.map(|c| c.round() as u8));
                }
            }
            Ok(rgb)
        })
        .collect::<Result<_, _>>()?;
    let cols = thumbs.len().clamp(1, 4);
    let rows = thumbs.len().div_ceil(cols).max(1);
    let gap = 4;
    let (sw, sh) = (cols * (tw + gap) + gap, rows * (th + gap) + gap);
    let mut sheet = vec![255u8; sw * sh * 3];
    for (i, t) in thumbs.iter().enumerate() {
        let (ox, oy) = (gap + (i % cols) * (tw + gap), gap + (i / cols) * (th + gap));
        for y in 0..th {
            let d = 3 * ((oy + y) * sw + ox);
            sheet[d..d + 3 * tw].copy_from_slice(&t[3 * y * tw..3 * (y + 1) * tw]);
        }
    }
    Ok((sw as u32, sh as u32, sheet))
}

/// The masks section: the overlay sheet and, when `metrics` holds them, the per-light
/// agreements (worst first, as a bar each).
pub(super) fn section(out: &Path, metrics: Option<&serde_json::Value>) -> String {
    let mut h = String::from("<h2 id='masks'>Shadow masks</h2>");
    if let Some(uri) = file_uri(&out.join("masks_overlay.png")) {
        let _ = write!(
            h,
            r#"<figure><img class="sheet" src="{uri}" alt="masks over the photos"><figcaption>each light's photo with its shadow mask tinted red (lights/ order, left to right, top to bottom)</figcaption></figure>"#
        );
    }
    let per_light: Vec<(String, f64, f64)> = metrics
        .and_then(|m| m["shadow"]["per_light"].as_array())
        .into_iter()
        .flatten()
        .filter_map(|r| Some((r[0].as_str()?.to_string(), r[1].as_f64()?, r[2].as_f64()?)))
        .collect();
    if !per_light.is_empty() {
        let worst = per_light.iter().map(|r| r.1).fold(1.0, f64::min);
        let _ = write!(
            h,
            "<h3>Agreement with the true shadows, per light</h3><p>Fraction of pixels whose shadow/lit label matches gt/shadow/; worst light {:.2} %. \
             <i>off edges</i>: pixels more than 1 px from a true shadow edge.</p><table class='num'><tr><th>light</th><th>agreement</th><th>off edges</th><th></th></tr>",
            100.0 * worst
        );
        for (name, all, off) in &per_light {
            // The bar spans 95 % to 100 %, where every light of the fixtures lies.
            let w = ((all - 0.95) / 0.05).clamp(0.0, 1.0) * 160.0;
            let _ = write!(
                h,
                r#"<tr><td>{}</td><td>{:.2} %</td><td>{:.2} %</td><td><div class="bar" style="width:{w:.0}px"></div></td></tr>"#,
                esc(name),
                100.0 * all,
                100.0 * off
            );
        }
        h += "</table><p class='small'>bar: 95 % (empty) to 100 % (full)</p>";
    }
    h
}
