//! `capture.toml`: parsed with no side effects into [`CaptureConfig`], then checked.
//!
//! Every table denies unknown keys, so a typo is an error naming the key rather than a
//! silently ignored setting (`docs/capture-format.md`).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use super::CaptureError;

/// How 8- and 16-bit images are encoded. EXR is always linear.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Encoding {
    /// sRGB transfer curve (what cameras write).
    #[default]
    Srgb,
    /// Values are proportional to radiance.
    Linear,
}

/// The printed checkerboard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardSpec {
    /// Inner corners along board x, along board y.
    pub inner_corners: [u32; 2],
    /// Edge of one square, metres.
    pub square: f64,
}

/// Known intrinsics (`[camera]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (top-left pixel centre at 0).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// `k1 k2 p1 p2 k3`.
    #[serde(default)]
    pub dist: [f64; 5],
}

/// Point lights or directional lights.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LightKind {
    /// Isotropic point light with inverse-square falloff.
    #[default]
    Point,
    /// Light at infinity: a direction toward the light.
    Directional,
}

/// How light positions are obtained.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LightMethod {
    /// Positions or directions written in `capture.toml`.
    Given,
    /// Shadows of vertical pins in `lightcal/`.
    #[default]
    Pins,
    /// Irradiance falloff on the board's white squares.
    Shading,
    /// Highlights on mirror spheres.
    Spheres,
}

/// The frame given light positions are written in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Frame {
    /// OpenCV camera frame.
    #[default]
    Camera,
    /// Board frame (z up).
    Board,
}

/// A vertical calibration pin standing on the board.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PinSpec {
    /// Foot of the pin, board x y, metres.
    pub at: [f64; 2],
    /// Height from the board surface to the tip, metres.
    pub height: f64,
}

/// A mirror sphere seen in the `lightcal/` photos (`method = "spheres"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SphereSpec {
    /// Radius of the sphere, metres: needed for point lights and for `at`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius_m: Option<f64>,
    /// Centre of the sphere's outline in the photos, pixels (pixel centres at integers);
    /// given together with `radius_px`, else the outline is detected.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centre_px: Option<[f64; 2]>,
    /// Radius of the outline, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius_px: Option<f64>,
    /// Where the sphere rests on the board, board x y, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at: Option<[f64; 2]>,
}

/// `[lights]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightsSpec {
    /// Point or directional.
    #[serde(default)]
    pub kind: LightKind,
    /// How positions are found.
    #[serde(default)]
    pub method: LightMethod,
    /// Frame of given positions or directions.
    #[serde(default)]
    pub frame: Frame,
    /// Given point-light positions, one per `lights/` image.
    #[serde(default)]
    pub positions: Option<Vec<[f64; 3]>>,
    /// Given unit directions toward directional lights, one per `lights/` image.
    #[serde(default)]
    pub directions: Option<Vec<[f64; 3]>>,
    /// Calibration pins (`method = "pins"`).
    #[serde(default)]
    pub pins: Vec<PinSpec>,
    /// Mirror spheres (`method = "spheres"`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub spheres: Vec<SphereSpec>,
    /// Light groups: photo `i` of `lights/` is lit by the lights `groups[i]` together (lights
    /// numbered from 0 as in `lightcal/` or `positions`); absent: one light per photo.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub groups: Option<Vec<Vec<usize>>>,
}

/// `[object]`: a bounding sphere in the board frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// Centre, board frame (camera frame when there is no board), metres.
    pub center: [f64; 3],
    /// Radius, metres.
    pub radius: f64,
}

/// What the ground is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GroundKind {
    /// The board plane z = 0.
    #[default]
    Board,
    /// No known ground: everything seen is reconstructed.
    None,
    /// A known surface given as a triangle mesh in the board frame (`[ground] file`, OBJ).
    Mesh,
    /// A known surface given as the empty scene's camera z-depth in the fixed view
    /// (`[ground] file`, EXR).
    Depth,
}

impl GroundKind {
    /// Whether the board is in the scene and gives the world frame (every kind but `none`).
    pub fn has_board(self) -> bool {
        self != GroundKind::None
    }

