//! Capture folders: finding, validating and decoding what a rig capture holds.
//!
//! The format is specified in `docs/capture-format.md`; this module is its implementation.
//! [`Capture::load`] reads `capture.toml`, lists the image folders in natural order and checks
//! everything that can be checked from headers (sizes, names, counts). Pixels are decoded on
//! demand by [`Capture::load_image`], whose errors name the file; [`Capture::verify_images`]
//! decodes every image once (what `umbra info` does).

pub mod config;
pub mod image_io;
pub mod silhouette;
pub mod truth;

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use thiserror::Error;

pub use config::CaptureConfig;
pub use image_io::ImageF32;
pub use truth::GroundTruth;

use crate::geom::natural_cmp;

/// Everything that can be wrong with a capture folder. Each message names the file.
#[derive(Debug, Error)]
pub enum CaptureError {
    /// `capture.toml` does not exist.
    #[error("{}: not found (a capture folder needs a capture.toml; see docs/capture-format.md)", path.display())]
    MissingToml {
        /// Expected location.
        path: PathBuf,
    },
    /// TOML syntax or schema error (unknown key, wrong type).
    #[error("{}:{line}:{col}: {msg}", path.display())]
    Toml {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        col: usize,
        /// What the parser said.
        msg: String,
    },
    /// A setting that parses but cannot be right.
    #[error("{}: {msg}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// `lights/` missing or without images.
    #[error("{}: {msg}", dir.display())]
    NoLights {
        /// The folder.
        dir: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// Two images of the fixed view with different sizes.
    #[error("{} is {}x{} but {} is {}x{}: all fixed-view images must have one size", a.display(), a_size.0, a_size.1, b.display(), b_size.0, b_size.1)]
    SizeMismatch {
        /// First file.
        a: PathBuf,
        /// Its size.
        a_size: (u32, u32),
        /// Second file.
        b: PathBuf,
        /// Its size.
        b_size: (u32, u32),
    },
    /// An image that cannot be decoded.
    #[error("{}: cannot read image: {msg}", path.display())]
    Image {
        /// The file.
        path: PathBuf,
        /// Decoder message.
        msg: String,
    },
    /// File names in two folders that should match but do not.
    #[error("{}: {msg}", dir.display())]
    NameMismatch {
        /// The folder whose names are wrong.
        dir: PathBuf,
        /// Which names.
        msg: String,
    },
    /// An I/O error on a file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Image extensions a capture may use (lower case).
pub const IMAGE_EXTENSIONS: [&str; 6] = ["png", "jpg", "jpeg", "tif", "tiff", "exr"];

/// One image of a folder: its stem (the light's name) and its path.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedImage {
    /// File name without extension.
    pub name: String,
    /// Full path.
    pub path: PathBuf,
}

/// Paths of the optional ground truth under `gt/`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GroundTruthFiles {
    /// `gt/truth.json`.
    pub truth: Option<PathBuf>,
    /// `gt/depth.exr`.
    pub depth: Option<PathBuf>,
    /// `gt/normal.exr`.
    pub normal: Option<PathBuf>,
    /// `gt/mask.png`.
    pub mask: Option<PathBuf>,
    /// `gt/mesh.obj`.
    pub mesh: Option<PathBuf>,
    /// `gt/shadow/<name>.png`, named as `lights/`.
    pub shadows: Vec<NamedImage>,
}

impl GroundTruthFiles {
    /// True when any ground-truth file exists.
    pub fn any(&self) -> bool {
        self.truth.is_some()
            || self.depth.is_some()
            || self.normal.is_some()
            || self.mask.is_some()
            || self.mesh.is_some()
            || !self.shadows.is_empty()
    }
}

/// Stem of the optional `lightcal/spheres.<ext>` (`method = "spheres"`): the spheres under
/// ambient light, for their outlines.
pub const SPHERES_IMAGE_STEM: &str = "spheres";

