//! One module per stage: the stage's function, its output type, the functions that write its
//! outputs into `OUT` and read them back, and `reads`, the declaration of the capture files,
//! settings and upstream outputs it reads (the stage's cache key, [`crate::pipeline::cache`]).
//! [`crate::pipeline`] re-exports them all.

pub mod calibrate;
pub mod eval;
pub mod export;
pub mod masks;
pub mod recon;
pub mod report;
