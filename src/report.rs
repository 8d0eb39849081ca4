//! `formation report`: the paper's figures (section 4, Figs. 4–6) and a readable summary of
//! any run, from the two files every run leaves behind, its trace (`trace.parquet` or
//! `trace.csv`) and `summary.json`.
//!
//! The same code serves `simulate --report`, `fly` and `report --compare`; it reads only
//! those two files (never the mission or the simulator), so a real flight reports like a
//! simulated one. Drawing is plotters only, with the DejaVu Sans font embedded, so no
//! system font, Python or external program is needed.
//!
//! # Layout
//! - `trace.rs`: fast CSV reading by header name of the columns the report draws, picked
//!   from the writers' table (`record::COLUMNS`); Euler 1-2-3, attitude error,
//!   resampling.
//! - `parquet.rs`: Parquet reading into the same columns.
//! - `run.rs`: one run directory read, with the derived series (distances, errors); its
//!   mission clock (`run/clock.rs`: a flight's paused intervals, leg times in flight time).
//! - `decimate.rs`: `decimate_min_max`, the envelope-keeping decimation of time series.
//! - `plot.rs`: the figures, on any plotters backend.
//! - `markdown.rs`: `report.md` and `compare.md`.

mod decimate;
pub(crate) mod heatmap;
mod markdown;
mod merge;
mod parquet;
#[cfg(test)]
mod paused;
mod plot;
mod run;
#[cfg(test)]
mod synthetic;
mod trace;

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::OnceLock;

use plot::{render_file, Figure};
use run::Run;

use crate::mission::VehicleName;

/// DejaVu Sans (Bitstream Vera licence, free to embed): every label renders the same on
/// every machine, Greek letters and symbols (‖, ⊗, ·) included. Combining marks are avoided
/// in plot text: plotters' ab_glyph renderer ignores glyph bearings and misplaces them.
const FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Image format of the report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum ImageFormat {
    /// PNG raster images.
    #[default]
    Png,
    /// SVG vector images.
    Svg,
}

impl ImageFormat {
    /// File extension, without the dot.
    pub(crate) fn extension(self) -> &'static str {
        match self {
            ImageFormat::Png => "png",
            ImageFormat::Svg => "svg",
        }
    }
}

impl fmt::Display for ImageFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.extension())
    }
}

impl FromStr for ImageFormat {
    type Err = ReportError;

    /// Reads `png` or `svg` (any case).
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        match text.to_ascii_lowercase().as_str() {
            "png" => Ok(ImageFormat::Png),
            "svg" => Ok(ImageFormat::Svg),
            _ => Err(ReportError::UnknownFormat(text.to_string())),
        }
    }
}

/// What to draw and how.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReportOptions {
    /// Vehicle of the position and attitude figures (its id, from 1, the paper shows 2; on a
    /// mission's networks `NAME/ID`); `None`: the first vehicle of the trace.
    pub vehicle: Option<VehicleName>,
    /// Image format.
    pub format: ImageFormat,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self { vehicle: None, format: ImageFormat::Png }
    }
}

