//! The export stage: [`export`] writes the meshes and maps of the SDF and `export.json`.

use std::path::Path;

use crate::export::{ExportOptions, ExportReport};
use crate::pipeline::{stage_err, PipelineError, Stage};
use crate::recon::SdfGrid;
use crate::rig::Rig;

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
