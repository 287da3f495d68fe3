//! Classification metrics of the outlier (uncomfortable) class.

use serde::{Deserialize, Serialize};

/// Precision, recall, F1 and ROC AUC of the positive (outlier) class.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClassifierMetrics {
    /// Of the states called outliers, the share that are dangerous.
    pub precision: f64,
    /// Of the dangerous states, the share called outliers.
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub f1: f64,
    /// Area under the ROC curve of the score (NaN-free; 0.5 with one class only).
    pub roc_auc: f64,
    /// States scored.
    pub n: usize,
    /// Dangerous states among them.
    pub positives: usize,
}

/// Precision, recall and F1 of `predicted` against `actual`.
pub fn precision_recall_f1(predicted: &[bool], actual: &[bool]) -> (f64, f64, f64) {
    let tp = predicted.iter().zip(actual).filter(|(p, a)| **p && **a).count() as f64;
    let fp = predicted.iter().zip(actual).filter(|(p, a)| **p && !**a).count() as f64;
    let fn_ = predicted.iter().zip(actual).filter(|(p, a)| !**p && **a).count() as f64;
    let precision = if tp + fp > 0.0 { tp / (tp + fp) } else { 0.0 };
    let recall = if tp + fn_ > 0.0 { tp / (tp + fn_) } else { 0.0 };
    let f1 = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    (precision, recall, f1)
}

/// ROC AUC of `scores` (higher means positive) by the rank-sum statistic, ties counted half.
pub fn roc_auc(scores: &[f64], actual: &[bool]) -> f64 {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
    let (mut rank_sum, mut i) = (0.0, 0);
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && scores[order[j + 1]] == scores[order[i]] {
            j += 1;
        }
        let mid_rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            if actual[k] {
                rank_sum += mid_rank;
            }
        }
        i = j + 1;
    }
    let pos = actual.iter().filter(|a| **a).count() as f64;
    let neg = actual.len() as f64 - pos;
    if pos == 0.0 || neg == 0.0 {
        return 0.5;
    }
    (rank_sum - pos * (pos + 1.0) / 2.0) / (pos * neg)
}

/// The metrics of thresholding `scores` at `threshold` (above is an outlier).
pub fn evaluate(scores: &[f64], actual: &[bool], threshold: f64) -> ClassifierMetrics {
    let predicted: Vec<bool> = scores.iter().map(|s| *s > threshold).collect();
    let (precision, recall, f1) = precision_recall_f1(&predicted, actual);
    ClassifierMetrics {
        precision,
        recall,
        f1,
        roc_auc: roc_auc(scores, actual),
        n: scores.len(),
        positives: actual.iter().filter(|a| **a).count(),
    }
}

/// The threshold (among the scores' quantiles) that maximises the outlier class's F1; with
/// no positive among `actual` (F1 is then zero everywhere) the 99th percentile of the scores.
pub fn best_f1_threshold(scores: &[f64], actual: &[bool]) -> f64 {
    if !actual.iter().any(|a| *a) {
        let mut sorted = scores.to_vec();
        sorted.sort_by(f64::total_cmp);
        return sorted.get(((sorted.len() as f64 - 1.0) * 0.99).round() as usize).copied().unwrap_or(0.0);
    }
    let mut sorted: Vec<f64> = scores.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted.dedup();
    let step = (sorted.len() / 400).max(1);
    let mut best = (f64::NEG_INFINITY, sorted.last().copied().unwrap_or(0.0));
    for &t in sorted.iter().step_by(step) {
        let predicted: Vec<bool> = scores.iter().map(|s| *s > t).collect();
        let (_, _, f1) = precision_recall_f1(&predicted, actual);
        if f1 > best.0 {
            best = (f1, t);
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values() {
        let (p, r, f) = precision_recall_f1(&[true, true, false, false], &[true, false, true, false]);
        assert_eq!((p, r, f), (0.5, 0.5, 0.5));
        assert_eq!(roc_auc(&[0.1, 0.4, 0.35, 0.8], &[false, false, true, true]), 0.75);
        assert_eq!(roc_auc(&[1.0, 2.0], &[false, true]), 1.0);
        assert_eq!(roc_auc(&[1.0, 1.0], &[false, true]), 0.5);
    }

    #[test]
    fn threshold_separates_separable_scores() {
        let scores = [0.1, 0.2, 0.3, 0.9, 1.0];
        let actual = [false, false, false, true, true];
        let t = best_f1_threshold(&scores, &actual);
        assert!((0.3..0.9).contains(&t), "{t}");
        assert_eq!(evaluate(&scores, &actual, t).f1, 1.0);
    }
}
