//! Export: a watertight mesh (OBJ, PLY, glTF) and the depth and normal maps of the fixed view,
//! from the reconstructed SDF.
//!
//! Input: the SDF grid (`OUT/sdf.bin`) and the rig (`OUT/rig.json`). The mesh lives in the
//! world frame of the grid: the board frame (z up, metres) when the capture has a board, else
//! the camera frame. Steps:
//!
//! 1. Optionally resample the grid (trilinear) to `N` samples along its longest axis.
//! 2. Clip at the ground ([`marching::Clip`]): with a board and a board ground plane the field
//!    becomes `max(f, -z)`, so the part under the board is cut and the base is a flat cap.
//! 3. Marching cubes ([`marching`], table in `tables`): closed, oriented, manifold.
//! 4. Keep the largest connected component (or all above a size).
//! 5. Write the mesh files ([`writers`]) and the maps ([`maps`]).
//!
//! Details and file conventions: `docs/export.md`.

pub mod maps;
pub mod marching;
pub(crate) mod tables;
pub mod writers;

use std::path::{Path, PathBuf};
use std::time::Instant;

use thiserror::Error;

use crate::mesh::Mesh;
use crate::recon::grid::{GridError, SdfGrid};
use crate::rig::{Ground, Rig};
use marching::{Clip, ComponentStats, Components, Field, MarchStats};
use writers::WorldFrame;

/// Errors of the export stage.
#[derive(Debug, Error)]
pub enum ExportError {
    /// Writing an output file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// `sdf.bin` could not be read.
    #[error(transparent)]
    Grid(#[from] GridError),
    /// `rig.json` could not be read.
    #[error(transparent)]
    Rig(#[from] crate::rig::RigFileError),
    /// The grid and the rig disagree on the world frame.
    #[error("the SDF is in the {grid} frame but the rig {rig} a board")]
    FrameMismatch {
        /// The grid's frame.
        grid: String,
        /// "has" or "has no".
        rig: &'static str,
    },
    /// A resolution that cannot be resampled to.
    #[error("resolution {0} is out of range (8 to 4096 samples along the longest axis)")]
    Resolution(usize),
    /// Nothing left to write.
    #[error("the SDF has no surface (no sign change inside the grid)")]
    EmptyMesh,
}

/// Mesh file formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MeshFormat {
    /// Wavefront OBJ with vertex normals.
    Obj,
    /// Binary little-endian PLY with normals.
    Ply,
    /// glTF 2.0 binary.
    Glb,
}

impl MeshFormat {
    /// Every format.
    pub const ALL: [MeshFormat; 3] = [MeshFormat::Obj, MeshFormat::Ply, MeshFormat::Glb];

    /// File name inside the output folder.
    pub fn file_name(self) -> &'static str {
        match self {
            MeshFormat::Obj => "mesh.obj",
            MeshFormat::Ply => "mesh.ply",
            MeshFormat::Glb => "mesh.glb",
        }
    }

    /// Parses `obj`, `ply` or `glb` (any case).
    pub fn parse(s: &str) -> Option<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "obj" => Some(MeshFormat::Obj),
            "ply" => Some(MeshFormat::Ply),
            "glb" | "gltf" => Some(MeshFormat::Glb),
            _ => None,
        }
    }
}

/// Options of [`write_all`].
#[derive(Clone, Debug, PartialEq)]
pub struct ExportOptions {
    /// Mesh files to write.
    pub formats: Vec<MeshFormat>,
    /// Resample to this many samples along the longest axis before extraction.
    pub resolution: Option<usize>,
    /// Which components to keep.
    pub components: Components,
    /// Clip at the ground plane when the rig has one.
    pub clip_ground: bool,
    /// Render and write the depth and normal maps.
    pub maps: bool,
    /// The normals' difference step, in voxels of the grid given (before any resampling;
    /// [`maps::normal_step_voxels`], [`ExportOptions::fitted`]).
    pub normal_step_voxels: f64,
}

