//! Anytime curves as PNG, drawn with `plotters` (bitmap backend, text by `ab_glyph` in the
//! DejaVu Sans face the `dejavu` crate embeds, so no system font is needed).

use super::report::{EvalReport, Record};
use image::{Rgb, RgbImage};
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Why a plot could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The PNG could not be encoded or written.
    #[error("cannot write {path}")]
    Write {
        /// The PNG's path.
        path: PathBuf,
        /// The encoder's error.
        source: image::ImageError,
    },
    /// `plotters` failed to lay out or draw the chart.
    #[error("drawing the chart `{title}`: {reason}")]
    Draw {
        /// The chart's title.
        title: String,
        /// The drawing backend's error, for people.
        reason: String,
    },
}

/// One line of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// `(x, y)` points, joined in order.
    pub points: Vec<(f64, f64)>,
    /// A dashed horizontal reference line (the pre-fill alone).
    pub level: Option<f64>,
}

/// A line chart.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Caption above the chart.
    pub title: String,
    /// Name of the x axis.
    pub x_label: String,
    /// Name of the y axis.
    pub y_label: String,
    /// x on a log2 axis, ticks at the data's x values.
    pub log2_x: bool,
    /// The lines, each in its own colour.
    pub series: Vec<Series>,
    /// A line of text under the chart (e.g. what the dashed lines mean).
    pub note: Option<String>,
}

const COLOURS: [RGBColor; 10] = [
    RGBColor(0, 0, 0),
    RGBColor(220, 40, 40),
    RGBColor(0, 80, 200),
    RGBColor(0, 160, 0),
    RGBColor(160, 0, 160),
    RGBColor(200, 140, 0),
    RGBColor(0, 150, 150),
    RGBColor(120, 120, 0),
    RGBColor(110, 110, 110),
    RGBColor(240, 100, 180),
];

/// The chart font, registered once from the embedded DejaVu Sans.
fn font_family() -> &'static str {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    REGISTERED.get_or_init(|| {
        let ok =
            plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular()).is_ok();
        if !ok {
            tracing::warn!("the embedded chart font did not load; chart text will be missing");
        }
        ok
    });
    "sans-serif"
}

impl Chart {
    /// Draws the chart into a `width × height` image.
    pub fn render(&self, width: u32, height: u32) -> Result<RgbImage, PlotError> {
        let mut buffer = vec![255u8; width as usize * height as usize * 3];
        self.draw(&mut buffer, width, height)
            .map_err(|reason| PlotError::Draw { title: self.title.clone(), reason })?;
        RgbImage::from_raw(width, height, buffer)
            .ok_or_else(|| PlotError::Draw { title: self.title.clone(), reason: "buffer size".into() })
    }

