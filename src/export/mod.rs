//! TODO: export stage.
