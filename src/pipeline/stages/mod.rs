//! One module per stage: the stage's function, its output type, and the functions that
//! write its outputs into `OUT` and read them back. [`crate::pipeline`] re-exports them all.

pub mod calibrate;
pub mod eval;
pub mod export;
pub mod masks;
pub mod recon;