    fn draw(&self, buffer: &mut [u8], width: u32, height: u32) -> Result<(), String> {
        let err = |e: &dyn std::fmt::Display| e.to_string();
        let family = font_family();
        // x on a log2 axis is drawn as log2(x) on a linear one, labelled 2^v.
        let fx = |x: f64| if self.log2_x { x.max(1e-9).log2() } else { x };
        let xs: Vec<f64> = self.series.iter().flat_map(|s| s.points.iter().map(|p| fx(p.0))).collect();
        let (x0, x1) = match (xs.iter().copied().reduce(f64::min), xs.iter().copied().reduce(f64::max)) {
            (Some(a), Some(b)) if b > a => (a, b),
            (Some(a), _) => (a - 1.0, a + 1.0),
            _ => (0.0, 1.0),
        };
        let y1 = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1).chain(s.level))
            .filter(|v| v.is_finite())
            .reduce(f64::max)
            .unwrap_or(1.0)
            .max(1e-6)
            * 1.08;
        let root = BitMapBackend::with_buffer(buffer, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, (family, 22))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(56)
            .build_cartesian_2d(x0..x1, 0.0..y1)
            .map_err(|e| err(&e))?;
        let log2 = self.log2_x;
        // Rounded: a tick at 0.1 · 3 would print as 0.30000000000000004.
        let x_label = move |v: &f64| {
            if log2 {
                format!("{}", 2f64.powf(*v).round())
            } else {
                format!("{}", (v * 1e3).round() / 1e3)
            }
        };
        let mut mesh = chart.configure_mesh();
        mesh.x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .x_label_formatter(&x_label)
            .label_style((family, 14))
            .axis_desc_style((family, 15))
            .light_line_style(RGBColor(235, 235, 235));
        if log2 {
            mesh.x_labels((x1 - x0).round() as usize + 1);
        }
        mesh.draw().map_err(|e| err(&e))?;
        for (n, s) in self.series.iter().enumerate() {
            let colour = COLOURS[n % COLOURS.len()];
            let points: Vec<(f64, f64)> =
                s.points.iter().filter(|p| p.1.is_finite()).map(|&(x, y)| (fx(x), y)).collect();
            chart
                .draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))
                .map_err(|e| err(&e))?
                .label(s.name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], colour.stroke_width(2)));
            chart
                .draw_series(points.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                .map_err(|e| err(&e))?;
            if let Some(level) = s.level.filter(|v| v.is_finite()) {
                chart
                    .draw_series(DashedLineSeries::new(vec![(x0, level), (x1, level)], 6, 5, colour.into()))
                    .map_err(|e| err(&e))?;
            }
        }
        let mut legend = chart.configure_series_labels();
        legend
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK);
        legend.label_font((family, 13)).draw().map_err(|e| err(&e))?;
        if let Some(note) = &self.note {
            root.draw(&Text::new(note.as_str(), (70, height as i32 - 18), (family, 13).into_font()))
                .map_err(|e| err(&e))?;
        }
        root.present().map_err(|e| err(&e))
    }
}

/// Labels of the records in first-seen order.
fn labels<'a>(records: impl Iterator<Item = &'a Record>) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for r in records {
        if !out.contains(&r.label) {
            out.push(r.label.clone());
        }
    }
    out
}

/// EPE vs iterations per guidance / sparsity (log2 axis); the pre-fill alone dashed.
pub fn anytime_chart(report: &EvalReport) -> Option<Chart> {
    let series: Vec<Series> = labels(report.iteration_records())
        .into_iter()
        .map(|label| {
            let rows: Vec<&Record> = report.iteration_records().filter(|r| r.label == label).collect();
            let epe = |r: &Record| r.all.map(|m| m.epe).unwrap_or(f64::NAN);
            Series {
                points: rows
                    .iter()
                    .filter(|r| r.iters > Some(0))
                    .map(|r| (r.iters.unwrap_or(0) as f64, epe(r)))
                    .collect(),
                level: rows.iter().find(|r| r.iters == Some(0)).map(|r| epe(r)),
                name: label,
            }
        })
        .filter(|s| !s.points.is_empty() || s.level.is_some())
        .collect();
    if series.is_empty() {
        return None;
    }
    Some(Chart {
        title: format!("EPE vs iterations, {} ({} frames)", report.format, report.frames),
        x_label: "iterations t (log2)".into(),
        y_label: "EPE px".into(),
        log2_x: true,
        note: series.iter().any(|s| s.level.is_some()).then(|| "dashed: pre-fill alone".to_string()),
        series,
    })
}

/// EPE vs budget and iterations vs budget, per guidance / sparsity.
pub fn budget_charts(report: &EvalReport) -> Option<(Chart, Chart)> {
    let names = labels(report.budget_records());
    if names.is_empty() {
        return None;
    }
    let series = |f: &dyn Fn(&Record) -> f64| -> Vec<Series> {
        names
            .iter()
            .map(|label| Series {
                name: label.clone(),
                points: report
                    .budget_records()
                    .filter(|r| &r.label == label)
                    .map(|r| (r.budget_ms.unwrap_or(0.0), f(r)))
                    .collect(),
                level: None,
            })
            .collect()
    };
    let epe = Chart {
        title: format!("EPE vs budget, {}", report.format),
        x_label: "budget ms".into(),
        y_label: "EPE px".into(),
        log2_x: false,
        series: series(&|r| r.all.map(|m| m.epe).unwrap_or(f64::NAN)),
        note: None,
    };
    let iters = Chart {
        title: "iterations vs budget".into(),
        x_label: "budget ms".into(),
        y_label: "mean iterations".into(),
        log2_x: false,
        series: series(&|r| r.mean_iterations),
        note: None,
    };
    Some((epe, iters))
}

