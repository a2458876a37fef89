//! Scoring a policy's predictions against a bench: the paper's Table 2 columns, overall and per modality.
//!
//! This one function is what `vega eval` prints and what the Python package's `vega_bench.evaluate`
//! returns, so the two agree to the last digit: scores are summed in the order the predictions come in.

use std::collections::{BTreeMap, BTreeSet};

use crate::bench::{Bench, Prediction};
use crate::metrics::{MetricsAccumulator, MetricsRow, score_trajectory};
use crate::records::{FrameRecord, ModalityRecord};
use crate::Result;

/// A prediction that could not be scored, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalError {
    /// Position of the prediction in the input (0-based).
    pub position: usize,
    pub frame_id: u64,
    pub goal_index: u32,
    pub modality: ModalityRecord,
    /// Stable snake_case code: `unknown_frame`, `unknown_goal`, `modality_not_offered`, or a metrics code.
    pub code: String,
    pub message: String,
}

/// The result of [`evaluate`].
#[derive(Clone, Debug, PartialEq)]
pub struct EvalReport {
    pub overall: MetricsRow,
    /// One row per modality that was scored, sorted (`box`, `text`, `wp`).
    pub per_modality: BTreeMap<String, MetricsRow>,
    pub n_predictions: usize,
    pub n_scored: usize,
    /// (goal, modality) pairs the bench offers that no prediction covered, over the frames predicted on.
    pub n_missing: usize,
    pub errors: Vec<EvalError>,
}

fn row_json(row: &MetricsRow) -> serde_json::Value {
    serde_json::json!({
        "n": row.n,
        "progress": row.progress_mean,
        "collision_rate": row.collision_rate,
        "clearance": row.clearance_mean_noncolliding,
        "n_noncolliding": row.n_noncolliding,
        "reached_rate": row.reached_rate,
    })
}

impl EvalReport {
    /// The report as JSON (what `vega eval --json` prints).
    pub fn to_json(&self) -> serde_json::Value {
        let per: serde_json::Map<String, serde_json::Value> =
            self.per_modality.iter().map(|(k, v)| (k.clone(), row_json(v))).collect();
        serde_json::json!({
            "overall": row_json(&self.overall),
            "per_modality": per,
            "n_predictions": self.n_predictions,
            "n_scored": self.n_scored,
            "n_missing": self.n_missing,
            "errors": self.errors.iter().map(|e| serde_json::json!({
                "position": e.position,
                "frame_id": e.frame_id,
                "goal_index": e.goal_index,
                "modality": e.modality.as_str(),
                "code": e.code,
                "message": e.message,
            })).collect::<Vec<_>>(),
        })
    }

    /// The paper's Table 2 as text: one row per modality and the overall row.
    pub fn to_table(&self) -> String {
        let mut out = String::new();
        out.push_str(&format!(
            "{:<10} {:>6} {:>10} {:>12} {:>11} {:>12}\n",
            "modality", "n", "progress", "collision %", "clearance", "goal reach %"
        ));
        let line = |name: &str, r: &MetricsRow| {
            let clr = r.clearance_mean_noncolliding.map_or_else(|| "—".to_string(), |c| format!("{c:.3}"));
            format!(
                "{:<10} {:>6} {:>10.3} {:>12.1} {:>11} {:>12.1}\n",
                name,
                r.n,
                r.progress_mean,
                100.0 * r.collision_rate,
                clr,
                100.0 * r.reached_rate
            )
        };
        for (m, r) in &self.per_modality {
            out.push_str(&line(m, r));
        }
        out.push_str(&line("overall", &self.overall));
        if self.n_missing > 0 || !self.errors.is_empty() {
            out.push_str(&format!(
                "{} predictions, {} scored, {} not scored, {} (goal, modality) pairs without a prediction\n",
                self.n_predictions,
                self.n_scored,
                self.errors.len(),
                self.n_missing
            ));
        }
        out
    }
}

/// Scores every prediction against its frame's ESDF and goal. Unknown frames or goals and malformed
/// trajectories are listed in `errors`, never fatal; only unreadable shards are errors.
pub fn evaluate(bench: &Bench, predictions: &[Prediction]) -> Result<EvalReport> {
    // Read each frame once: group prediction positions by frame id, score, then add in input order.
    let mut by_frame: BTreeMap<u64, Vec<usize>> = BTreeMap::new();
    for (i, p) in predictions.iter().enumerate() {
        by_frame.entry(p.frame_id).or_default().push(i);
    }
    let mut scores = vec![None; predictions.len()];
    let mut errors = Vec::new();
    let mut n_missing = 0;
    for (&frame_id, positions) in &by_frame {
        let frame: Option<FrameRecord> = bench.read_frame(frame_id)?;
        let Some(frame) = frame else {
            for &i in positions {
                errors.push(error(i, &predictions[i], "unknown_frame", format!("frame {frame_id} is not in the bench")));
            }
            continue;
        };
        let mut covered = BTreeSet::new();
        for &i in positions {
            let p = &predictions[i];
            let Some((goal, _)) = frame.goal(p.goal_index) else {
                errors.push(error(i, p, "unknown_goal", format!("frame {frame_id} has no goal {}", p.goal_index)));
                continue;
            };
            if !goal.modalities().contains(&p.modality) {
                errors.push(error(
                    i,
                    p,
                    "modality_not_offered",
                    format!("goal {} of frame {frame_id} is not offered as `{}`", p.goal_index, p.modality),
                ));
                continue;
            }
            let g = [goal.waypoint[0] as f64, goal.waypoint[1] as f64];
            match score_trajectory(&frame.esdf, g, &p.points) {
                Ok(s) => {
                    covered.insert((p.goal_index, p.modality));
                    scores[i] = Some(s);
                }
                Err(e) => errors.push(error(i, p, e.code(), format!("frame {frame_id} goal {}: {e}", p.goal_index))),
            }
        }
        for goal in &frame.goals {
            for m in goal.modalities() {
                if !covered.contains(&(goal.index, m)) {
                    n_missing += 1;
                }
            }
        }
    }
    errors.sort_by_key(|e| e.position);
    let mut acc = MetricsAccumulator::new();
    for (p, s) in predictions.iter().zip(&scores) {
        if let Some(s) = s {
            acc.add(p.modality.as_str(), s);
        }
    }
    Ok(EvalReport {
        overall: acc.overall(),
        per_modality: acc.per_modality(),
        n_predictions: predictions.len(),
        n_scored: acc.len(),
        n_missing,
        errors,
    })
}

fn error(position: usize, p: &Prediction, code: &str, message: String) -> EvalError {
    EvalError {
        position,
        frame_id: p.frame_id,
        goal_index: p.goal_index,
        modality: p.modality,
        code: code.to_string(),
        message,
    }
}
