//! The results of a sweep: one [`Record`] per dataset × guidance × sparsity × iterations (or
//! budget), as JSON and as a Markdown table laid out like the model card's.

use super::confidence::{ConfidenceScores, CUES};
use super::metrics::Metrics;
use serde::{Deserialize, Serialize};

/// One row: the mean over frames of every metric.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// The dataset format.
    pub dataset: String,
    /// `evaluate.py`'s guidance name: `none`, `naive_300`, `ipbasic_beams8`.
    pub label: String,
    /// `none`, `naive`, `ipbasic`.
    pub guidance: String,
    /// `points:N` or `beams:N`; `None` without guidance.
    pub sparsity: Option<String>,
    /// Iterations of an iteration sweep (0 = the pre-fill alone).
    pub iters: Option<u32>,
    /// Time budget of a budget sweep, ms.
    pub budget_ms: Option<f64>,
    /// A reference method (no network, e.g. `sgbm_nearest`) scored against this run's truth.
    #[serde(default)]
    pub reference: Option<String>,
    /// Mean iterations run (equal to `iters` in an iteration sweep).
    pub mean_iterations: f64,
    /// Frames scored.
    pub frames: usize,
    /// All valid pixels (depth metrics: true depth <= 80 m).
    pub all: Option<Metrics>,
    /// True depth in (0, 30] m.
    pub near: Option<Metrics>,
    /// True depth in (30, 100] m.
    pub far: Option<Metrics>,
    /// The confidence map's scores (None without a confidence model, or in a fit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence: Option<ConfidenceScores>,
}

/// A whole evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// The dataset's root folder.
    pub dataset: String,
    /// The dataset format's name (`sim`, `kitti-2015`, ...).
    pub format: String,
    /// The model directory evaluated.
    pub model: String,
    /// Frames in the sweep.
    pub frames: usize,
    /// Seed of the sparse sampling.
    pub seed: u64,
    /// Valid ground truth is below this disparity, px ([`MAX_DISP`](super::metrics::MAX_DISP)).
    pub max_disp: f64,
    /// Depth cap of the main depth metrics, m ([`DEPTH_CAP_M`](super::metrics::DEPTH_CAP_M)).
    pub depth_cap_m: f64,
    /// Floor on predicted disparity before depth, px
    /// ([`MIN_PRED_DISP`](super::metrics::MIN_PRED_DISP)).
    pub min_pred_disp: f64,
    /// Wall time of the sweep.
    pub seconds: f64,
    /// One row per run, iteration count and budget.
    pub records: Vec<Record>,
    /// The confidence weights fitted on this sweep (`--fit-confidence`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence_fit: Option<graft_engine::ConfidenceModel>,
}

