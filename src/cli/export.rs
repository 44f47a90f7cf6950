//! `umbra export OUT`: meshes and maps from `OUT/sdf.bin` and `OUT/rig.json`.
//!
//! It holds `OUT/.lock` while it writes, as `umbra run` and the other stage commands do, so
//! two writers never interleave their files in one OUT. It removes the export stage's cache
//! record before replacing the stage's outputs (its options may differ from `umbra run`'s),
//! so a later `umbra run` exports again rather than keep files it did not make.

use std::path::PathBuf;

use anyhow::{Context, Result};
use umbra::export::marching::Components;
use umbra::export::{export_folder, ExportOptions, MeshFormat};

/// A mesh format on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Wavefront OBJ.
    Obj,
    /// Binary PLY.
    Ply,
    /// Binary glTF.
    Glb,
}

impl From<Format> for MeshFormat {
    fn from(f: Format) -> Self {
        match f {
            Format::Obj => MeshFormat::Obj,
            Format::Ply => MeshFormat::Ply,
            Format::Glb => MeshFormat::Glb,
        }
    }
}

/// Arguments of `umbra export`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The reconstruction output folder (holds sdf.bin and rig.json; the exports go there).
    pub out: PathBuf,
    /// Mesh formats, comma separated.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [Format::Obj, Format::Ply, Format::Glb])]
    pub format: Vec<Format>,
    /// Resample the SDF to N samples along its longest axis before meshing.
    #[arg(long, value_name = "N")]
    pub resolution: Option<usize>,
    /// Keep every connected component, not only the large ones (by default those with at
    /// least 5 % of the largest one's triangles).
    #[arg(long)]
    pub all_components: bool,
    /// Keep every component with at least this many triangles (implies several components).
    #[arg(long, value_name = "TRIANGLES", conflicts_with = "all_components")]
    pub min_component: Option<usize>,
    /// Do not cut the mesh at the ground plane.
    #[arg(long)]
    pub no_clip: bool,
    /// Skip the depth and normal maps.
    #[arg(long)]
    pub no_maps: bool,
}

pub fn run(a: Args) -> Result<()> {
    // The lock file lives in OUT: a missing OUT is named as such, not as a lock that could
    // not be made.
    if !a.out.is_dir() {
        anyhow::bail!("{}: no such output folder (it holds the reconstruction's sdf.bin)", a.out.display());
    }
    let (_lock, stale) = umbra::pipeline::lock::OutLock::acquire(&a.out)?;
    if let Some(w) = stale {
        super::tell!("WARNING: {w}");
    }
    let mut formats: Vec<MeshFormat> = Vec::new();
    for f in a.format {
        let m = MeshFormat::from(f);
        if !formats.contains(&m) {
            formats.push(m);
        }
    }
    let components = match (a.all_components, a.min_component) {
        (true, _) => Components::AtLeast(0),
        (false, Some(n)) => Components::AtLeast(n),
        (false, None) => ExportOptions::default().components,
    };
    let opts = ExportOptions {
        formats,
        resolution: a.resolution,
        components,
        clip_ground: !a.no_clip,
        maps: !a.no_maps,
        ..ExportOptions::default()
    };
    let opts = umbra::pipeline::export_for(opts, &a.out)?;
    umbra::pipeline::invalidate_record(&a.out, umbra::pipeline::Stage::Export)?;
    let bar = super::progress("export", None);
    let r = export_folder(&a.out, &opts);
    bar.finish_and_clear();
    let r = r.with_context(|| format!("exporting {}", a.out.display()))?;
    super::say!(
        "grid      {} x {} x {} samples, voxel {:.5} m, clip {:?}",
        r.dims[0],
        r.dims[1],
        r.dims[2],
        r.voxel,
        r.clip
    );
    super::say!(
        "mesh      {} vertices, {} triangles, volume {:.6e} m^3 ({} of {} components kept, {:.3} s)",
        r.vertices,
        r.triangles,
        r.volume_m3,
        r.components.kept,
        r.components.found,
        r.mesh_seconds
    );
    let (lo, hi) = r.bounds;
    super::say!(
        "bounds    [{:.4}, {:.4}, {:.4}] .. [{:.4}, {:.4}, {:.4}] m",
        lo[0],
        lo[1],
        lo[2],
        hi[0],
        hi[1],
        hi[2]
    );
    if !a.no_maps {
        super::say!("maps      {:.3} s", r.maps_seconds);
    }
    for f in &r.files {
        super::say!("wrote     {}", f.display());
    }
    Ok(())
}