/// Why a report could not be made. Each names the file and the bad value. An operating
/// system's error is the [`source`](std::error::Error::source) only, not repeated in the
/// message, so a report of the whole chain (`{:#}`) says it once.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be read or written.
    #[error("cannot access {}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The directory holds a trace but no `summary.json`: its run was stopped before it
    /// wrote one (`simulate` writes it before its first step, `fly` at its end on every path
    /// but a kill).
    #[error(
        "{} holds {trace} but no summary.json, which its run writes (simulate before its first step, fly at its \
         end): it was stopped before writing it (a killed flight), and the report needs its geometry",
        .dir.display()
    )]
    NoSummary {
        /// The run directory.
        dir: PathBuf,
        /// The trace file found, by name.
        trace: String,
    },
    /// A cell of the trace is not what its column needs.
    #[error("{}, line {line}, column `{column}`: {message}", .path.display())]
    Csv {
        /// The trace file.
        path: PathBuf,
        /// 1-based line number (the header is line 1).
        line: usize,
        /// Header name of the column.
        column: String,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// A Parquet trace could not be read (not Parquet, no footer, corrupt).
    #[error("{}: {message}", .path.display())]
    Parquet {
        /// The trace file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A value of a Parquet trace is not what its column needs.
    #[error("{}, row {row}, column `{column}`: {message}", .path.display())]
    ParquetRow {
        /// The trace file.
        path: PathBuf,
        /// 1-based row number.
        row: usize,
        /// Name of the column.
        column: String,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// The summary says its run wrote no trace.
    #[error(
        "{}: run {run_id} was written without a trace (simulate --no-trace), so there is nothing to draw",
        .path.display()
    )]
    NoTrace {
        /// The summary file.
        path: PathBuf,
        /// The summary's run id.
        run_id: String,
    },
    /// The trace and the summary are of different runs.
    #[error(
        "{} is of run {trace_run}, but {} is of run {summary_run}: the two files are not of one run",
        .trace.display(), .summary.display()
    )]
    RunMismatch {
        /// The trace file.
        trace: PathBuf,
        /// Its run id.
        trace_run: String,
        /// The summary file.
        summary: PathBuf,
        /// Its run id.
        summary_run: String,
    },
    /// The trace header lacks a column the report needs.
    #[error(
        "{}: the header has no column `{column}` (the report needs t_s, vehicle, x_m..z_m, \
         qw..qz, ref_x_m..ref_z_m, ref_qw..ref_qz, cmd_x_m..cmd_z_m and cmd_p1..cmd_p3)",
        .path.display()
    )]
    MissingColumn {
        /// The trace file.
        path: PathBuf,
        /// The missing header name.
        column: String,
    },
    /// The trace has a header but no data row.
    #[error("{}: no data rows after the header", .path.display())]
    EmptyTrace {
        /// The trace file.
        path: PathBuf,
    },
    /// `summary.json` is not valid JSON or lacks a required field.
    #[error("{}: {message}", .path.display())]
    Json {
        /// The summary file.
        path: PathBuf,
        /// serde_json's message, with line and column.
        message: String,
    },
    /// The chosen vehicle is not in the trace.
    #[error("vehicle {vehicle} is not in the trace; vehicles in the trace: {}", id_list(.available))]
    UnknownVehicle {
        /// The vehicle asked for.
        vehicle: VehicleName,
        /// The vehicles of the trace.
        available: Vec<VehicleName>,
    },
    /// A formation pair of the summary names a vehicle that is not in the trace.
    #[error(
        "{}: pair {}–{} names vehicle {vehicle}, which is not in the trace; vehicles in the trace: {}",
        .path.display(), .pair[0], .pair[1], id_list(.available)
    )]
    UnknownPairVehicle {
        /// The summary file.
        path: PathBuf,
        /// The pair.
        pair: [VehicleName; 2],
        /// The vehicle that is missing.
        vehicle: VehicleName,
        /// The vehicles of the trace.
        available: Vec<VehicleName>,
    },
    /// Run directories that cannot be merged as shards of one flight.
    #[error("cannot merge: {message}")]
    Merge {
        /// What differs, naming the directories.
        message: String,
    },
    /// plotters failed to draw or to write an image.
    #[error("cannot draw {}: {message}", .path.display())]
    Plot {
        /// The image file.
        path: PathBuf,
        /// plotters' message.
        message: String,
    },
    /// The embedded font could not be registered with plotters.
    #[error("the embedded font assets/DejaVuSans.ttf is not a valid font")]
    Font,
    /// An image format name other than png or svg.
    #[error("unknown image format `{0}`; allowed: png, svg")]
    UnknownFormat(String),
    /// `write_comparison` was given no directory.
    #[error("no run directories to compare; give at least one")]
    NoRuns,
}

fn id_list(ids: &[VehicleName]) -> String {
    if ids.is_empty() {
        return "none".to_string();
    }
    ids.iter().map(VehicleName::to_string).collect::<Vec<_>>().join(", ")
}

/// Registers the embedded font as plotters' "sans-serif" once per process.
fn register_font() -> Result<(), ReportError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, FONT_BYTES).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(ReportError::Font)
    }
}

fn write_text(path: &Path, text: &str) -> Result<(), ReportError> {
    std::fs::write(path, text).map_err(|source| ReportError::Io { path: path.to_path_buf(), source })
}

