//! The export stage: [`export`] writes the meshes and maps of the SDF and `export.json`;
//! [`export_reads`] declares what it reads (its cache key).

use std::path::Path;

use crate::export::{ExportOptions, ExportReport};
use crate::pipeline::cache::Reads;
use crate::pipeline::{stage_err, PipelineError, Settings, Stage};
use crate::recon::SdfGrid;
use crate::rig::Rig;

/// The stages whose outputs the export stage reads.
pub const EXPORT_UPSTREAM: &[Stage] = &[Stage::Calibration, Stage::Reconstruction];

/// What the export stage reads: the calibration's outputs (the camera), the reconstruction's
/// (`sdf.bin`, and `recon.json` for the cues that set the normals' step) and the export
/// settings; nothing of the capture.
pub fn export_reads(settings: &Settings) -> Reads {
    let mut r = Reads { upstream: EXPORT_UPSTREAM, ..Reads::default() };
    r.setting("export", format!("{:?}", settings.export()));
    r
}

/// Export stage: meshes and maps into `out` (through [`crate::export::write_all`]), plus
/// `export.json` with the mesh statistics.
pub fn export(
    grid: &SdfGrid,
    rig: &Rig,
    opts: &ExportOptions,
    out: &Path,
) -> Result<ExportReport, PipelineError> {
    let st = Stage::Export;
    let r =
        crate::export::write_all(grid, rig, out, opts).map_err(|e| stage_err(st, &out.join("sdf.bin"), e))?;
    let p = out.join("export.json");
    let json = serde_json::json!({
        "vertices": r.vertices, "triangles": r.triangles, "volume_m3": r.volume_m3,
        "dims": r.dims, "voxel_m": r.voxel, "bounds": [r.bounds.0, r.bounds.1],
        "mesh_seconds": r.mesh_seconds, "maps_seconds": r.maps_seconds,
    });
    crate::io::write_atomic(&p, json.to_string().as_bytes()).map_err(|e| stage_err(st, &p, e))?;
    Ok(r)
}
