//! `cyclesafe plot ...`: pictures from the artifacts.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;

use crate::artifact;
use crate::config::{ComfortMapSource, Config, ValueFunctionName};
use crate::plot::value_slice::{SlicePanel, render_value_slice};

/// Plots.
#[derive(Debug, Subcommand)]
pub enum PlotCommand {
    /// V over (dx, dv) at one lateral range with the zero level set, one panel per value
    /// function (the paper's Figure 1).
    ValueSlice {
        /// Lateral range of the slice [m].
        #[arg(long, default_value_t = 1.5, allow_negative_numbers = true)]
        dy: f64,
        /// Output file (.png or .svg); default `<artifacts>/plots/value_slice_dy<dy>.png`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Reconstruction-error distributions of safe and dangerous test states with the
    /// comfort model's threshold.
    ComfortErrors {
        /// Output file (.png or .svg); default `<artifacts>/plots/comfort_errors.png`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

fn ensure_parent(path: &std::path::Path) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    Ok(())
}

/// Runs `cyclesafe plot ...`.
pub fn run(config: &Config, cmd: &PlotCommand) -> Result<()> {
    match cmd {
        PlotCommand::ValueSlice { dy, out } => {
            let dir = config.artifacts_dir();
            let (nominal, _) = artifact::load_value_function(dir, ValueFunctionName::Nominal, config)?;
            let comfort = if config.comfort.map == ComfortMapSource::None {
                None
            } else {
                Some(artifact::load_value_function(dir, ValueFunctionName::Comfort, config)?.0)
            };
            let mut panels = vec![SlicePanel { title: "nominal (Fisac '19)".into(), value: &nominal, baseline: None }];
            if let Some(c) = &comfort {
                panels.push(SlicePanel { title: "comfort-aware".into(), value: c, baseline: Some(&nominal) });
            }
            let path = out.clone().unwrap_or_else(|| dir.join("plots").join(format!("value_slice_dy{dy}.png")));
            ensure_parent(&path)?;
            render_value_slice(&path, *dy, &panels)?;
            println!("wrote {}", path.display());
            Ok(())
        }
        PlotCommand::ComfortErrors { out } => {
            if config.comfort.map != ComfortMapSource::Learned {
                println!("no comfort model to plot: comfort.map is not \"learned\"");
                return Ok(());
            }
            let dir = config.artifacts_dir();
            let meta = crate::artifact::comfort_artifact::read_comfort_meta(dir)?;
            let path = out.clone().unwrap_or_else(|| dir.join("plots").join("comfort_errors.png"));
            ensure_parent(&path)?;
            crate::plot::comfort_errors::render_comfort_errors(&path, &meta.report.test_errors, meta.threshold)?;
            println!("wrote {}", path.display());
            Ok(())
        }
    }
}
