//! Reconstruction: the object's signed distance field from shadow-ray supervision.

pub mod grid;

pub use grid::SdfGrid;