/// The confidence's two charts: the sparsification curve (EPE of the k % most confident
/// pixels) beside the oracle's (pixels ranked by their true error), and the reliability
/// diagram (per confidence bin, the share within 1 px against the bin's mean confidence),
/// for the longest budget of each guidance (else its most iterations).
pub fn confidence_charts(report: &EvalReport) -> Option<(Chart, Chart)> {
    let scored: Vec<&Record> = report.records.iter().filter(|r| r.confidence.is_some()).collect();
    let by_budget = scored.iter().any(|r| r.budget_ms.is_some());
    let key =
        |r: &Record| if by_budget { r.budget_ms.unwrap_or(f64::NAN) } else { r.iters.unwrap_or(0) as f64 };
    let rows: Vec<&Record> = labels(scored.iter().copied())
        .into_iter()
        .filter_map(|label| {
            scored
                .iter()
                .copied()
                .filter(|r| r.label == label && (r.budget_ms.is_some() == by_budget) && key(r).is_finite())
                .max_by(|a, b| key(a).total_cmp(&key(b)))
        })
        .collect();
    if rows.is_empty() {
        return None;
    }
    let name = |r: &Record| match (r.budget_ms, r.iters) {
        (Some(b), _) => format!("{} {b} ms", r.label),
        (_, Some(t)) => format!("{} t = {t}", r.label),
        _ => r.label.clone(),
    };
    let percent = |k: &u32| *k as f64;
    let mut sparsification = Vec::new();
    let mut reliability =
        vec![Series { name: "calibrated".into(), points: vec![(0.0, 0.0), (1.0, 1.0)], level: None }];
    let mut eces = Vec::new();
    for r in rows {
        let Some(c) = r.confidence.as_ref() else { continue };
        let fractions = super::confidence::FRACTIONS.iter().map(percent);
        sparsification.push(Series {
            name: name(r),
            points: fractions.clone().zip(c.curve.iter().map(|&(_, epe)| epe)).collect(),
            level: None,
        });
        sparsification.push(Series {
            name: format!("{} (oracle)", name(r)),
            points: fractions.zip(c.oracle.iter().map(|&(_, epe)| epe)).collect(),
            level: None,
        });
        reliability.push(Series {
            name: name(r),
            points: c.reliability.iter().filter(|b| b.2 > 0.0).map(|&(p, right, _)| (p, right)).collect(),
            level: None,
        });
        eces.push(format!("{} {:.3}", name(r), c.ece));
    }
    let sparsification = Chart {
        title: format!("sparsification, {} ({} frames)", report.format, report.frames),
        x_label: "k % most confident pixels".into(),
        y_label: "EPE px".into(),
        log2_x: false,
        series: sparsification,
        note: Some("oracle: the same share ranked by the true error".into()),
    };
    let reliability = Chart {
        title: "reliability".into(),
        x_label: "mean confidence of the bin".into(),
        y_label: "share within 1 px".into(),
        log2_x: false,
        series: reliability,
        note: Some(format!("ECE: {}", eces.join(", "))),
    };
    Some((sparsification, reliability))
}

/// Where the confidence plot of `path` goes: `NAME.confidence.png` beside it.
pub fn confidence_path(path: &Path) -> PathBuf {
    path.with_extension("confidence.png")
}

/// Where the budget plot of `path` goes: `NAME.budget.png` beside it.
pub fn budget_path(path: &Path) -> PathBuf {
    path.with_extension("budget.png")
}

