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
    /// The highest F1 over all thresholds on these very states: a ceiling that no threshold
    /// chosen beforehand reaches, for comparing scores rather than thresholds.
    #[serde(default)]
    pub best_f1: f64,
    /// Of the safe states, the share called outliers.
    #[serde(default)]
    pub false_positive_rate: f64,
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
        while j + 1 < order.len() && scores[order[j + 1]].total_cmp(&scores[order[i]]).is_eq() {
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
    let safe = actual.iter().filter(|a| !**a).count();
    let false_positives = predicted.iter().zip(actual).filter(|(p, a)| **p && !**a).count();
    ClassifierMetrics {
        precision,
        recall,
        f1,
        roc_auc: roc_auc(scores, actual),
        best_f1: best_f1(scores, actual).0,
        false_positive_rate: false_positives as f64 / safe.max(1) as f64,
        n: scores.len(),
        positives: actual.iter().filter(|a| **a).count(),
    }
}

/// The highest F1 of the outlier class over every threshold, and that threshold (exact: one
/// pass over the sorted scores). With no positive the F1 is 0 and the threshold the largest
/// score.
pub fn best_f1(scores: &[f64], actual: &[bool]) -> (f64, f64) {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    // Descending: lowering the threshold past a score calls that state an outlier.
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let positives = actual.iter().filter(|a| **a).count() as f64;
    let top = order.first().map_or(0.0, |&i| scores[i]);
    let (mut best, mut tp, mut called) = ((0.0, top), 0.0, 0.0);
    let mut i = 0;
    while i < order.len() {
        // Ties move together, compared as the sort compared them (so that a NaN, equal to
        // nothing, still moves: the loop always advances).
        let t = scores[order[i]];
        while i < order.len() && scores[order[i]].total_cmp(&t).is_eq() {
            tp += f64::from(u8::from(actual[order[i]]));
            called += 1.0;
            i += 1;
        }
        let f1 = if positives > 0.0 { 2.0 * tp / (called + positives) } else { 0.0 };
        // "Above the threshold" is an outlier: the threshold sits just below `t`, at the next score.
        let threshold = order.get(i).map_or(f64::NEG_INFINITY, |&j| scores[j]);
        if f1 > best.0 {
            best = (f1, threshold);
        }
    }
    best
}

/// The threshold that maximises the outlier class's F1 on (`scores`, `actual`); with no
/// positive (F1 is then zero everywhere) the 99th percentile of the scores.
pub fn best_f1_threshold(scores: &[f64], actual: &[bool]) -> f64 {
    if !actual.iter().any(|a| *a) {
        return quantile(scores, 0.99);
    }
    best_f1(scores, actual).1
}

/// The threshold that calls a share `rate` of the safe states outliers: the `1 - rate`
/// quantile of their scores.
pub fn false_positive_rate_threshold(scores: &[f64], actual: &[bool], rate: f64) -> f64 {
    let safe: Vec<f64> = scores.iter().zip(actual).filter(|(_, a)| !**a).map(|(s, _)| *s).collect();
    quantile(&safe, 1.0 - rate)
}

/// The `q` quantile (nearest rank) of `values`, 0 when there are none.
fn quantile(values: &[f64], q: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted.get(((sorted.len() as f64 - 1.0) * q.clamp(0.0, 1.0)).round() as usize).copied().unwrap_or(0.0)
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
    fn best_f1_is_the_maximum_over_every_threshold() {
        let scores = [0.1, 0.9, 0.35, 0.8, 0.35, 0.6, 0.2];
        let actual = [false, true, true, false, false, true, false];
        let (f1, t) = best_f1(&scores, &actual);
        let brute =
            scores.iter().chain(&[f64::NEG_INFINITY]).map(|&t| evaluate(&scores, &actual, t).f1).fold(0.0, f64::max);
        assert!((f1 - brute).abs() < 1e-12, "{f1} vs {brute}");
        assert!((evaluate(&scores, &actual, t).f1 - f1).abs() < 1e-12);
        assert_eq!(evaluate(&scores, &actual, t).best_f1, f1);
    }

    #[test]
    fn scores_with_nan_end_in_bounded_time() {
        // A NaN equals nothing, itself included: ties must not be compared with `==`.
        let scores = [f64::NAN, 0.2, f64::NAN, 0.9, f64::NAN];
        let actual = [true, false, true, true, false];
        let (f1, _) = best_f1(&scores, &actual);
        assert!((0.0..=1.0).contains(&f1), "{f1}");
        assert!((0.0..=1.0).contains(&roc_auc(&scores, &actual)));
    }

    #[test]
    fn false_positive_rate_threshold_calls_that_share_of_safe_states_outliers() {
        let scores: Vec<f64> = (0..100).map(f64::from).collect();
        let actual: Vec<bool> = (0..100).map(|i| i % 10 == 0).collect();
        let t = false_positive_rate_threshold(&scores, &actual, 0.1);
        let m = evaluate(&scores, &actual, t);
        assert!((m.false_positive_rate - 0.1).abs() < 0.02, "{m:?}");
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