impl EvalReport {
    /// The report as pretty-printed JSON, newline-terminated.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("reports serialise") + "\n"
    }

    /// Reads a report written by [`EvalReport::to_json`].
    pub fn from_json(text: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(text)
    }

    /// Records of the iteration sweep.
    pub fn iteration_records(&self) -> impl Iterator<Item = &Record> {
        self.records.iter().filter(|r| r.iters.is_some())
    }

    /// Records of the reference methods.
    pub fn reference_records(&self) -> impl Iterator<Item = &Record> {
        self.records.iter().filter(|r| r.reference.is_some())
    }

    /// Records of the budget sweep.
    pub fn budget_records(&self) -> impl Iterator<Item = &Record> {
        self.records.iter().filter(|r| r.budget_ms.is_some())
    }

    /// The tables: the iteration sweep in the model card's columns plus the depth-range
    /// split, then the budget sweep (if any) with the iterations it afforded.
    pub fn markdown(&self) -> String {
        let mut out = format!(
            "{} frames of {} ({}), model {}; Bad1/Bad2/Bad3 % of valid pixels (0 < GT < {} px), EPE px, \
             depth MAE/RMSE mm (true depth <= {} m; split columns: 0-30 m and 30-100 m).\n\n",
            self.frames, self.dataset, self.format, self.model, self.max_disp, self.depth_cap_m
        );
        let split_head = "EPE 0-30 | MAE 0-30 | RMSE 0-30 | EPE 30-100 | MAE 30-100 | RMSE 30-100 |";
        let split_rule = "---:|---:|---:|---:|---:|---:|";
        if self.iteration_records().next().is_some() {
            out += &format!(
                "| guidance | t | Bad1 % | Bad2 % | Bad3 % | EPE px | depth MAE mm | depth RMSE mm | {split_head}\n\
                 |---|---:|---:|---:|---:|---:|---:|---:|{split_rule}\n"
            );
            for r in self.iteration_records() {
                let t = r.iters.unwrap_or(0);
                let label = if t == 0 { "0 (pre-fill alone)".to_string() } else { t.to_string() };
                out += &format!("| {} | {label} | {} | {} |\n", r.label, main_cells(&r.all), split_cells(r));
            }
        }
        if self.reference_records().next().is_some() {
            out += &format!(
                "\n| reference (no network) | truth of | Bad1 % | Bad2 % | Bad3 % | EPE px | depth MAE mm | \
                 depth RMSE mm | {split_head}\n|---|---|---:|---:|---:|---:|---:|---:|{split_rule}\n"
            );
            for r in self.reference_records() {
                out += &format!(
                    "| {} | {} | {} | {} |\n",
                    r.reference.as_deref().unwrap_or("-"),
                    r.label,
                    main_cells(&r.all),
                    split_cells(r)
                );
            }
        }
        if self.budget_records().next().is_some() {
            out += &format!(
                "\n| guidance | budget ms | iterations | Bad1 % | Bad2 % | Bad3 % | EPE px | depth MAE mm | \
                 depth RMSE mm | {split_head}\n|---|---:|---:|---:|---:|---:|---:|---:|---:|{split_rule}\n"
            );
            for r in self.budget_records() {
                out += &format!(
                    "| {} | {} | {:.2} | {} | {} |\n",
                    r.label,
                    r.budget_ms.unwrap_or(0.0),
                    r.mean_iterations,
                    main_cells(&r.all),
                    split_cells(r)
                );
            }
        }
        let scored: Vec<&Record> = self.records.iter().filter(|r| r.confidence.is_some()).collect();
        if !scored.is_empty() {
            out += "\nConfidence (P(|error| <= 1 px)): ECE over 10 bins; AUSE = mean over k = 10..100 % of \
                    (curve - oracle); Bad1 of the 50 % most confident pixels vs all; each cue alone: AUSE (EPE) \
                    of its own term (budget rows).\n\n";
            let cue_head: String = CUES.iter().map(|(n, _)| format!(" {n} |")).collect();
            let cue_rule: String = CUES.iter().map(|_| "---:|").collect();
            out += &format!(
                "| guidance | t / budget | mean conf | share within 1 px | ECE | AUSE EPE px | AUSE Bad1 | \
                 Bad1 top 50 % | Bad1 all |{cue_head}\n|---|---|---:|---:|---:|---:|---:|---:|---:|{cue_rule}\n"
            );
            for r in scored {
                let Some(c) = &r.confidence else { continue };
                let when = match (r.iters, r.budget_ms) {
                    (Some(t), _) => format!("t = {t}"),
                    (None, Some(b)) => format!("{b} ms ({:.1} it)", r.mean_iterations),
                    _ => "-".into(),
                };
                let cues: String = if c.cues.is_empty() {
                    CUES.iter().map(|_| " - |").collect()
                } else {
                    c.cues.iter().map(|(_, a)| format!(" {a:.3} |")).collect()
                };
                out += &format!(
                    "| {} | {when} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} | {:.2} | {:.2} |{cues}\n",
                    r.label,
                    c.mean_confidence,
                    c.share_right,
                    c.ece,
                    c.ause_epe,
                    c.ause_bad1,
                    c.bad1_top50,
                    c.bad1_all
                );
            }
        }
        out
    }
}

fn mm(v: Option<f64>) -> String {
    v.map(|v| format!("{v:.0}")).unwrap_or_else(|| "-".into())
}

fn main_cells(m: &Option<Metrics>) -> String {
    match m {
        Some(m) => {
            format!(
                "{:.2} | {:.2} | {:.2} | {:.3} | {} | {}",
                m.bad1,
                m.bad2,
                m.bad3,
                m.epe,
                mm(m.mae_mm),
                mm(m.rmse_mm)
            )
        }
        None => "- | - | - | - | - | -".into(),
    }
}

fn split_cells(r: &Record) -> String {
    [&r.near, &r.far]
        .iter()
        .map(|m| match m {
            Some(m) => format!("{:.3} | {} | {}", m.epe, mm(m.mae_mm), mm(m.rmse_mm)),
            None => "- | - | -".into(),
        })
        .collect::<Vec<_>>()
        .join(" | ")
}
