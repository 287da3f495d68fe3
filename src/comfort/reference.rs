//! Reference anomaly detectors, trained on the same normalised safe states as the
//! autoencoder, so that its scores have something to be measured against: the mean distance
//! to the `k` nearest safe training states, and an isolation forest (Liu, Ting & Zhou 2008).
//!
//! Both are exact and seeded. The nearest neighbours are found by brute force as matrix
//! products (`|a - b|^2 = |a|^2 + |b|^2 - 2 a.b`), fast enough for tens of thousands of
//! points in a few dimensions. The isolation forest is written here rather than taken from
//! `extended-isolation-forest`, whose trees draw from an unseeded thread RNG and panic when
//! a node's samples share a coordinate (common with the SPMD's quantised values).

use ndarray::linalg::general_mat_mul;
use ndarray::{Array1, Array2, ArrayView2, Axis, s};
use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The mean Euclidean distance of each query row to its `k` nearest rows of `reference`.
pub fn knn_distance(reference: ArrayView2<'_, f32>, queries: ArrayView2<'_, f32>, k: usize) -> Vec<f32> {
    assert_eq!(reference.ncols(), queries.ncols(), "same feature width");
    let k = k.clamp(1, reference.nrows().max(1));
    let ref_norm: Array1<f32> = reference.rows().into_iter().map(|r| r.dot(&r)).collect();
    let mut out = Vec::with_capacity(queries.nrows());
    let block = 512;
    let mut products = Array2::<f32>::zeros((block, reference.nrows()));
    let mut nearest = Vec::with_capacity(k + 1);
    for chunk in queries.axis_chunks_iter(Axis(0), block) {
        let mut p = products.slice_mut(s![..chunk.nrows(), ..]);
        general_mat_mul(1.0, &chunk, &reference.t(), 0.0, &mut p);
        for (q, row) in chunk.rows().into_iter().zip(p.rows()) {
            let qn = q.dot(&q);
            nearest.clear();
            for (&dot, &rn) in row.iter().zip(&ref_norm) {
                let d2 = (qn + rn - 2.0 * dot).max(0.0);
                if nearest.len() < k || d2 < nearest[k - 1] {
                    let at = nearest.partition_point(|&x| x <= d2);
                    nearest.insert(at, d2);
                    nearest.truncate(k);
                }
            }
            out.push(nearest.iter().map(|d2| d2.sqrt()).sum::<f32>() / k as f32);
        }
    }
    out
}

/// One node of an isolation tree.
#[derive(Clone, Debug)]
enum Node {
    /// An external node holding `size` training points.
    Leaf { size: usize },
    /// Points with `x[feature] <= split` go left.
    Split { feature: usize, split: f32, left: Box<Node>, right: Box<Node> },
}

/// An isolation forest: points that random axis-aligned splits isolate quickly are anomalous.
#[derive(Clone, Debug)]
pub struct IsolationForest {
    trees: Vec<Node>,
    sample_size: usize,
}

/// The average path length of an unsuccessful search in a binary search tree of `n` points,
/// `c(n) = 2 H(n - 1) - 2 (n - 1) / n` with `H(i) ~ ln(i) + 0.5772`.
fn average_path(n: usize) -> f64 {
    match n {
        0 | 1 => 0.0,
        2 => 1.0,
        n => {
            let n = n as f64;
            2.0 * ((n - 1.0).ln() + 0.577_215_664_9) - 2.0 * (n - 1.0) / n
        }
    }
}

impl IsolationForest {
    /// `trees` trees, each on `sample_size` rows of `data` drawn without replacement, grown to
    /// `ceil(log2(sample_size))` levels; seeded.
    pub fn fit(data: ArrayView2<'_, f32>, trees: usize, sample_size: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sample_size = sample_size.clamp(1, data.nrows().max(1));
        let height = (sample_size as f64).log2().ceil() as usize;
        let trees = (0..trees)
            .map(|_| {
                let mut rows = sample(&mut rng, data.nrows(), sample_size).into_vec();
                Self::grow(data, &mut rows, 0, height, &mut rng)
            })
            .collect();
        Self { trees, sample_size }
    }

