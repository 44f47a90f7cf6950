//! TODO: eval stage.
