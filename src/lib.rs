// Index loops over small fixed arrays (stencils, 3-vectors) read like the formulas they
// implement; iterator chains there would hide the maths.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

//! umbra: shape from shadows for a tabletop rig.
//!
//! Data flows forward through one module per stage:
//! [`capture`] (folders, images) -> [`calib`] (camera, ground, lights) -> masks (in
//! [`capture::masks`]) -> [`recon`] (signed distance field) -> [`export`] (meshes, maps).
//! [`synth`] renders capture folders with exact ground truth; [`eval`] scores results.
//! Frames and units: `docs/conventions.md`.

pub mod bench;
pub mod calib;
pub mod capture;
pub mod eval;
pub mod export;
pub mod geom;
pub mod mesh;
pub mod pipeline;
pub mod recon;
pub mod rig;
pub mod rng;
pub mod synth;
