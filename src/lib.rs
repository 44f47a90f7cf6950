// Index loops over small fixed arrays (stencils, 3-vectors) read like the formulas they
// implement; iterator chains there would hide the maths.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

//! umbra: shape from shadows for a tabletop rig.
//!
//! Data flows forward through one module per stage:
//! [`capture`] (folders, images) -> [`calib`] (camera, ground, lights: the [`rig::Rig`]) ->
//! [`masks`] (shadow masks) -> [`recon`] (signed distance field) -> [`export`] (meshes, maps)
//! -> [`eval`] (scores against ground truth), run and cached by [`pipeline`]. Beneath them
//! sit [`geom`], [`io`] (atomic writes), [`raster`] (image and grid operations), [`mesh`],
//! [`plot`] (SVG plots of error against time) and [`rng`]. [`synth`] renders capture folders
//! with exact ground truth; [`bench`] runs the
//! pipeline over captures. No module uses one later in this order (`tests/layering.rs`).
//! Frames and units: `docs/conventions.md`.

pub mod bench;
pub mod bvh;
pub mod calib;
pub mod capture;
pub mod eval;
pub mod export;
pub mod geom;
pub mod ground;
pub mod io;
pub mod masks;
pub mod mesh;
pub mod pipeline;
pub mod plot;
pub mod raster;
pub mod recon;
pub mod rig;
pub mod rng;
pub mod synth;