/// A validated capture folder. Holds paths, not pixels.
#[derive(Clone, Debug)]
pub struct Capture {
    /// The folder.
    pub root: PathBuf,
    /// Parsed and checked `capture.toml`.
    pub config: CaptureConfig,
    /// `lights/`, natural order: light i is `lights[i]`.
    pub lights: Vec<NamedImage>,
    /// `lightcal/`, one photo per light: the names of `lights/` (in their order), or with
    /// `groups` any names, natural order (empty when absent).
    pub lightcal: Vec<NamedImage>,
    /// Per light, its name: the `lights/` stems, or with `groups` the `lightcal/` stems (else
    /// `light000`, `light001`, ...). `masks/` and `gt/shadow/` hold these names.
    pub light_names: Vec<String>,
    /// Per `lights/` photo, the lights lit together in it (`[lights] groups`, checked); `None`:
    /// one light per photo, light `i` in photo `i`.
    pub groups: Option<Vec<Vec<usize>>>,
    /// `calib/` checkerboard photos, natural order.
    pub calib: Vec<NamedImage>,
    /// `masks/`, one per light, named as [`Capture::light_names`] (empty when absent).
    pub masks: Vec<NamedImage>,
    /// `ground.<ext>`.
    pub ground: Option<PathBuf>,
    /// `scene.<ext>`.
    pub scene: Option<PathBuf>,
    /// `dark.<ext>`.
    pub dark: Option<PathBuf>,
    /// `object_mask.png`.
    pub object_mask: Option<PathBuf>,
    /// Ground truth.
    pub gt: GroundTruthFiles,
    /// Width and height of the fixed view.
    pub image_size: (u32, u32),
    /// Width and height of the `calib/` photos (they may differ from the fixed view only if
    /// the same camera wrote both at one size, which is checked).
    pub calib_size: Option<(u32, u32)>,
}

fn is_image(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// Images directly in `dir`, natural order of their file names. `Ok(None)` when `dir` is absent.
pub fn list_images(dir: &Path) -> Result<Option<Vec<NamedImage>>, CaptureError> {
    if !dir.is_dir() {
        return Ok(None);
    }
    let rd = std::fs::read_dir(dir).map_err(|source| CaptureError::Io { path: dir.to_path_buf(), source })?;
    let mut out = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|source| CaptureError::Io { path: dir.to_path_buf(), source })?;
        let path = entry.path();
        let hidden = path.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with('.'));
        if path.is_file() && is_image(&path) && !hidden {
            let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            out.push(NamedImage { name, path });
        }
    }
    out.sort_by(|a, b| {
        let fa = a.path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
        let fb = b.path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
        natural_cmp(&fa, &fb)
    });
    Ok(Some(out))
}

/// `<root>/<stem>.<ext>` for the first image extension that exists.
fn find_single(root: &Path, stem: &str) -> Option<PathBuf> {
    let rd = std::fs::read_dir(root).ok()?;
    let mut found: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && is_image(p) && p.file_stem().is_some_and(|s| s == stem))
        .collect();
    found.sort();
    found.into_iter().next()
}

/// Checks that `other` holds exactly the names of `lights` (same set; order follows lights).
fn check_same_names(
    dir: &Path,
    other: &[NamedImage],
    lights: &[NamedImage],
) -> Result<Vec<NamedImage>, CaptureError> {
    let mut ordered = Vec::with_capacity(lights.len());
    let mut missing = Vec::new();
    for l in lights {
        match other.iter().find(|o| o.name == l.name) {
            Some(o) => ordered.push(o.clone()),
            None => missing.push(l.name.clone()),
        }
    }
    let extra: Vec<String> =
        other.iter().filter(|o| !lights.iter().any(|l| l.name == o.name)).map(|o| o.name.clone()).collect();
    if !missing.is_empty() || !extra.is_empty() {
        let mut msg = String::from("names must match lights/ one to one:");
        if !missing.is_empty() {
            msg += &format!(" missing {}", missing.join(", "));
        }
        if !extra.is_empty() {
            msg += &format!(
                "{} not in lights/: {}",
                if missing.is_empty() { "" } else { ";" },
                extra.join(", ")
            );
        }
        return Err(CaptureError::NameMismatch { dir: dir.to_path_buf(), msg });
    }
    Ok(ordered)
}

