//! `cyclesafe export value`: a value function for numpy, MATLAB or a spreadsheet.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};

use crate::app::LoadedValue;
use crate::artifact::export::{ExportFormat, export};
use crate::config::Config;
use crate::reach::ValueFunctionName;

/// `cyclesafe export ...`.
#[derive(Debug, Subcommand)]
pub enum ExportCommand {
    /// A value function with its grid: `.npz` (numpy), `.mat` (MATLAB, level 5) or long CSV.
    Value(ExportValueArgs),
}

/// Options of `cyclesafe export value`.
#[derive(Debug, Args)]
pub struct ExportValueArgs {
    /// Which value function: nominal or comfort.
    #[arg(long, default_value = "nominal")]
    pub function: ValueFunctionName,
    /// npz, mat or csv.
    #[arg(long, value_enum, default_value = "npz")]
    pub format: ExportFormat,
    /// Where to write (`-`: standard output); default `<artifacts>/exports/value_<name>.<ext>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `cyclesafe export ...`.
pub fn run(config: &Config, cmd: &ExportCommand) -> Result<()> {
    let ExportCommand::Value(args) = cmd;
    let vf = LoadedValue::load(config, args.function)?.value;
    let path = args.out.clone().unwrap_or_else(|| {
        config.artifacts_dir().join("exports").join(format!("value_{}.{}", args.function, args.format.extension()))
    });
    if args.out.is_none() {
        // The default place is the project's own: its folder is made.
        let dir = path.parent().unwrap_or(config.artifacts_dir());
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let written = super::output::write_output(&path, |out| Ok(export(&vf, args.format, out)?))?;
    if written != super::output::Written::Stdout {
        println!("wrote {written} ({} value function, {:?})", args.function, args.format);
    }
    Ok(())
}
