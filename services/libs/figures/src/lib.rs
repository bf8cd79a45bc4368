//! The paper's figures (3 to 7) and the report page, drawn from the product's own runs.
//!
//! The data are [`tms_evaluation`]'s traces and campaigns; this crate only draws them.
//! Every figure is written twice, as PNG and SVG, from the same drawing code. Text is
//! rendered with DejaVu Sans embedded in the crate (`fonts/`, Bitstream Vera licence), so
//! no system font, fontconfig or freetype is needed. What each figure shows: README.md
//! beside this crate.

mod commissioning;
mod figures;
mod plot;
mod render;
pub mod report;

pub use commissioning::write_commissioning;
pub use figures::{
    write_estimates, write_fault_free_residuals, write_fault_grid, write_linearisation,
    write_projection_vs_plain, write_sweeps, Sweep,
};
pub use report::{figure_count, write_report, ReportInputs, ReportPaths};

use std::path::PathBuf;

/// A figure written to disk.
#[derive(Debug, Clone, PartialEq)]
pub struct FigureFiles {
    /// File stem, e.g. `fig5-fault-free-residuals`.
    pub name: String,
    /// What the figure shows, one line (the report's caption).
    pub title: String,
    pub png: PathBuf,
    pub svg: PathBuf,
    /// Width and height in pixels (the SVG's view box too).
    pub size_px: (u32, u32),
}

#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error("drawing figure `{figure}`: {message}")]
    Draw { figure: String, message: String },
    #[error("encoding {}: {message}", path.display())]
    Png { path: PathBuf, message: String },
    #[error("cannot write {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the embedded font does not parse")]
    Font,
    #[error("nothing to draw for `{0}`")]
    NoData(String),
}
