//! The reconstruction's records: its input, its settings, the loss log, its output, its
//! errors, and how a run is interrupted and resumed.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::shading::{NormalKind, ShadingImages};
use super::{checkpoint, SdfGrid};
use crate::rig::Rig;

/// Errors of the reconstruction.
#[derive(Debug, Error)]
pub enum ReconError {
    /// Inputs that cannot be reconstructed from.
    #[error("reconstruction input: {0}")]
    Input(String),
    /// A loss or gradient became NaN or infinite.
    #[error(
        "step {step}: the {term} became {value} (not finite); lower the learning rate or check the masks"
    )]
    NotFinite {
        /// Optimisation step.
        step: usize,
        /// Which term.
        term: &'static str,
        /// The value.
        value: f32,
    },
    /// A checkpoint that does not belong to this run.
    #[error("cannot resume: {0}")]
    Resume(String),
    /// Carving removed everything.
    #[error("shadow carving left no occupied voxel: the masks, lights or bound disagree (is the [object] bound right?)")]
    EmptyHull,
}

/// What the reconstruction needs: the rig and one mask per light, all of the fixed view.
#[derive(Clone, Debug)]
pub struct ReconInput {
    /// Calibrated rig (world frame = board frame when it has a board).
    pub rig: Rig,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Per light, per pixel: 1 lit, 0 shadow (soft values allowed).
    pub masks: Vec<Vec<f32>>,
    /// Per light, per pixel confidence in [0, 1]; `None`: all 1.
    pub confidence: Option<Vec<Vec<f32>>>,
    /// Per pixel: true where the object may be seen (generous); `None`: unknown.
    pub silhouette: Option<Vec<bool>>,
    /// The photos in linear light for the shading cue; `None`: only binary masks exist.
    pub shading: Option<ShadingImages>,
}

impl ReconInput {
    /// Per light and pixel, the labels' confidence: as given, or 1 everywhere when none is
    /// (as the shadow term reads a missing one).
    pub(crate) fn confidence_or_sure(&self) -> Vec<Vec<f32>> {
        let npix = (self.width * self.height) as usize;
        self.confidence.clone().unwrap_or_else(|| vec![vec![1.0; npix]; self.masks.len()])
    }

    /// The same rig and view with other masks and confidences, for the shadow term alone: it
    /// holds no photos and no silhouette.
    pub(crate) fn with_labels(&self, masks: Vec<Vec<f32>>, confidence: Vec<Vec<f32>>) -> ReconInput {
        ReconInput {
            rig: self.rig.clone(),
            width: self.width,
            height: self.height,
            masks,
            confidence: Some(confidence),
            silhouette: None,
            shading: None,
        }
    }
}

/// Which cues the reconstruction fits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Cues {
    /// Shading and shadows when the photos' shading fits the Lambertian model on the first
    /// level's surface (median relative residual at most `shading_max_residual`, 30 %);
    /// shadows alone when there are no photos or the fit fails.
    #[default]
    Auto,
    /// The binary shadows alone.
    Shadows,
    /// Shading and shadows, whatever the fit.
    Shading,
}