impl ExportOptions {
    /// These options for a field whose normals the shading term did (`true`) or did not fit.
    pub fn fitted(self, shading: bool) -> Self {
        ExportOptions { normal_step_voxels: maps::normal_step_voxels(shading), ..self }
    }
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            formats: MeshFormat::ALL.to_vec(),
            resolution: None,
            components: Components::Significant(marching::SIGNIFICANT_SHARE),
            clip_ground: true,
            maps: true,
            normal_step_voxels: maps::NORMAL_STEP_SHADOWS,
        }
    }
}

/// What [`write_all`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportReport {
    /// Samples per axis of the grid that was meshed (after any resampling).
    pub dims: [usize; 3],
    /// Its voxel, metres.
    pub voxel: f64,
    /// The clip used.
    pub clip: Clip,
    /// Marching statistics.
    pub march: MarchStats,
    /// Components found and kept.
    pub components: ComponentStats,
    /// Vertices of the written mesh.
    pub vertices: usize,
    /// Triangles of the written mesh.
    pub triangles: usize,
    /// Enclosed volume, cubic metres.
    pub volume_m3: f64,
    /// Mesh bounds (world frame).
    pub bounds: ([f64; 3], [f64; 3]),
    /// Files written.
    pub files: Vec<PathBuf>,
    /// Seconds spent extracting the mesh (marching and component filter).
    pub mesh_seconds: f64,
    /// Seconds spent rendering the maps.
    pub maps_seconds: f64,
}

/// The ground clip for a rig: `z >= 0` in the board frame when the rig has a board and a
/// ground plane, the plane itself (moved into the world frame) when it has a plane but no
/// board, none otherwise.
pub fn clip_for(rig: &Rig) -> Clip {
    match rig.ground {
        Ground::Plane { .. } if rig.has_board => Clip::BoardZ,
        Ground::Plane { n_cam, d } => {
            // n . X_cam + d = 0 with X_cam = R X_w + t  =>  (R^T n) . X_w + (n . t + d) = 0.
            let n_c = nalgebra::Vector3::from(n_cam);
            let len = n_c.norm();
            if !(len > 0.0 && len.is_finite()) {
                return Clip::None;
            }
            let n_w = rig.cam_from_world.inverse_transform_vector(&n_c) / len;
            let d_w = (n_c.dot(&rig.cam_from_world.translation.vector) + d) / len;
            Clip::Plane { n: [n_w.x, n_w.y, n_w.z], d: d_w }
        }
        // The hull of a known surface ends at the surface itself (nothing below it is kept
        // by the carving), so its base needs no clip.
        Ground::None | Ground::Surface(_) => Clip::None,
    }
}

/// The grid resampled (trilinear) to `n` samples along its longest axis, the same box.
pub fn resample(grid: &SdfGrid, n: usize) -> Result<SdfGrid, ExportError> {
    if !(8..=4096).contains(&n) {
        return Err(ExportError::Resolution(n));
    }
    let (lo, hi) = grid.extent();
    let longest = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let voxel = longest / (n - 1) as f64;
    let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / voxel).round() as usize + 1).clamp(2, 4096));
    // Blocks farther than 4 voxels (of either grid) from the surface hold no crossing of a
    // field with a near-unit gradient; capped below the truncation, where values saturate.
    let band = (4.0 * voxel.max(grid.voxel) as f32).min(0.999 * grid.truncation);
    Ok(SdfGrid::from_fn(lo, voxel, dims, band, &grid.frame, |p| grid.eval(p)))
}

/// The world frame a grid is in, checked against the rig.
pub fn world_frame(grid: &SdfGrid, rig: &Rig) -> Result<WorldFrame, ExportError> {
    match (grid.frame.as_str(), rig.has_board) {
        ("board", true) => Ok(WorldFrame::Board),
        ("camera", false) => Ok(WorldFrame::Camera),
        (g, has) => {
            Err(ExportError::FrameMismatch { grid: g.to_string(), rig: if has { "has" } else { "has no" } })
        }
    }
}