    /// Whether the ground is a surface read from `[ground] file`.
    pub fn is_surface(self) -> bool {
        matches!(self, GroundKind::Mesh | GroundKind::Depth)
    }
}

/// `[ground]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundSpec {
    /// Board plane, none, or a known surface.
    #[serde(default)]
    pub kind: GroundKind,
    /// The surface of `kind = "mesh"` or `"depth"`, relative to the capture folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<PathBuf>,
    /// Known board-to-camera rotation, row-major.
    #[serde(default, rename = "R")]
    pub r: Option<[[f64; 3]; 3]>,
    /// Known board-to-camera translation, metres.
    #[serde(default)]
    pub t: Option<[f64; 3]>,
}

/// The whole `capture.toml`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureConfig {
    /// Encoding of 8/16-bit images.
    #[serde(default)]
    pub encoding: Encoding,
    /// The checkerboard; may be absent only in a board-less capture.
    #[serde(default)]
    pub board: Option<BoardSpec>,
    /// Known intrinsics.
    #[serde(default)]
    pub camera: Option<CameraSpec>,
    /// Lights.
    #[serde(default)]
    pub lights: LightsSpec,
    /// Bounding sphere of the object.
    #[serde(default)]
    pub object: Option<ObjectSpec>,
    /// Ground plane.
    #[serde(default)]
    pub ground: GroundSpec,
}