/// Settings of the reconstruction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReconConfig {
    /// Grid samples along the longest axis at each level, coarse to fine.
    pub levels: Vec<usize>,
    /// Optimisation steps at each level.
    pub steps: Vec<usize>,
    /// Shadow rays per step.
    pub batch: usize,
    /// Adam learning rate in voxels per step (scaled by the level's voxel size).
    pub lr_voxels: f32,
    /// Sharpness `s` at the start and end of each level, in 1/voxel.
    pub sharpness_voxels: (f32, f32),
    /// Samples per voxel along shadow rays.
    pub samples_per_voxel: f32,
    /// Eikonal weight.
    pub w_eikonal: f32,
    /// Laplacian smoothness weight.
    pub w_smooth: f32,
    /// Weight of shadow rays that start on the object (ground rays weigh 1).
    pub w_object_rays: f32,
    /// Huber transition, in visibility units (ShadowNeuS: 0.1).
    pub huber_beta: f32,
    /// Seed of the batch sampler.
    pub seed: u64,
    /// Steps between camera-ray updates.
    pub rehit_every: usize,
    /// Let shadow rays that start on the object move their start point (implicit
    /// differentiation of the camera hit).
    pub surface_gradient: bool,
    /// Weight of the minimal-volume prior: pushes the surface inward wherever no shadow
    /// holds it, so space that no camera ray or visible shadow observes ends up empty
    /// instead of keeping the carved hull there. Given for a bound of radius
    /// [`SHRINK_REFERENCE_RADIUS_M`] and scaled by reference / radius, since the data terms'
    /// gradients scale as 1 / length: without that, the same scene in millimetres had a prior
    /// 1000 times stronger (depth L1 2.14 % against 1.65 % of the diameter; docs/stability.md).
    pub w_shrink: f32,
    /// A sample counts as hidden from the camera when it lies this many voxels behind the
    /// visible surface. Measured on fixtures/chair: 2 erodes the back of the thin legs
    /// (4.5 % of object pixels lost), 4 leaves hull remnants (Chamfer 1.9 mm vs 1.5 mm at 3).
    pub hidden_margin_voxels: f64,
    /// The hidden margin is taken normal to the visible surface: along a camera ray that
    /// meets the surface at angle `theta` to its normal it is `margin / cos(theta)`, at most
    /// this many times `margin` (1, or less: along the ray). Along the ray alone, a face seen at
    /// grazing had its inside within a voxel of the face counted as hidden, and the prior
    /// ate it. 4 chosen over 1, 2 and 4 on the twelve ground-plane captures of docs/recon.md
    /// ("The hidden margin at grazing views"): normals better on all twelve, mean depth L1
    /// 1.131 -> 1.026 mm.
    #[serde(default = "default_hidden_margin_stretch")]
    pub hidden_margin_stretch: f64,
    /// Keep the field at or above the carved hull's signed distance. The hull contains the
    /// object, so the object's SDF is at least the hull's everywhere: a hard constraint.
    pub hull_constraint: bool,
    /// Without a ground plane: the initial surface faces the camera this many bound radii
    /// behind the bound's centre (negative: in front).
    pub start_offset: f64,
    /// Blend the visibility of silhouette pixels by the object's share of the pixel, so the
    /// outline gets gradient (`hits::Edge`). Only with a ground plane.
    #[serde(default = "default_true")]
    pub silhouette_blend: bool,
    /// Image downsampling factor at each level. The masks are box-filtered over k x k
    /// pixels, so a coarse grid fits soft shadows it can represent, and each camera-ray
    /// update costs 1 / k^2. Empty: chosen per level by [`super::auto_image_scale`].
    #[serde(default)]
    pub image_scales: Vec<usize>,
    /// Without a ground plane: before each level after the first, rebuild the columns of the
    /// pixels lit in every image (which no shadow moves) as the dominant plane of the
    /// shadowed ones ([`super::floor`]).
    #[serde(default = "default_true")]
    pub floor_plane: bool,
    /// RANSAC inlier distance of the floor plane, in bound radii.
    #[serde(default = "default_floor_tol")]
    pub floor_tol: f64,
    /// Share of the image the floor plane must explain (inliers plus stale pixels).
    #[serde(default = "default_floor_share")]
    pub floor_min_share: f64,
    /// Share of the image that must be stale (lit in every image and still at the start)
    /// before a floor plane is looked for. 0 (default): a plane explaining
    /// `floor_min_share` of the image is a floor whether or not some pixels are lit in every
    /// image. Measured on the validation set (`docs/recon.md`): at 1 % the floor of a blob,
    /// of figures and the base of a grazing relief were missed (every pixel shadowed in some
    /// image), nMZE 0.151 / 0.123 / 0.122, against 0.073 / 0.0125 / 0.028 at 0; the other
    /// eleven scenes find the same floor (or none) either way.
    #[serde(default = "default_floor_min_stale")]
    pub floor_min_stale: f64,
    /// Learning rate of the floor plane relative to the grid's (0: the plane stays where
    /// each level's fit put it). Measured on cactus (`docs/recon.md`): 0, 0.1, 0.3, 1 gave
    /// nMZE 0.0137 / 0.0146 / 0.0148 / 0.0158, normal MAE 14.3 / 14.1 / 13.9 / 14.3 deg.
    #[serde(default = "default_floor_lr")]
    pub floor_lr: f64,
    /// Set the floor plane's normal on the camera's optical axis when the fitted one is
    /// within `floor_snap_deg` of it (only its distance is then learned), as in
    /// DeepShadow's scenes, whose floor faces the camera; a floor farther off keeps its fitted
    /// normal. Either way the tilt is learned only when this is off.
    #[serde(default = "default_true")]
    pub floor_view_normal: bool,
    /// Largest angle between a fitted floor's normal and the optical axis at which
    /// `floor_view_normal` sets it on the axis, degrees.
    #[serde(default = "default_floor_snap_deg")]
    pub floor_snap_deg: f64,
    /// Without a ground plane: before each level after the first, give the pixels no shadow
    /// holds the membrane of the held ones' depths ([`super::fill`]).
    #[serde(default)]
    pub fill_unheld: bool,
    /// The cues to fit.
    #[serde(default)]
    pub cues: Cues,
    /// Weight of the shading term against the shadow term. Chosen on the validation set of
    /// `docs/recon.md` (0.5, 1 and 3 measured): 0.5 gave the best depth on seven of eight
    /// scenes and normals within 0.35 deg of the best on all.
    #[serde(default = "default_w_shading")]
    pub w_shading: f32,
    /// Pixels in each step's shading batch (each traces one shadow ray per light). 2048
    /// against 1024 with a ground plane: better normals on all nine scenes of the
    /// ground-plane set, for 13 s more of `umbra recon fixtures/chair` (`docs/recon.md`,
    /// "2048 shading pixels with a ground plane"). The preset without a ground plane keeps
    /// 1024.
    #[serde(default = "default_shading_pixels")]
    pub shading_pixels: usize,
    /// Pixels of the learned floor plane in each step's shading batch, with the plane's
    /// normal; their gradient moves the plane's offset (and the grid through `V_j`). 0: the
    /// floor carries no shading. Only with a learned floor (`[ground] kind = "none"`). 512
    /// chosen on the DeepShadow-geometry set (`docs/recon.md`, "The floor's shading"): mean
    /// normal MAE 9.10 -> 8.64 deg, nMZE 0.0292 -> 0.0277 (128, 256 and 1024 measured too).
    #[serde(default = "default_shading_floor_pixels")]
    pub shading_floor_pixels: usize,
    /// Cauchy scale of the shading fit's reweighting, on the relative residual (0: none).
    #[serde(default = "default_shading_robust")]
    pub shading_robust: f32,
    /// How the shading term takes the normal from the grid.
    #[serde(default)]
    pub shading_normal: NormalKind,
    /// First level with the shading term (the levels before shape the surface from shadows
    /// alone, and `auto` checks the fit on their result).
    #[serde(default = "default_shading_from_level")]
    pub shading_from_level: usize,
    /// With `auto`: the median relative residual of the per-pixel Lambertian fit above which
    /// the shading is not used.
    #[serde(default = "default_shading_max_residual")]
    pub shading_max_residual: f32,
}

