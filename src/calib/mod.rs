//! TODO: calib stage.