/// Writes the anytime curves to `path`, for budget sweeps the budget curves to
/// [`budget_path`] and, with a confidence, its charts to [`confidence_path`]; returns the
/// files written.
pub fn write_plots(report: &EvalReport, path: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let save = |img: &RgbImage, p: &Path| {
        img.save(p).map_err(|source| PlotError::Write { path: p.to_path_buf(), source })
    };
    let mut written = Vec::new();
    if let Some(chart) = anytime_chart(report) {
        save(&chart.render(900, 560)?, path)?;
        written.push(path.to_path_buf());
    }
    // Two charts side by side, 800 x 500 each.
    let pair = |(left, right): (Chart, Chart)| -> Result<RgbImage, PlotError> {
        let mut img = RgbImage::from_pixel(1600, 500, Rgb([255, 255, 255]));
        image::imageops::replace(&mut img, &left.render(800, 500)?, 0, 0);
        image::imageops::replace(&mut img, &right.render(800, 500)?, 800, 0);
        Ok(img)
    };
    for (charts, p) in
        [(budget_charts(report), budget_path(path)), (confidence_charts(report), confidence_path(path))]
    {
        if let Some(charts) = charts {
            save(&pair(charts)?, &p)?;
            written.push(p);
        }
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_with_a_confidence_plots_its_curves_and_reliability() {
        // The model card's held-out sim report (graftd eval --json): its 100 ms row.
        let report = EvalReport::from_json(include_str!("../../../models/eval/confidence-sim.json")).unwrap();
        let (sparsification, reliability) = confidence_charts(&report).expect("a scored confidence");
        let names: Vec<&str> = sparsification.series.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["ipbasic_300 100 ms", "ipbasic_300 100 ms (oracle)"]);
        let (curve, oracle) = (&sparsification.series[0].points, &sparsification.series[1].points);
        assert_eq!(curve.len(), 10);
        assert_eq!(curve[9].1, oracle[9].1, "all pixels kept: the same EPE");
        assert!(curve.iter().zip(oracle).all(|(c, o)| c.1 >= o.1 - 1e-9), "the oracle is the floor");
        assert_eq!(reliability.series[0].name, "calibrated");
        assert!(reliability.note.as_deref().unwrap().contains("ECE: ipbasic_300 100 ms 0."));
        let dir = std::env::temp_dir().join(format!("graft-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let written = write_plots(&report, &dir.join("run.png")).unwrap();
        assert!(written.contains(&dir.join("run.confidence.png")), "{written:?}");
        let img = image::open(dir.join("run.confidence.png")).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (1600, 500));
        let red = img.pixels().filter(|p| p.0 == [220, 40, 40]).count();
        assert!(red > 200, "the curves are drawn: {red} pixels of the second colour");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_chart_draws_its_series_and_text() {
        let chart = Chart {
            title: "T".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            log2_x: true,
            series: vec![
                Series { name: "a".into(), points: vec![(1.0, 2.0), (8.0, 1.0)], level: Some(1.5) },
                Series { name: "b".into(), points: vec![(1.0, 1.0), (8.0, 0.5)], level: None },
            ],
            note: Some("dashed: pre-fill alone".into()),
        };
        let img = chart.render(400, 300).unwrap();
        let count = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
        assert!(count([220, 40, 40]) > 100, "the second series is drawn in its colour");
        assert!(count([0, 0, 0]) > 300, "black axes, text and the first series");
        assert!(count([255, 255, 255]) > 400 * 300 / 2, "mostly background");
        // Text is drawn: a chart without any label text has far fewer dark pixels.
        let plain = Chart {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            note: None,
            ..chart
        };
        let plain = plain.render(400, 300).unwrap();
        let dark = |img: &RgbImage| img.pixels().filter(|p| p.0.iter().all(|&v| v < 100)).count();
        assert!(dark(&img) > dark(&plain) + 50, "title, axis names and the note are drawn");
    }
}