/// Renders the figures, one thread each: plotting and PNG encoding are the bulk of the
/// time and the figures are independent.
fn render_all(figures: &[(Figure<'_>, PathBuf)], format: ImageFormat) -> Result<(), ReportError> {
    std::thread::scope(|scope| {
        let handles: Vec<_> =
            figures.iter().map(|(figure, path)| scope.spawn(move || render_file(path, format, figure))).collect();
        handles.into_iter().zip(figures).try_for_each(|(handle, (_, path))| {
            handle.join().unwrap_or_else(|_| {
                Err(ReportError::Plot { path: path.clone(), message: "the drawing thread panicked".to_string() })
            })
        })
    })
}

/// Reads DIR/summary.json and the trace it names (DIR/trace.parquet, else DIR/trace.csv),
/// writes the images and report.md into DIR; returns the paths written.
///
/// Images: `formation`, `position` and `attitude` (the paper's Figs. 4–6, the last two for
/// `options.vehicle`, by default the trace's first), `separation` and `errors`, as `.png`
/// or `.svg`.
pub fn write_report(dir: &Path, options: &ReportOptions) -> Result<Vec<PathBuf>, ReportError> {
    let run = Run::load(dir)?;
    render_report(&run, dir, options)
}

/// The images and report.md of `run`, written into `dir`; the paths written.
fn render_report(run: &Run, dir: &Path, options: &ReportOptions) -> Result<Vec<PathBuf>, ReportError> {
    register_font()?;
    // A trace has at least one row, so a first vehicle.
    let vehicle =
        options.vehicle.clone().unwrap_or_else(|| run.trace.vehicles.first().map(|v| v.id.clone()).unwrap_or_default());
    let index = run.trace.index_of(&vehicle)?;
    let figures = [
        (Figure::Formation(run), "Formation: paths, shape and pair distances (paper Fig. 4)".to_string()),
        (
            Figure::Position(run, index),
            format!("Position of vehicle {vehicle}: tracking, command r̄, force (paper Fig. 5)"),
        ),
        (
            Figure::Attitude(run, index),
            format!("Attitude of vehicle {vehicle}: tracking, command p̄, torque (paper Fig. 6)"),
        ),
        (Figure::Separation(run), "Minimum separation".to_string()),
        (Figure::Errors(run), "Shape, position and attitude errors (log scale)".to_string()),
    ];
    let extension = options.format.extension();
    let mut images = Vec::new();
    let mut jobs = Vec::new();
    for (figure, caption) in figures {
        let file = format!("{}.{extension}", figure.stem());
        jobs.push((figure, dir.join(&file)));
        images.push((file, caption));
    }
    render_all(&jobs, options.format)?;
    let image_refs: Vec<(String, &str)> =
        images.iter().map(|(file, caption)| (file.clone(), caption.as_str())).collect();
    let report_path = dir.join("report.md");
    write_text(&report_path, &markdown::report(run, &vehicle, &image_refs))?;
    let mut written: Vec<PathBuf> = jobs.into_iter().map(|(_, path)| path).collect();
    written.push(report_path);
    Ok(written)
}

/// Draws `map` into `path` (PNG or SVG, by `format`).
pub(crate) fn write_heatmap(map: &heatmap::HeatMap, path: &Path, format: ImageFormat) -> Result<(), ReportError> {
    use plotters::prelude::IntoDrawingArea;
    register_font()?;
    let plot_error = |error: plot::PlotError| ReportError::Plot { path: path.to_path_buf(), message: error.0 };
    let size = plot::SINGLE_SIZE;
    match format {
        ImageFormat::Png => {
            let root = plotters::prelude::BitMapBackend::new(path, size).into_drawing_area();
            map.draw(&root).map_err(plot_error)?;
            root.present().map_err(|e| plot_error(e.into()))?;
        }
        ImageFormat::Svg => {
            let root = plotters::prelude::SVGBackend::new(path, size).into_drawing_area();
            map.draw(&root).map_err(plot_error)?;
            root.present().map_err(|e| plot_error(e.into()))?;
        }
    }
    Ok(())
}

pub use merge::write_merged;

/// Side-by-side error plots and table of several runs; writes into `out_dir`
/// (compare.png|svg + compare.md); returns paths.
///
/// Each run is labelled by its settings (e.g. `gsmc / rotors / sign`); two runs with the
/// same settings get their directory name appended.
pub fn write_comparison(dirs: &[PathBuf], out_dir: &Path, format: ImageFormat) -> Result<Vec<PathBuf>, ReportError> {
    if dirs.is_empty() {
        return Err(ReportError::NoRuns);
    }
    register_font()?;
    let mut runs = dirs.iter().map(|dir| Run::load(dir)).collect::<Result<Vec<_>, _>>()?;
    let labels: Vec<String> = runs.iter().map(|r| r.label.clone()).collect();
    for (k, run) in runs.iter_mut().enumerate() {
        let shared = labels.iter().filter(|l| **l == labels[k]).count() > 1;
        if shared {
            let name = run
                .dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| run.dir.display().to_string());
            run.label =
                if run.label == name { format!("{name} ({})", k + 1) } else { format!("{} ({name})", run.label) };
        }
    }
    std::fs::create_dir_all(out_dir).map_err(|source| ReportError::Io { path: out_dir.to_path_buf(), source })?;
    let figure = Figure::Compare(&runs);
    let file = format!("{}.{}", figure.stem(), format.extension());
    let image_path = out_dir.join(&file);
    render_file(&image_path, format, &figure)?;
    let markdown_path = out_dir.join("compare.md");
    write_text(&markdown_path, &markdown::comparison(&runs, &file))?;
    Ok(vec![image_path, markdown_path])
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use plotters::prelude::*;

    use super::plot::{draw_panel, render_rgb, Figure, Panel, Stroke};
    use super::run::Run;
    use super::synthetic::SyntheticRun;
    use super::trace::Trace;
    use super::*;
    use crate::summary::Summary;

    fn run_from(synthetic: &SyntheticRun) -> Run {
        let trace = Trace::parse(Path::new("trace.csv"), &synthetic.trace_csv()).expect("trace parses");
        let summary: Summary = serde_json::from_str(&synthetic.summary_json()).expect("summary parses");
        Run::new(Path::new("synthetic"), summary, trace).expect("run derives")
    }

    /// Variance of the pixel intensities and the fraction of pixels that are not white.
    fn pixel_stats(rgb: &[u8]) -> (f64, f64) {
        let n = (rgb.len() / 3) as f64;
        let intensity = |p: &[u8]| (f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])) / 3.0;
        let mean = rgb.chunks_exact(3).map(intensity).sum::<f64>() / n;
        let variance = rgb.chunks_exact(3).map(|p| (intensity(p) - mean).powi(2)).sum::<f64>() / n;
        let inked = rgb.chunks_exact(3).filter(|p| p != &[255, 255, 255]).count() as f64 / n;
        (variance, inked)
    }

    #[test]
    fn every_figure_renders_into_a_buffer_and_is_not_blank() {
        register_font().expect("font registers");
        for record_wrench in [true, false] {
            let run = run_from(&SyntheticRun { duration_s: 2.0, record_wrench, ..SyntheticRun::default() });
            let index = run.trace.index_of(&2.into()).expect("vehicle 2");
            let runs = [run_from(&SyntheticRun::default())];
            let figures = [
                Figure::Formation(&run),
                Figure::Position(&run, index),
                Figure::Attitude(&run, index),
                Figure::Separation(&run),
                Figure::Errors(&run),
                Figure::Compare(&runs),
            ];
            for figure in &figures {
                let (rgb, size) = render_rgb(figure).expect("figure renders");
                assert_eq!(rgb.len(), size.0 as usize * size.1 as usize * 3);
                let (variance, inked) = pixel_stats(&rgb);
                assert!(
                    variance > 300.0 && inked > 0.02,
                    "{} looks blank: variance {variance:.0}, inked {:.1} %",
                    figure.stem(),
                    100.0 * inked
                );
            }
        }
    }

    #[test]
    fn a_chattering_signal_renders_as_a_filled_band() {
        register_font().expect("font registers");
        let t_s: Vec<f64> = (0..10_000).map(|i| f64::from(i) * 1e-3).collect();
        let y: Vec<f64> = (0..10_000).map(|i| if i % 2 == 0 { 20.0 } else { -20.0 }).collect();
        let band = RGBColor(255, 127, 14);
        let (width, height) = (500u32, 350u32);
        let mut rgb = vec![0u8; width as usize * height as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
            root.fill(&WHITE).expect("fill");
            let panel = Panel::new("chattering", "p1 (-)").line("", &t_s, &y, band, Stroke::Solid);
            draw_panel(&root, &panel).expect("panel draws");
            root.present().expect("present");
        }
        let band_pixels =
            rgb.chunks_exact(3).filter(|p| p[0] == band.0 && p[1] == band.1 && p[2] == band.2).count() as f64;
        // The plot area is roughly 400 × 250 px and the band spans ~88 % of its height.
        let fraction = band_pixels / f64::from(width * height);
        assert!(fraction > 0.35, "band covers only {:.1} % of the image", 100.0 * fraction);
    }

    #[test]
    fn image_format_names() {
        assert_eq!("SVG".parse::<ImageFormat>().ok(), Some(ImageFormat::Svg));
        let error = "jpeg".parse::<ImageFormat>().expect_err("not a format").to_string();
        assert!(error.contains("jpeg") && error.contains("png, svg"), "{error}");
        assert_eq!(ReportOptions::default().vehicle, None);
    }

    #[test]
    fn an_unknown_vehicle_lists_the_available_ones() {
        let run = run_from(&SyntheticRun { duration_s: 0.2, ..SyntheticRun::default() });
        let error = run.trace.index_of(&7.into()).expect_err("no vehicle 7").to_string();
        assert!(error.contains("vehicle 7") && error.contains("1, 2, 3"), "{error}");
    }

    #[test]
    fn derived_series_match_the_geometry() {
        let run = run_from(&SyntheticRun { duration_s: 4.0, ..SyntheticRun::default() });
        // After t2 = 3 s the synthetic vehicles hold the paper's shape within millimetres.
        let after = run.t_s.partition_point(|&t| t < 3.2);
        let shape_max = run.shape_error_m[after..].iter().fold(0.0f64, |a, b| a.max(*b));
        assert!(shape_max < 0.02, "shape error {shape_max}");
        assert!(run.min_separation_m.iter().all(|d| *d > 0.5));
        assert_eq!(run.all_pair_distances_m.len(), 3);
    }
}
