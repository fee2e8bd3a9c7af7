//! Anytime curves as PNG: a small self-drawn line chart (axes with tick labels, title,
//! legend) with the 8x8 bitmap font of `font8x8`, so nothing beyond `image` is needed.

use super::report::{EvalReport, Record};
use image::{Rgb, RgbImage};
use std::path::{Path, PathBuf};

/// Why a plot could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("cannot write {path}: {source}")]
    Write { path: PathBuf, source: image::ImageError },
}

/// One line of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// A dashed horizontal reference line (the pre-fill alone).
    pub level: Option<f64>,
}

/// A line chart.
#[derive(Debug, Clone)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// x on a log2 axis, ticks at the data's x values.
    pub log2_x: bool,
    pub series: Vec<Series>,
    pub note: Option<String>,
}

const COLOURS: [[u8; 3]; 10] = [
    [0, 0, 0],
    [220, 40, 40],
    [0, 80, 200],
    [0, 160, 0],
    [160, 0, 160],
    [200, 140, 0],
    [0, 150, 150],
    [120, 120, 0],
    [110, 110, 110],
    [240, 100, 180],
];
const WHITE: Rgb<u8> = Rgb([255, 255, 255]);
const BLACK: Rgb<u8> = Rgb([0, 0, 0]);
const GRID: Rgb<u8> = Rgb([225, 225, 225]);

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// Text with the 8x8 font, `scale` pixels per font pixel, top-left at (x, y).
fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, c: Rgb<u8>, scale: i64) {
    for (i, ch) in s.chars().enumerate() {
        let glyph = font8x8::legacy::BASIC_LEGACY.get(ch as usize).copied().unwrap_or([0; 8]);
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits >> col & 1 == 1 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let px = x + (i as i64 * 8 + col) * scale + dx;
                            put(img, px, y + row as i64 * scale + dy, c);
                        }
                    }
                }
            }
        }
    }
}

fn text_width(s: &str, scale: i64) -> i64 {
    s.chars().count() as i64 * 8 * scale
}

/// A line `thick` pixels wide; `dash` > 0 draws `dash` on, `dash` off.
fn line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), c: Rgb<u8>, thick: i64, dash: usize) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for i in 0..=steps {
        if dash > 0 && (i / dash) % 2 == 1 {
            continue;
        }
        let t = i as f64 / steps as f64;
        let (x, y) = ((a.0 + (b.0 - a.0) * t).round() as i64, (a.1 + (b.1 - a.1) * t).round() as i64);
        for dy in 0..thick {
            for dx in 0..thick {
                put(img, x + dx - thick / 2, y + dy - thick / 2, c);
            }
        }
    }
}

/// About five round tick values covering `lo..=hi`.
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = (hi - lo).max(1e-9);
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| span / s <= 8.0).unwrap_or(10.0 * mag);
    let mut v = (lo / step).floor() * step;
    let mut out = Vec::new();
    while v <= hi + step * 1e-6 {
        if v >= lo - step * 1e-6 {
            out.push(v);
        }
        v += step;
    }
    out
}

fn tick_label(v: f64, step: f64) -> String {
    if step >= 1.0 || v == 0.0 {
        format!("{v:.0}")
    } else {
        let digits = (-step.log10()).ceil().max(1.0) as usize;
        format!("{v:.digits$}")
    }
}

