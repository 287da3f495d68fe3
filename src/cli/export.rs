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
    if path.as_os_str() == "-" {
        export(&vf, args.format, &mut std::io::stdout().lock())?;
        return Ok(());
    }
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    // Written beside and renamed: a reader never sees half a file.
    let partial = path.with_extension(format!("{}.partial", args.format.extension()));
    let mut file = std::io::BufWriter::new(
        std::fs::File::create(&partial).with_context(|| format!("creating {}", partial.display()))?,
    );
    export(&vf, args.format, &mut file).with_context(|| format!("writing {}", partial.display()))?;
    std::io::Write::flush(&mut file)?;
    drop(file);
    std::fs::rename(&partial, &path).with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {} ({} value function, {:?})", path.display(), args.function, args.format);
    Ok(())
}
