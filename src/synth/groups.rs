//! Light groups from a one-light capture: each new `lights/` photo is the linear sum of
//! several one-light photos, as if their lamps were lit together (`umbra synth --groups K`).
//!
//! With `N` lights and `K` per photo there are `G = N / K` photos; photo `i` holds the lights
//! `i, i + G, i + 2G, ...` (lights apart in the capture order, so lamps apart on the rig, whose
//! shadows fall apart and whose irradiance differs). In linear light, with `D` the dark frame
//! (room light alone, present in every photo):
//!
//! ```text
//! P_i = D + sum_{j in group i} (L_j - D)        (D = 0 without dark.<ext>)
//! ```
//!
//! encoded back as the capture's 8- or 16-bit sRGB, clipped at white (the number of clipped
//! pixels is returned). `lightcal/` keeps one photo per light (calibration is per light),
//! `gt/shadow/` stays per light, and `capture.toml` gets `[lights] groups`.

use std::path::Path;

use rayon::prelude::*;

use super::SynthError;
use crate::capture::image_io::{linear_to_srgb, write_png16_best, write_png8_best};
use crate::capture::Capture;

/// What [`group_lights`] made.
#[derive(Clone, Debug, PartialEq)]
pub struct Grouped {
    /// Per new photo, its lights.
    pub groups: Vec<Vec<usize>>,
    /// Samples clipped at white over all new photos.
    pub clipped: usize,
}

/// The groups of `n` lights, `k` per photo: photo `i` holds `i, i + n/k, ...`.
pub fn interleaved_groups(n: usize, k: usize) -> Result<Vec<Vec<usize>>, SynthError> {
    if k == 0 || !n.is_multiple_of(k) {
        return Err(SynthError::Invalid(format!(
            "--groups {k}: the {n} lights must split into groups of {k} (n divisible by k, k >= 1)"
        )));
    }
    let g = n / k;
    Ok((0..g).map(|i| (0..k).map(|m| i + m * g).collect()).collect())
}

/// Replaces the one-light `lights/` photos of the capture in `dir` by grouped photos, `k`
/// lights each (see the module doc), written with `bits` bits per sample.
pub fn group_lights(dir: &Path, k: usize, bits: u8) -> Result<Grouped, SynthError> {
    let bad = |e: crate::capture::CaptureError| SynthError::Invalid(e.to_string());
    let cap = Capture::load(dir).map_err(bad)?;
    if cap.groups.is_some() {
        return Err(SynthError::Invalid(format!("{}: already has [lights] groups", dir.display())));
    }
    let groups = interleaved_groups(cap.lights.len(), k)?;
    let dark = cap.dark.as_ref().map(|p| cap.load_image(p)).transpose().map_err(bad)?;
    let photos: Vec<_> =
        cap.lights.par_iter().map(|l| cap.load_image(&l.path)).collect::<Result<_, _>>().map_err(bad)?;
    let max = if bits == 16 { 65535.0 } else { 255.0 };
    let lights_dir = dir.join("lights");
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| SynthError::Io { path, source }
    };
    let mut clipped = 0usize;
    let mut written = Vec::new();
    for (i, grp) in groups.iter().enumerate() {
        let first = &photos[grp[0]];
        let mut sum: Vec<f32> = match &dark {
            Some(d) => d.data.clone(),
            None => vec![0.0; first.data.len()],
        };
        for &j in grp {
            for (k, (s, &v)) in sum.iter_mut().zip(&photos[j].data).enumerate() {
                *s += v - dark.as_ref().map_or(0.0, |d| d.data[k]);
            }
        }
        clipped += sum.iter().filter(|&&v| v > 1.0).count();
        let code = |v: f32| (max * linear_to_srgb(v.clamp(0.0, 1.0))).round();
        let path = lights_dir.join(format!("g{i:03}.png"));
        if bits == 16 {
            let data: Vec<u16> = sum.iter().map(|&v| code(v) as u16).collect();
            write_png16_best(&path, first.width, first.height, first.channels, &data).map_err(io(&path))?;
        } else {
            let data: Vec<u8> = sum.iter().map(|&v| code(v) as u8).collect();
            write_png8_best(&path, first.width, first.height, first.channels, &data).map_err(io(&path))?;
        }
        written.push(path);
    }
    for l in &cap.lights {
        if !written.contains(&l.path) {
            std::fs::remove_file(&l.path).map_err(io(&l.path))?;
        }
    }
    let mut cfg = cap.config.clone();
    cfg.lights.groups = Some(groups.clone());
    let toml = dir.join("capture.toml");
    crate::io::write_atomic(&toml, cfg.to_toml().as_bytes()).map_err(io(&toml))?;
    Ok(Grouped { groups, clipped })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interleaved_groups_cover_every_light_once() {
        assert_eq!(interleaved_groups(6, 2).unwrap(), vec![vec![0, 3], vec![1, 4], vec![2, 5]]);
        assert_eq!(interleaved_groups(4, 1).unwrap(), vec![vec![0], vec![1], vec![2], vec![3]]);
        assert!(interleaved_groups(5, 2).is_err());
        assert!(interleaved_groups(4, 0).is_err());
    }
}
