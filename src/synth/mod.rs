//! TODO: synth stage.
