//! `umbra completions SHELL`: shell completions, or with `man` the man page (roff), on stdout.

use anyhow::Result;
use clap::CommandFactory;

/// What to write.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Target {
    /// Bash completions.
    Bash,
    /// Zsh completions.
    Zsh,
    /// Fish completions.
    Fish,
    /// PowerShell completions.
    Powershell,
    /// Elvish completions.
    Elvish,
    /// The man page, umbra(1).
    Man,
}

/// Arguments of `umbra completions`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The shell, or `man` for the man page.
    #[arg(value_enum)]
    pub shell: Target,
}

pub fn run(a: Args) -> Result<()> {
    use clap_complete::Shell;
    let mut cmd = super::Cli::command();
    let shell = match a.shell {
        Target::Bash => Shell::Bash,
        Target::Zsh => Shell::Zsh,
        Target::Fish => Shell::Fish,
        Target::Powershell => Shell::PowerShell,
        Target::Elvish => Shell::Elvish,
        Target::Man => {
            clap_mangen::Man::new(cmd).render(&mut std::io::stdout())?;
            return Ok(());
        }
    };
    clap_complete::generate(shell, &mut cmd, "umbra", &mut std::io::stdout());
    Ok(())
}
