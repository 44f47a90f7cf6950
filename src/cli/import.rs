//! `umbra import deepshadow SCENE_DIR -o CAPTURE`: a public dataset scene as a capture folder.

use std::path::PathBuf;

use anyhow::Result;

/// Arguments of `umbra import`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub format: Format,
}

/// The dataset layouts umbra can import.
#[derive(Debug, clap::Subcommand)]
pub enum Format {
    /// A DeepShadow scene folder (params.json, all_object_lights.txt, 0/).
    Deepshadow {
        /// The scene folder.
        scene: PathBuf,
        /// The capture folder to write.
        #[arg(short, long, alias = "output")]
        out: PathBuf,
    },
}

pub fn run(a: Args) -> Result<()> {
    match a.format {
        Format::Deepshadow { scene, out } => {
            let rep = umbra::eval::deepshadow::import(&scene, &out)?;
            let c = &rep.camera;
            super::say!(
                "imported {} lights, {} x {}, fx {} cx {} cy {} into {}",
                rep.lights,
                rep.size.0,
                rep.size.1,
                c.fx,
                c.cx,
                c.cy,
                out.display()
            );
            Ok(())
        }
    }
}