fn default_w_shading() -> f32 {
    0.5
}

fn default_hidden_margin_stretch() -> f64 {
    4.0
}

fn default_shading_pixels() -> usize {
    2048
}

fn default_shading_floor_pixels() -> usize {
    512
}

fn default_shading_robust() -> f32 {
    0.3
}

fn default_shading_from_level() -> usize {
    1
}

fn default_shading_max_residual() -> f32 {
    0.3
}

pub(crate) fn default_floor_lr() -> f64 {
    0.3
}

pub(crate) fn default_floor_tol() -> f64 {
    0.02
}

pub(crate) fn default_floor_min_stale() -> f64 {
    0.0
}
fn default_floor_snap_deg() -> f64 {
    super::floor::SNAP_TO_AXIS_DEG
}
fn default_floor_share() -> f64 {
    0.4
}

pub(crate) fn default_true() -> bool {
    true
}

impl Default for ReconConfig {
    fn default() -> Self {
        Self {
            levels: vec![48, 96],
            // The second level's 300 steps (150 before) are the shading term's: chosen on the
            // ground-plane scenes of docs/recon.md and timed on fixtures/chair.
            steps: vec![150, 300],
            batch: 16384,
            lr_voxels: 0.15,
            sharpness_voxels: (3.0, 8.0),
            samples_per_voxel: 2.0,
            w_eikonal: 0.05,
            w_smooth: 0.02,
            w_object_rays: 0.5,
            huber_beta: 0.1,
            seed: 1,
            rehit_every: 10,
            surface_gradient: true,
            hull_constraint: true,
            w_shrink: 200.0,
            hidden_margin_voxels: 3.0,
            hidden_margin_stretch: default_hidden_margin_stretch(),
            start_offset: 0.0,
            silhouette_blend: true,
            image_scales: Vec::new(),
            floor_plane: true,
            floor_tol: default_floor_tol(),
            floor_min_share: default_floor_share(),
            floor_min_stale: default_floor_min_stale(),
            floor_snap_deg: default_floor_snap_deg(),
            floor_lr: default_floor_lr(),
            floor_view_normal: true,
            fill_unheld: false,
            cues: Cues::Auto,
            w_shading: default_w_shading(),
            shading_pixels: default_shading_pixels(),
            shading_floor_pixels: default_shading_floor_pixels(),
            shading_robust: default_shading_robust(),
            shading_normal: NormalKind::default(),
            shading_from_level: default_shading_from_level(),
            shading_max_residual: default_shading_max_residual(),
        }
    }
}

