//! The report stage's declaration of what it reads ([`report_reads`], its cache key); the report
//! itself is [`crate::pipeline::report::write_report`].

use crate::capture::Capture;
use crate::pipeline::cache::Reads;
use crate::pipeline::{Settings, Stage};

/// The stages whose outputs the report stage reads.
pub const REPORT_UPSTREAM: &[Stage] =
    &[Stage::Calibration, Stage::Masks, Stage::Reconstruction, Stage::Export, Stage::Evaluation];

/// What the report reads: every earlier stage's outputs; the capture's folder as it is now
/// (the report names it); `capture.toml`; the names in `lights/`, `calib/`, `lightcal/` and
/// `masks/` (it counts them); `gt/` (the error maps); and every setting of the run.
pub fn report_reads(cap: &Capture, settings: &Settings) -> Reads {
    let names = |v: &[crate::capture::NamedImage]| v.iter().map(|i| i.name.clone()).collect::<Vec<_>>();
    let mut r = Reads { upstream: REPORT_UPSTREAM, ..Reads::default() };
    r.files([cap.root.join("capture.toml")]).files(super::eval::gt_files(cap));
    r.names = vec![
        ("lights", names(&cap.lights)),
        ("calib", names(&cap.calib)),
        ("lightcal", names(&cap.lightcal)),
        ("masks", names(&cap.masks)),
    ];
    r.setting("capture folder", cap.root.display().to_string());
    r.setting("settings", serde_json::to_string(settings).unwrap_or_default());
    r
}