impl Capture {
    /// Loads and validates a capture folder (headers only; pixels are decoded on demand).
    pub fn load(root: &Path) -> Result<Self, CaptureError> {
        let toml_path = root.join("capture.toml");
        if !toml_path.is_file() {
            return Err(CaptureError::MissingToml { path: toml_path });
        }
        let text = std::fs::read_to_string(&toml_path)
            .map_err(|source| CaptureError::Io { path: toml_path.clone(), source })?;
        let config = CaptureConfig::parse(&text, &toml_path)?;

        let lights_dir = root.join("lights");
        let lights = match list_images(&lights_dir)? {
            None => {
                return Err(CaptureError::NoLights {
                    dir: lights_dir,
                    msg: "folder not found: a capture needs lights/ with one image per light setting".into(),
                })
            }
            Some(v) if v.is_empty() => {
                return Err(CaptureError::NoLights {
                    dir: lights_dir,
                    msg: format!("holds no images (extensions: {})", IMAGE_EXTENSIONS.join(", ")),
                })
            }
            Some(v) => v,
        };
        let toml_err = |msg: String| CaptureError::Invalid { path: toml_path.clone(), msg };
        let mut lightcal_listed = list_images(&root.join("lightcal"))?;
        if config.lights.method == config::LightMethod::Spheres {
            // The ambient photo of the spheres is not a light's photo.
            lightcal_listed.iter_mut().for_each(|v| v.retain(|im| im.name != SPHERES_IMAGE_STEM));
        }
        let given = match config.lights.kind {
            config::LightKind::Point => {
                config.lights.positions.as_ref().map(|p| (p.len(), "positions", "position"))
            }
            config::LightKind::Directional => {
                config.lights.directions.as_ref().map(|d| (d.len(), "directions", "direction"))
            }
        };
        let (lightcal, light_names) = match &config.lights.groups {
            None => {
                let lightcal = match lightcal_listed {
                    Some(v) => check_same_names(&root.join("lightcal"), &v, &lights)?,
                    None => Vec::new(),
                };
                (lightcal, lights.iter().map(|l| l.name.clone()).collect::<Vec<_>>())
            }
            Some(groups) => {
                let lightcal = lightcal_listed.unwrap_or_default();
                // The lights are the given ones when given, else the lightcal/ photos.
                let count = if config.lights.method == config::LightMethod::Given {
                    given.map_or(0, |g| g.0)
                } else if !lightcal.is_empty() {
                    lightcal.len()
                } else {
                    return Err(toml_err(format!(
                        "[lights] groups with method = \"{}\" needs lightcal/ with one photo per light (the lights/ photos are lit by several)",
                        format!("{:?}", config.lights.method).to_lowercase()
                    )));
                };
                if groups.len() != lights.len() {
                    return Err(toml_err(format!(
                        "[lights] groups has {} groups but lights/ has {} images (one group per image)",
                        groups.len(),
                        lights.len()
                    )));
                }
                config::check_groups(groups, Some(count)).map_err(&toml_err)?;
                if !lightcal.is_empty() && lightcal.len() != count {
                    return Err(CaptureError::NameMismatch {
                        dir: root.join("lightcal"),
                        msg: format!(
                            "holds {} photos for {count} lights (one photo per light)",
                            lightcal.len()
                        ),
                    });
                }
                let names = if lightcal.is_empty() {
                    (0..count).map(|j| format!("light{j:03}")).collect()
                } else {
                    lightcal.iter().map(|l| l.name.clone()).collect()
                };
                (lightcal, names)
            }
        };
        // masks/ and gt/shadow/ are per light.
        let per_light: Vec<NamedImage> = match &config.lights.groups {
            None => lights.clone(),
            Some(_) => {
                light_names.iter().map(|n| NamedImage { name: n.clone(), path: PathBuf::new() }).collect()
            }
        };
        let masks = match list_images(&root.join("masks"))? {
            Some(v) if !v.is_empty() => check_same_names(&root.join("masks"), &v, &per_light)?,
            _ => Vec::new(),
        };
        let calib = list_images(&root.join("calib"))?.unwrap_or_default();

        let n = light_names.len();
        if let Some((count, key, one)) = given {
            if count != n {
                let what = if config.lights.groups.is_some() {
                    format!("the groups name {n} lights (one {one} per light)")
                } else {
                    format!("lights/ has {n} images (one {one} per image)")
                };
                return Err(toml_err(format!("[lights] {key} has {count} entries but {what}")));
            }
        }

        let gt_dir = root.join("gt");
        let existing = |p: PathBuf| p.is_file().then_some(p);
        let gt = GroundTruthFiles {
            truth: existing(gt_dir.join("truth.json")),
            depth: existing(gt_dir.join("depth.exr")),
            normal: existing(gt_dir.join("normal.exr")),
            mask: existing(gt_dir.join("mask.png")),
            mesh: existing(gt_dir.join("mesh.obj")),
            shadows: match list_images(&gt_dir.join("shadow"))? {
                Some(v) if !v.is_empty() => check_same_names(&gt_dir.join("shadow"), &v, &per_light)?,
                _ => Vec::new(),
            },
        };

        let config_groups = config.lights.groups.clone();
        let mut capture = Capture {
            root: root.to_path_buf(),
            config,
            lights,
            lightcal,
            light_names,
            groups: config_groups,
            calib,
            masks,
            ground: find_single(root, "ground"),
            scene: find_single(root, "scene"),
            dark: find_single(root, "dark"),
            object_mask: existing(root.join("object_mask.png")),
            gt,
            image_size: (0, 0),
            calib_size: None,
        };
        capture.check_sizes()?;
        Ok(capture)
    }