impl CaptureConfig {
    /// Parses `capture.toml` text; `path` is only used in error messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self, CaptureError> {
        let cfg: CaptureConfig = toml::from_str(text).map_err(|e| {
            let (line, col) = e.span().map(|s| line_col(text, s.start)).unwrap_or((0, 0));
            CaptureError::Toml {
                path: path.to_path_buf(),
                line,
                col,
                msg: e.message().trim().replace('\n', " "),
            }
        })?;
        cfg.check(path)?;
        Ok(cfg)
    }

    /// Serialises back to TOML (used by the synthetic rig and importers).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks what can be checked without looking at the images.
    pub fn check(&self, path: &Path) -> Result<(), CaptureError> {
        let bad = |msg: String| CaptureError::Invalid { path: path.to_path_buf(), msg };
        if let Some(b) = &self.board {
            let [nx, ny] = b.inner_corners;
            if nx < 2 || ny < 2 {
                return Err(bad(format!(
                    "[board] inner_corners = [{nx}, {ny}]: each count must be at least 2"
                )));
            }
            if nx % 2 == ny % 2 {
                return Err(bad(format!(
                    "[board] inner_corners = [{nx}, {ny}]: both counts are {}, so the board looks \
                     the same turned 180 degrees and its frame is ambiguous; use one odd and one \
                     even count (e.g. 9 x 6)",
                    if nx % 2 == 0 { "even" } else { "odd" }
                )));
            }
            if !(b.square.is_finite() && b.square > 0.0) {
                return Err(bad(format!(
                    "[board] square = {}: must be a positive length in metres",
                    b.square
                )));
            }
        } else {
            let given = self.lights.method == LightMethod::Given && self.lights.frame == Frame::Camera;
            // Directional lights from spheres need no camera: the view is then taken as
            // orthographic (with a warning at calibration).
            let spheres = self.lights.method == LightMethod::Spheres
                && (self.camera.is_some() || self.lights.kind == LightKind::Directional);
            let boardless =
                (self.camera.is_some() && given || spheres) && self.ground.kind == GroundKind::None;
            if !boardless {
                return Err(bad(
                    "[board] is missing; it may be left out only with [ground] kind = \"none\" and \
                     either [camera] with lights given in the camera frame, or [lights] method = \
                     \"spheres\" ([camera] needed for point lights)"
                        .into(),
                ));
            }
        }
        if let Some(c) = &self.camera {
            let finite = [c.fx, c.fy, c.cx, c.cy].iter().chain(c.dist.iter()).all(|v| v.is_finite());
            if c.width == 0 || c.height == 0 || !finite || c.fx <= 0.0 || c.fy <= 0.0 {
                return Err(bad(format!(
                    "[camera] needs width, height > 0 and finite fx, fy > 0 (got {}x{}, fx {}, fy {})",
                    c.width, c.height, c.fx, c.fy
                )));
            }
        }
        let l = &self.lights;
        if l.method == LightMethod::Given {
            match l.kind {
                LightKind::Point if l.positions.is_none() => {
                    return Err(bad("[lights] method = \"given\", kind = \"point\" needs `positions`".into()))
                }
                LightKind::Directional if l.directions.is_none() => {
                    return Err(bad(
                        "[lights] method = \"given\", kind = \"directional\" needs `directions`".into()
                    ))
                }
                _ => {}
            }
            for p in l.positions.iter().flatten().chain(l.directions.iter().flatten()) {
                if p.iter().any(|v| !v.is_finite()) {
                    return Err(bad(format!("[lights] a given light {p:?} is not finite")));
                }
            }
            if l.kind == LightKind::Directional {
                for d in l.directions.iter().flatten() {
                    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    if n < 1e-9 {
                        return Err(bad(format!("[lights] direction {d:?} has zero length")));
                    }
                }
            }
            if l.frame == Frame::Board && self.board.is_none() {
                return Err(bad("[lights] frame = \"board\" needs a [board]".into()));
            }
        }
        if l.method == LightMethod::Pins && self.board.is_some() && l.pins.is_empty() {
            // Not fatal here: a capture may give masks and have lights calibrated elsewhere.
        }
        for p in &l.pins {
            if !(p.height.is_finite() && p.height > 0.0) || p.at.iter().any(|v| !v.is_finite()) {
                return Err(bad(format!(
                    "[[lights.pins]] at {:?} height {}: needs a positive height",
                    p.at, p.height
                )));
            }
        }
        if let Some(groups) = &l.groups {
            let given = match l.kind {
                LightKind::Point => l.positions.as_ref(),
                LightKind::Directional => l.directions.as_ref(),
            };
            let count = (l.method == LightMethod::Given).then(|| given.map_or(0, Vec::len));
            check_groups(groups, count).map_err(bad)?;
        }
        if l.method == LightMethod::Spheres {
            self.check_spheres(&bad)?;
        } else if !l.spheres.is_empty() {
            return Err(bad(format!(
                "[[lights.spheres]] given but [lights] method = \"{}\" (spheres need method = \"spheres\")",
                format!("{:?}", l.method).to_lowercase()
            )));
        }
        if let Some(o) = &self.object {
            if !(o.radius.is_finite() && o.radius > 0.0) || o.center.iter().any(|v| !v.is_finite()) {
                return Err(bad(format!("[object] radius {} must be positive and center finite", o.radius)));
            }
        }
        let g = &self.ground;
        if g.kind.is_surface() {
            let kind = format!("{:?}", g.kind).to_lowercase();
            if g.file.is_none() {
                return Err(bad(format!(
                    "[ground] kind = \"{kind}\" needs `file` (the {})",
                    if g.kind == GroundKind::Mesh { "mesh, board frame, metres" } else { "depth map, EXR" }
                )));
            }
            if self.board.is_none() {
                return Err(bad(format!(
                    "[ground] kind = \"{kind}\" needs a [board] (its photo gives the pose)"
                )));
            }
        } else if let Some(f) = &g.file {
            return Err(bad(format!(
                "[ground] file = {:?} is only read with kind = \"mesh\" or \"depth\"",
                f.display().to_string()
            )));
        }
        if self.ground.r.is_some() != self.ground.t.is_some() {
            return Err(bad("[ground] R and t must be given together".into()));
        }
        if let Some(r) = &self.ground.r {
            let m = nalgebra::Matrix3::from_fn(|i, j| r[i][j]);
            let err = (m.transpose() * m - nalgebra::Matrix3::identity()).norm();
            if !err.is_finite() || err > 1e-3 || m.determinant() < 0.0 {
                return Err(bad("[ground] R is not a rotation matrix (R^T R != I or det < 0)".into()));
            }
        }
        Ok(())
    }
}