/// Extracts the mesh of `grid` under `clip` and keeps the chosen components.
pub fn extract_mesh(
    grid: &SdfGrid,
    clip: Clip,
    components: Components,
) -> (Mesh, MarchStats, ComponentStats) {
    let (all, stats) = marching::extract(&Field::new(grid, clip));
    let (mesh, cs) = marching::filter_components(&all, components);
    (mesh, stats, cs)
}

/// Writes the mesh files and maps of `grid` (seen by `rig`) into `out_dir`.
pub fn write_all(
    grid: &SdfGrid,
    rig: &Rig,
    out_dir: &Path,
    opts: &ExportOptions,
) -> Result<ExportReport, ExportError> {
    let frame = world_frame(grid, rig)?;
    let normal_step_m = opts.normal_step_voxels * grid.voxel;
    let film_m = maps::film_height_m(grid.voxel);
    let resampled;
    let grid = match opts.resolution {
        Some(n) => {
            resampled = resample(grid, n)?;
            &resampled
        }
        None => grid,
    };
    let clip = if opts.clip_ground { clip_for(rig) } else { Clip::None };
    let t0 = Instant::now();
    let (mesh, march, components) = extract_mesh(grid, clip, opts.components);
    let mesh_seconds = t0.elapsed().as_secs_f64();
    let bounds = mesh.bounds().ok_or(ExportError::EmptyMesh)?;
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| ExportError::Io { path, source }
    };
    let mut files = Vec::new();
    for f in &opts.formats {
        let path = out_dir.join(f.file_name());
        match f {
            MeshFormat::Obj => mesh.write_obj(&path),
            MeshFormat::Ply => writers::write_ply(&mesh, &path),
            MeshFormat::Glb => writers::write_glb(&mesh, frame, &path),
        }
        .map_err(io(&path))?;
        files.push(path);
    }
    let t1 = Instant::now();
    if opts.maps {
        let mut m = maps::render_maps(&Field::new(grid, clip), rig, normal_step_m, film_m);
        // The reconstruction's confidence, when it wrote one at the maps' size.
        let conf_path = out_dir.join(crate::recon::confidence::CONFIDENCE_PNG);
        if conf_path.is_file() {
            match crate::recon::confidence::ConfidenceMap::read_png(&conf_path) {
                Ok(c) if (c.width, c.height) == (m.width, m.height) => m.confidence = Some(c.values),
                Ok(c) => tracing::warn!(
                    "{}: {}x{}, the maps are {}x{}; depth.exr gets no confidence channel",
                    conf_path.display(),
                    c.width,
                    c.height,
                    m.width,
                    m.height
                ),
                Err(e) => tracing::warn!("{e}; depth.exr gets no confidence channel"),
            }
        }
        files.extend(maps::write_maps(&m, out_dir).map_err(io(out_dir))?);
    }
    let maps_seconds = t1.elapsed().as_secs_f64();
    Ok(ExportReport {
        dims: grid.dims,
        voxel: grid.voxel,
        clip,
        march,
        components,
        vertices: mesh.positions.len(),
        triangles: mesh.triangles.len(),
        volume_m3: marching::volume(&mesh),
        bounds,
        files,
        mesh_seconds,
        maps_seconds,
    })
}

/// Reads `dir/sdf.bin` and `dir/rig.json` and writes every export into `dir`.
pub fn export_folder(dir: &Path, opts: &ExportOptions) -> Result<ExportReport, ExportError> {
    let grid = SdfGrid::read(&dir.join("sdf.bin"))?;
    let rig = Rig::read_json(&dir.join("rig.json"))?;
    write_all(&grid, &rig, dir, opts)
}
