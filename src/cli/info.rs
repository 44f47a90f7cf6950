//! `umbra info <capture>`.

use std::path::PathBuf;

use anyhow::{bail, Result};
use umbra::capture::config::{Frame, GroundKind, LightKind, LightMethod};
use umbra::capture::Capture;

/// Arguments of `umbra info`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The capture folder.
    pub capture: PathBuf,
}

pub fn run(a: Args) -> Result<()> {
    let cap = Capture::load(&a.capture)?;
    let cfg = &cap.config;
    let (w, h) = cap.image_size;
    super::say!("capture   {}", cap.root.display());
    super::say!("images    {} light images, {w} x {h}, encoding {:?}", cap.lights.len(), cfg.encoding);
    match &cfg.board {
        Some(b) => super::say!(
            "board     {} x {} inner corners, square {} m",
            b.inner_corners[0],
            b.inner_corners[1],
            b.square
        ),
        None => super::say!("board     none (camera frame is the world frame)"),
    }
    match (&cfg.camera, cap.calib.len()) {
        (Some(c), n) => super::say!(
            "camera    given: fx {} fy {} cx {} cy {} dist {:?}{}",
            c.fx,
            c.fy,
            c.cx,
            c.cy,
            c.dist,
            if n > 0 { format!(" ({n} calib/ photos not used)") } else { String::new() }
        ),
        (None, 0) => super::say!("camera    to be calibrated, but calib/ is empty"),
        (None, n) => super::say!("camera    to be calibrated from {n} calibration photos in calib/"),
    }
    let kind = match cfg.lights.kind {
        LightKind::Point => "point",
        LightKind::Directional => "directional",
    };
    let lights = match cfg.lights.method {
        LightMethod::Given => {
            format!("given ({} frame)", if cfg.lights.frame == Frame::Camera { "camera" } else { "board" })
        }
        LightMethod::Pins => format!(
            "to be calibrated from pins: {} pins, {} lightcal/ images",
            cfg.lights.pins.len(),
            cap.lightcal.len()
        ),
        LightMethod::Shading => "to be calibrated from shading on the board".into(),
        LightMethod::Spheres => "to be calibrated from mirror spheres".into(),
    };
    super::say!("lights    {} {kind} lights, {lights}", cap.light_count());
    if let Some(groups) = &cap.groups {
        let listed: Vec<String> = cap
            .lights
            .iter()
            .zip(groups)
            .map(|(im, g)| {
                let names: Vec<&str> = g.iter().map(|&j| cap.light_names[j].as_str()).collect();
                format!("{} = {}", im.name, names.join(" + "))
            })
            .collect();
        super::say!("groups    {} photos lit by several lights: {}", groups.len(), listed.join(", "));
    }
    let ground = match (cfg.ground.kind, cfg.ground.r.is_some(), &cap.ground) {
        (GroundKind::None, _, _) => "none (everything seen is reconstructed)".to_string(),
        (GroundKind::Board, true, _) => "board plane, pose given".to_string(),
        (GroundKind::Board, false, Some(p)) => format!("board plane, pose from {}", p.display()),
        (GroundKind::Board, false, None) => "board plane, pose from corners visible in lights/".to_string(),
        (kind @ (GroundKind::Mesh | GroundKind::Depth), _, _) => format!(
            "known {} {}, board pose {}",
            if kind == GroundKind::Mesh { "mesh" } else { "depth map" },
            cfg.ground.file.as_ref().map_or("?".into(), |f| cap.root.join(f).display().to_string()),
            if cfg.ground.r.is_some() { "given" } else { "from the board photo" }
        ),
    };
    super::say!("ground    {ground}");
    let masks = if cap.masks.is_empty() {
        "to be thresholded".to_string()
    } else {
        format!("given ({})", cap.masks.len())
    };
    super::say!("masks     {masks}");
    let mut extra = Vec::new();
    for (name, p) in [("dark", &cap.dark), ("scene", &cap.scene), ("object_mask", &cap.object_mask)] {
        if p.is_some() {
            extra.push(name);
        }
    }
    super::say!("extras    {}", if extra.is_empty() { "none".into() } else { extra.join(", ") });
    match &cfg.object {
        Some(o) => super::say!("object    bound centre {:?} radius {} m", o.center, o.radius),
        None => super::say!("object    no bound given (derived from the shadows)"),
    }
    let gt = &cap.gt;
    if gt.any() {
        let mut parts = Vec::new();
        for (name, p) in [
            ("truth.json", &gt.truth),
            ("depth", &gt.depth),
            ("normal", &gt.normal),
            ("mask", &gt.mask),
            ("mesh", &gt.mesh),
        ] {
            if p.is_some() {
                parts.push(name.to_string());
            }
        }
        if !gt.shadows.is_empty() {
            parts.push(format!("{} shadow masks", gt.shadows.len()));
        }
        super::say!("truth     {}", parts.join(", "));
    } else {
        super::say!("truth     none");
    }
    let mut problems: Vec<String> = cap.verify_images().iter().map(|e| e.to_string()).collect();
    if let Err(e) = cap.ground_truth() {
        problems.push(e.to_string());
    }
    if cfg.camera.is_none() && cap.calib.is_empty() {
        problems.push("no [camera] and no calib/ photos: the intrinsics cannot be found".into());
    }
    if cfg.lights.method == LightMethod::Pins && (cfg.lights.pins.is_empty() || cap.lightcal.is_empty()) {
        problems.push("[lights] method = \"pins\" needs [[lights.pins]] and lightcal/ images".into());
    }
    problems.sort();
    if problems.is_empty() {
        super::say!("problems  none");
        Ok(())
    } else {
        super::say!("problems  {}", problems.len());
        for p in &problems {
            super::say!("  - {p}");
        }
        bail!("{} problem(s) in {}; first: {}", problems.len(), cap.root.display(), problems[0])
    }
}
