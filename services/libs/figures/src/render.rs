//! One drawing, two files: the same `draw` on a bitmap (encoded as PNG) and on SVG.

use crate::{FigureError, FigureFiles};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::io::Write;
use std::path::Path;
use std::sync::OnceLock;

pub(crate) type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// A figure: its size and how to draw it on any plotters backend.
pub(crate) trait Figure {
    fn size_px(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static;
}

static FONT: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");

/// Registers the embedded font as plotters' `sans-serif` (once per process).
fn ensure_font() -> Result<(), FigureError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(FigureError::Font)
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> FigureError + '_ {
    move |source| FigureError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Draws `fig` and writes `dir/name.png` and `dir/name.svg`.
pub(crate) fn write_figure(
    dir: &Path,
    name: &str,
    title: &str,
    fig: &impl Figure,
) -> Result<FigureFiles, FigureError> {
    ensure_font()?;
    let (w, h) = fig.size_px();
    let draw_err = |e: Box<dyn std::error::Error>| FigureError::Draw {
        figure: name.to_string(),
        message: e.to_string(),
    };
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        fig.draw(&root).map_err(draw_err)?;
        root.present().map_err(|e| draw_err(Box::new(e)))?;
    }
    let png_path = dir.join(format!("{name}.png"));
    write_png(&png_path, w, h, &rgb)?;

    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        fig.draw(&root).map_err(draw_err)?;
        root.present().map_err(|e| draw_err(Box::new(e)))?;
    }
    let svg_path = dir.join(format!("{name}.svg"));
    std::fs::write(&svg_path, svg).map_err(io_err(&svg_path))?;
    Ok(FigureFiles {
        name: name.to_string(),
        title: title.to_string(),
        png: png_path,
        svg: svg_path,
        size_px: (w, h),
    })
}

fn write_png(path: &Path, w: u32, h: u32, rgb: &[u8]) -> Result<(), FigureError> {
    let png_err = |e: png::EncodingError| match e {
        png::EncodingError::IoError(source) => FigureError::Io {
            path: path.to_path_buf(),
            source,
        },
        other => FigureError::Png {
            path: path.to_path_buf(),
            message: other.to_string(),
        },
    };
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    let mut out = std::io::BufWriter::new(file);
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Balanced);
        let mut writer = enc.write_header().map_err(png_err)?;
        writer.write_image_data(rgb).map_err(png_err)?;
        writer.finish().map_err(png_err)?;
    }
    out.flush().map_err(io_err(path))
}