    /// Every image of the fixed view (lights, lightcal, masks, ground, scene, dark, object
    /// mask, gt maps and shadows).
    pub fn fixed_view_images(&self) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = self.lights.iter().map(|i| i.path.clone()).collect();
        v.extend(self.lightcal.iter().map(|i| i.path.clone()));
        v.extend(self.masks.iter().map(|i| i.path.clone()));
        v.extend([&self.ground, &self.scene, &self.dark, &self.object_mask].into_iter().flatten().cloned());
        v.extend([&self.gt.depth, &self.gt.normal, &self.gt.mask].into_iter().flatten().cloned());
        v.extend(self.gt.shadows.iter().map(|i| i.path.clone()));
        v
    }

    fn check_sizes(&mut self) -> Result<(), CaptureError> {
        let fixed = self.fixed_view_images();
        let sizes: Vec<(u32, u32)> =
            fixed.par_iter().map(|p| image_io::image_size(p)).collect::<Result<_, _>>()?;
        let first = &fixed[0];
        for (p, s) in fixed.iter().zip(&sizes) {
            if *s != sizes[0] {
                return Err(CaptureError::SizeMismatch {
                    a: first.clone(),
                    a_size: sizes[0],
                    b: p.clone(),
                    b_size: *s,
                });
            }
        }
        self.image_size = sizes[0];
        if let Some(cam) = &self.config.camera {
            if (cam.width, cam.height) != self.image_size {
                return Err(CaptureError::Invalid {
                    path: self.root.join("capture.toml"),
                    msg: format!(
                        "[camera] says {}x{} but {} is {}x{}",
                        cam.width,
                        cam.height,
                        first.display(),
                        sizes[0].0,
                        sizes[0].1
                    ),
                });
            }
        }
        if !self.calib.is_empty() {
            let cs: Vec<(u32, u32)> =
                self.calib.par_iter().map(|i| image_io::image_size(&i.path)).collect::<Result<_, _>>()?;
            for (i, s) in self.calib.iter().zip(&cs) {
                if *s != self.image_size {
                    return Err(CaptureError::SizeMismatch {
                        a: first.clone(),
                        a_size: self.image_size,
                        b: i.path.clone(),
                        b_size: *s,
                    });
                }
            }
            self.calib_size = Some(cs[0]);
        }
        Ok(())
    }

    /// Decodes one image of this capture to linear f32, honouring `encoding`.
    pub fn load_image(&self, path: &Path) -> Result<ImageF32, CaptureError> {
        image_io::load_linear(path, self.config.encoding)
    }

    /// Decodes one image as linear grey.
    pub fn load_grey(&self, path: &Path) -> Result<ImageF32, CaptureError> {
        Ok(self.load_image(path)?.to_grey())
    }

    /// Decodes several images as linear grey (in parallel), keeping their pixels alone.
    pub fn load_grey_all(&self, paths: &[&Path]) -> Result<Vec<Vec<f32>>, CaptureError> {
        paths.par_iter().map(|p| self.load_grey(p).map(|i| i.data)).collect()
    }

    /// Decodes every image once (in parallel) and returns the errors, one per broken file.
    pub fn verify_images(&self) -> Vec<CaptureError> {
        let mut all = self.fixed_view_images();
        all.extend(self.calib.iter().map(|i| i.path.clone()));
        all.par_iter().filter_map(|p| self.load_image(p).err()).collect()
    }

    /// Reads `gt/truth.json` when present.
    pub fn ground_truth(&self) -> Result<Option<GroundTruth>, CaptureError> {
        match &self.gt.truth {
            Some(p) => GroundTruth::read(p).map(Some),
            None => Ok(None),
        }
    }

    /// `lightcal/spheres.<ext>` with `method = "spheres"`: the spheres under ambient light.
    pub fn spheres_image(&self) -> Option<PathBuf> {
        if self.config.lights.method != config::LightMethod::Spheres {
            return None;
        }
        find_single(&self.root.join("lightcal"), SPHERES_IMAGE_STEM)
    }

    /// The number of lights: one per `lights/` photo, or with `groups` the lights they name.
    pub fn light_count(&self) -> usize {
        self.light_names.len()
    }

    /// The lights lit in `lights/` photo `i`.
    pub fn photo_lights(&self, i: usize) -> Vec<usize> {
        match &self.groups {
            Some(g) => g.get(i).cloned().unwrap_or_default(),
            None => vec![i],
        }
    }

    /// The camera model given by `[camera]`, if any.
    pub fn given_camera(&self) -> Option<crate::geom::CameraModel> {
        self.config.camera.as_ref().map(|c| crate::geom::CameraModel {
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            dist: c.dist,
        })
    }
}