/// One row of the loss log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogRow {
    /// Level index.
    pub level: usize,
    /// Global step.
    pub step: usize,
    /// Seconds since the start.
    pub seconds: f64,
    /// Shadow (Huber) loss.
    pub shadow: f32,
    /// Eikonal loss.
    pub eikonal: f32,
    /// Smoothness loss.
    pub smooth: f32,
    /// Fraction of batch rays whose rendered visibility agrees with the mask (0.5 threshold).
    pub agreement: f32,
    /// Shading loss (mean relative residual of the pixels' fits; 0 without shading).
    #[serde(default)]
    pub shading: f32,
}

/// The loss log as `recon_log.csv`: a header, then one row per step.
pub fn log_csv(rows: &[LogRow]) -> String {
    let mut csv = String::from("level,step,seconds,shadow,eikonal,smooth,agreement,shading\n");
    for r in rows {
        csv += &format!(
            "{},{},{:.3},{},{},{},{},{}\n",
            r.level, r.step, r.seconds, r.shadow, r.eikonal, r.smooth, r.agreement, r.shading
        );
    }
    csv
}

/// The result of the reconstruction.
#[derive(Clone, Debug)]
pub struct ReconOutput {
    /// Final SDF (world frame).
    pub grid: SdfGrid,
    /// Grid right after carving at the finest level (the baseline).
    pub carved: SdfGrid,
    /// Loss log.
    pub log: Vec<LogRow>,
    /// Which cues were fitted, and why.
    pub cues: CueReport,
    /// Per pixel of the masks: how firmly the shadows hold the final surface there, 0 to 1
    /// ([`super::confidence::shadow_confidence`]).
    pub confidence: super::confidence::ConfidenceMap,
    /// The grid during the optimisation, in step order ([`Control::snapshot_every`]).
    pub snapshots: Vec<super::snapshot::Snapshot>,
}

/// Which cues a run fitted, and why.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CueReport {
    /// The shading term was used.
    pub shading: bool,
    /// Why (or why not), in words.
    pub reason: String,
    /// Median relative residual of the per-pixel Lambertian fit on the surface before the
    /// shading term started, when it was measured.
    pub fit_residual: Option<f32>,
    /// The same residual with the photos' intensities mapped through the other encoding
    /// (sRGB read as linear, or linear as sRGB): a check of the capture's `encoding`.
    #[serde(default)]
    pub fit_residual_other_encoding: Option<f32>,
}

/// The bound radius [`ReconConfig::w_shrink`] is given for: fixtures/chair's, where it was
/// tuned (so results there are unchanged by the scaling).
pub const SHRINK_REFERENCE_RADIUS_M: f64 = 0.08083316151184487;

/// Interruption and resumption of a run.
#[derive(Default)]
pub struct Control<'a> {
    /// Set (e.g. by a Ctrl-C handler) to stop at the next checkpointable step.
    pub cancel: Option<&'a std::sync::atomic::AtomicBool>,
    /// State to resume from.
    pub resume: Option<checkpoint::Checkpoint>,
    /// Take a checkpoint about every this many steps (0: never; rounded to the camera-hit
    /// refresh interval).
    pub checkpoint_every: usize,
    /// Called with each checkpoint (e.g. to write it to disk).
    pub on_checkpoint: Option<&'a mut dyn FnMut(&checkpoint::Checkpoint)>,
    /// Keep a [`super::snapshot::Snapshot`] of the grid about every this many steps (rounded to
    /// the camera-hit refresh interval) and at the end of every level but the last (0: none);
    /// they are in [`ReconOutput::snapshots`].
    pub snapshot_every: usize,
}

/// How a run ended.
#[derive(Debug)]
pub enum Outcome {
    /// Finished.
    Done(Box<ReconOutput>),
    /// Stopped by the cancel flag; resume from this.
    Cancelled(Box<checkpoint::Checkpoint>),
}