impl Chart {
    /// Draws the chart into a `width × height` image.
    pub fn render(&self, width: u32, height: u32) -> RgbImage {
        let mut img = RgbImage::from_pixel(width, height, WHITE);
        let note_w = self.note.as_deref().map(|n| text_width(n, 1) - 30).unwrap_or(0);
        let legend_w =
            self.series.iter().map(|s| text_width(&s.name, 1)).max().unwrap_or(0).max(60).max(note_w) + 50;
        let (l, r, t, b) = (70.0, width as f64 - legend_w as f64, 50.0, height as f64 - 50.0);
        let xs: Vec<f64> = self.series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).collect();
        let ys: Vec<f64> = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1).chain(s.level))
            .filter(|v| v.is_finite())
            .collect();
        let fx = |x: f64| if self.log2_x { x.max(1e-9).log2() } else { x };
        let (x0, x1) = match (
            xs.iter().copied().map(fx).reduce(f64::min),
            xs.iter().copied().map(fx).reduce(f64::max),
        ) {
            (Some(a), Some(b)) if b > a => (a, b),
            (Some(a), _) => (a - 1.0, a + 1.0),
            _ => (0.0, 1.0),
        };
        let y1 = ys.iter().copied().reduce(f64::max).unwrap_or(1.0).max(1e-6) * 1.05;
        let y_ticks = ticks(0.0, y1);
        let y1 = y_ticks.last().copied().unwrap_or(y1).max(y1);
        let px = |x: f64| l + (fx(x) - x0) / (x1 - x0) * (r - l);
        let py = |y: f64| b - y / y1 * (b - t);

        // Grid, ticks and labels.
        let step = if y_ticks.len() > 1 { y_ticks[1] - y_ticks[0] } else { 1.0 };
        for &v in &y_ticks {
            let y = py(v);
            line(&mut img, (l, y), (r, y), GRID, 1, 0);
            line(&mut img, (l - 5.0, y), (l, y), BLACK, 1, 0);
            let s = tick_label(v, step);
            text(&mut img, l as i64 - 8 - text_width(&s, 1), y as i64 - 4, &s, BLACK, 1);
        }
        let mut x_ticks: Vec<f64> = if self.log2_x {
            let mut v = xs.clone();
            v.sort_by(|a, b| a.total_cmp(b));
            v.dedup();
            v
        } else {
            ticks(x0, x1)
        };
        x_ticks.retain(|v| fx(*v) >= x0 - 1e-9 && fx(*v) <= x1 + 1e-9);
        let x_step = if x_ticks.len() > 1 { x_ticks[1] - x_ticks[0] } else { 1.0 };
        for &v in &x_ticks {
            let x = px(v);
            line(&mut img, (x, b), (x, b + 5.0), BLACK, 1, 0);
            let s = tick_label(v, if self.log2_x { 1.0 } else { x_step });
            text(&mut img, x as i64 - text_width(&s, 1) / 2, b as i64 + 10, &s, BLACK, 1);
        }
        line(&mut img, (l, b), (r, b), BLACK, 1, 0);
        line(&mut img, (l, t), (l, b), BLACK, 1, 0);
        text(&mut img, 10, 10, &self.title, BLACK, 2);
        text(
            &mut img,
            ((l + r) / 2.0) as i64 - text_width(&self.x_label, 1) / 2,
            b as i64 + 28,
            &self.x_label,
            BLACK,
            1,
        );
        text(&mut img, 10, t as i64 - 16, &self.y_label, BLACK, 1);

        // Series and legend.
        for (n, s) in self.series.iter().enumerate() {
            let c = Rgb(COLOURS[n % COLOURS.len()]);
            let pts: Vec<(f64, f64)> =
                s.points.iter().filter(|p| p.1.is_finite()).map(|&(x, y)| (px(x), py(y))).collect();
            for w in pts.windows(2) {
                line(&mut img, w[0], w[1], c, 2, 0);
            }
            for &p in &pts {
                line(&mut img, (p.0 - 2.0, p.1), (p.0 + 2.0, p.1), c, 4, 0);
            }
            if let Some(v) = s.level.filter(|v| v.is_finite()) {
                line(&mut img, (l, py(v)), (r, py(v)), c, 1, 6);
            }
            let ly = t + 10.0 + 18.0 * n as f64;
            line(&mut img, (r + 12.0, ly), (r + 36.0, ly), c, 2, 0);
            text(&mut img, r as i64 + 42, ly as i64 - 4, &s.name, c, 1);
        }
        if let Some(note) = &self.note {
            let ly = t + 10.0 + 18.0 * self.series.len() as f64 + 8.0;
            text(&mut img, r as i64 + 12, ly as i64, note, BLACK, 1);
        }
        img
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

/// Where the budget plot of `path` goes: `NAME.budget.png` beside it.
pub fn budget_path(path: &Path) -> PathBuf {
    path.with_extension("budget.png")
}

/// Writes the anytime curves to `path` and, for budget sweeps, the budget curves to
/// [`budget_path`]; returns the files written.
pub fn write_plots(report: &EvalReport, path: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let save = |img: &RgbImage, p: &Path| {
        img.save(p).map_err(|source| PlotError::Write { path: p.to_path_buf(), source })
    };
    let mut written = Vec::new();
    if let Some(chart) = anytime_chart(report) {
        save(&chart.render(900, 560), path)?;
        written.push(path.to_path_buf());
    }
    if let Some((epe, iters)) = budget_charts(report) {
        let (a, b) = (epe.render(800, 500), iters.render(800, 500));
        let mut img = RgbImage::from_pixel(1600, 500, WHITE);
        image::imageops::replace(&mut img, &a, 0, 0);
        image::imageops::replace(&mut img, &b, 800, 0);
        let p = budget_path(path);
        save(&img, &p)?;
        written.push(p);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(ticks(0.0, 10.0), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        let t = ticks(0.0, 3.3);
        assert_eq!(t.first(), Some(&0.0));
        assert!(t.len() >= 4 && t.len() <= 7, "{t:?}");
        assert_eq!(tick_label(0.5, 0.5), "0.5");
    }

    #[test]
    fn a_chart_draws_its_series_and_text() {
        let chart = Chart {
            title: "T".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            log2_x: true,
            series: vec![Series { name: "a".into(), points: vec![(1.0, 2.0), (8.0, 1.0)], level: Some(1.5) }],
            note: None,
        };
        let img = chart.render(400, 300);
        let red = img.pixels().filter(|p| p.0 == COLOURS[0]).count();
        assert!(red > 100, "black axes, text and the first series are drawn");
        assert!(img.pixels().filter(|p| p.0 == [255, 255, 255]).count() > 400 * 300 / 2);
    }
}