    fn grow(data: ArrayView2<'_, f32>, rows: &mut [usize], depth: usize, height: usize, rng: &mut ChaCha8Rng) -> Node {
        if depth >= height || rows.len() <= 1 {
            return Node::Leaf { size: rows.len() };
        }
        // A random feature among those that still vary here; none varies: a leaf.
        let mut features: Vec<usize> = (0..data.ncols()).collect();
        while !features.is_empty() {
            let f = features.swap_remove(rng.random_range(0..features.len()));
            let (lo, hi) = rows.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &r| {
                let v = data[[r, f]];
                (lo.min(v), hi.max(v))
            });
            if lo < hi {
                // In [lo, hi): the smallest point goes left, the largest right.
                let split = rng.random_range(lo..hi);
                let mut i = 0;
                for j in 0..rows.len() {
                    if data[[rows[j], f]] <= split {
                        rows.swap(i, j);
                        i += 1;
                    }
                }
                let (left, right) = rows.split_at_mut(i);
                return Node::Split {
                    feature: f,
                    split,
                    left: Box::new(Self::grow(data, left, depth + 1, height, rng)),
                    right: Box::new(Self::grow(data, right, depth + 1, height, rng)),
                };
            }
        }
        Node::Leaf { size: rows.len() }
    }

    fn path_length(node: &Node, x: ndarray::ArrayView1<'_, f32>) -> f64 {
        let mut node = node;
        let mut depth = 0.0;
        loop {
            match node {
                Node::Leaf { size } => return depth + average_path(*size),
                Node::Split { feature, split, left, right } => {
                    node = if x[*feature] <= *split { left } else { right };
                    depth += 1.0;
                }
            }
        }
    }

    /// Anomaly scores `2^(-E[h(x)] / c(sample_size))` in `(0, 1]`: near 1 anomalous, below
    /// 0.5 ordinary.
    pub fn scores(&self, x: ArrayView2<'_, f32>) -> Vec<f32> {
        let c = average_path(self.sample_size).max(1e-12);
        x.rows()
            .into_iter()
            .map(|r| {
                let mean = self.trees.iter().map(|t| Self::path_length(t, r)).sum::<f64>() / self.trees.len() as f64;
                2f64.powf(-mean / c) as f32
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(n: usize, seed: u64) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Array2::from_shape_simple_fn((n, 3), || rng.random_range(-1.0..1.0))
    }

    #[test]
    fn knn_distance_is_exact() {
        let reference = ndarray::array![[0.0f32, 0.0], [1.0, 0.0], [0.0, 2.0], [5.0, 5.0]];
        let queries = ndarray::array![[0.0f32, 0.0], [1.0, 1.0]];
        let d1 = knn_distance(reference.view(), queries.view(), 1);
        assert_eq!(d1, vec![0.0, 1.0]);
        let d2 = knn_distance(reference.view(), queries.view(), 2);
        // (0 + 1) / 2 and (1 + sqrt(2)) / 2.
        assert!((d2[0] - 0.5).abs() < 1e-6 && (d2[1] - (1.0 + 2f32.sqrt()) / 2.0).abs() < 1e-6, "{d2:?}");
        // Against a brute force of the brute force, on more points than one block.
        let r = cloud(300, 1);
        let q = cloud(700, 2);
        let got = knn_distance(r.view(), q.view(), 3);
        for (i, g) in got.iter().enumerate().step_by(37) {
            let mut d: Vec<f32> = r.rows().into_iter().map(|x| (&x - &q.row(i)).mapv(|v| v * v).sum().sqrt()).collect();
            d.sort_by(f32::total_cmp);
            assert!((g - d[..3].iter().sum::<f32>() / 3.0).abs() < 1e-4);
        }
    }

    #[test]
    fn isolation_forest_scores_outliers_high_and_is_seeded() {
        let data = cloud(2000, 3);
        let forest = IsolationForest::fit(data.view(), 100, 256, 7);
        let probes = ndarray::array![[0.0f32, 0.0, 0.0], [4.0, -4.0, 4.0]];
        let s = forest.scores(probes.view());
        assert!(s[0] < 0.5 && s[1] > 0.6, "{s:?}");
        let again = IsolationForest::fit(data.view(), 100, 256, 7).scores(probes.view());
        assert_eq!(s, again);
        // Constant columns and repeated points do not break it.
        let flat = Array2::from_shape_fn((50, 2), |(i, j)| if j == 0 { 1.0 } else { (i % 3) as f32 });
        let f = IsolationForest::fit(flat.view(), 10, 32, 1);
        assert!(f.scores(flat.view()).iter().all(|v| v.is_finite() && *v > 0.0));
    }

    #[test]
    fn average_path_of_small_trees() {
        assert_eq!(average_path(1), 0.0);
        assert_eq!(average_path(2), 1.0);
        // c(256) ~ 10.24 (the forest's usual normaliser).
        assert!((average_path(256) - 10.24).abs() < 0.01, "{}", average_path(256));
    }
}