impl CaptureConfig {
    /// The `[[lights.spheres]]` rules of `docs/capture-format.md`.
    fn check_spheres(&self, bad: &dyn Fn(String) -> CaptureError) -> Result<(), CaptureError> {
        let l = &self.lights;
        if l.spheres.is_empty() {
            return Err(bad("[lights] method = \"spheres\" needs at least one [[lights.spheres]]".into()));
        }
        if l.kind == LightKind::Point && l.spheres.len() < 2 {
            return Err(bad(format!(
                "[lights] kind = \"point\" from spheres needs two or more [[lights.spheres]] (got {}): one \
                 sphere gives a direction, not a distance",
                l.spheres.len()
            )));
        }
        for (k, s) in l.spheres.iter().enumerate() {
            let pos = |v: Option<f64>| v.is_none_or(|v| v.is_finite() && v > 0.0);
            if !pos(s.radius_m) || !pos(s.radius_px) {
                return Err(bad(format!(
                    "[[lights.spheres]] #{}: radius_m and radius_px must be positive (got {:?}, {:?})",
                    k + 1,
                    s.radius_m,
                    s.radius_px
                )));
            }
            if s.centre_px.is_some() != s.radius_px.is_some() {
                return Err(bad(format!(
                    "[[lights.spheres]] #{}: centre_px and radius_px must be given together",
                    k + 1
                )));
            }
            if s.centre_px.iter().chain(s.at.iter()).flatten().any(|v| !v.is_finite()) {
                return Err(bad(format!("[[lights.spheres]] #{}: centre_px and at must be finite", k + 1)));
            }
            if s.radius_m.is_none() && (l.kind == LightKind::Point || s.at.is_some()) {
                return Err(bad(format!(
                    "[[lights.spheres]] #{}: radius_m is needed {}",
                    k + 1,
                    if s.at.is_some() { "with `at`" } else { "for point lights" }
                )));
            }
            // The centre is radius_m above the board plane: a ball on a bumpy ground is not.
            if s.at.is_some() && (self.board.is_none() || self.ground.kind != GroundKind::Board) {
                return Err(bad(format!(
                    "[[lights.spheres]] #{}: `at` is a board point and needs a [board] with [ground] kind = \"board\"",
                    k + 1
                )));
            }
        }
        Ok(())
    }
}

/// Most lights one `lights/` photo may be lit by: the masks decode a grouped photo by trying
/// every subset of its lights (`2^k` levels per pixel).
pub const MAX_GROUP_LIGHTS: usize = 8;

/// The `groups` rules of `docs/capture-format.md` that need only the file: no empty group, no
/// light twice in a group, at most [`MAX_GROUP_LIGHTS`] in a group, and with `light_count`
/// (the number of lights, when known) every index below it and every light in some group.
pub fn check_groups(groups: &[Vec<usize>], light_count: Option<usize>) -> Result<(), String> {
    if groups.is_empty() {
        return Err("[lights] groups is empty: give one group per image in lights/".into());
    }
    for (i, g) in groups.iter().enumerate() {
        if g.is_empty() {
            return Err(format!(
                "[lights] groups[{i}] is empty: every lights/ photo is lit by at least one light"
            ));
        }
        if let Some(j) = g.iter().enumerate().find_map(|(k, j)| g[..k].contains(j).then_some(*j)) {
            return Err(format!("[lights] groups[{i}] names light {j} twice"));
        }
        if g.len() > MAX_GROUP_LIGHTS {
            return Err(format!(
                "[lights] groups[{i}] has {} lights: at most {MAX_GROUP_LIGHTS} per photo (the masks try \
                 every subset of a group's lights at each pixel)",
                g.len()
            ));
        }
    }
    let Some(n) = light_count else { return Ok(()) };
    for (i, g) in groups.iter().enumerate() {
        if let Some(j) = g.iter().find(|&&j| j >= n) {
            return Err(format!(
                "[lights] groups[{i}] names light {j}, but there are {n} lights (numbered 0 to {})",
                n.saturating_sub(1)
            ));
        }
    }
    let unused: Vec<String> =
        (0..n).filter(|j| !groups.iter().any(|g| g.contains(j))).map(|j| j.to_string()).collect();
    if !unused.is_empty() {
        return Err(format!(
            "[lights] groups: light{} {} in no group (each light must light some photo)",
            if unused.len() > 1 { "s" } else { "" },
            unused.join(", ")
        ));
    }
    Ok(())
}

/// 1-based line and column of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |s| s.chars().count()) + 1;
    (line, col)
}
