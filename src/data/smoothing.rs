//! Smoothing differentiator: a local quadratic least-squares fit (Savitzky-Golay) over a time
//! window, which also works at the ends of a series and across missing samples.

/// Smoothed value and first derivative of `y(t)` at every sample, from the quadratic that
/// best fits the samples within `half_window` seconds of it. With fewer than three samples
/// in the window the fit drops to a line, then to a constant (derivative zero).
pub fn smooth_with_derivative(t: &[f64], y: &[f64], half_window: f64) -> Vec<(f64, f64)> {
    assert_eq!(t.len(), y.len(), "times and values pair up");
    let mut out = Vec::with_capacity(t.len());
    let mut lo = 0;
    let mut hi = 0;
    for (i, &ti) in t.iter().enumerate() {
        while t[lo] < ti - half_window - 1e-9 {
            lo += 1;
        }
        while hi < t.len() && t[hi] <= ti + half_window + 1e-9 {
            hi += 1;
        }
        out.push(local_fit(&t[lo..hi], &y[lo..hi], ti, y[i]));
    }
    out
}

/// Value and slope at `t0` of the least-squares polynomial (degree up to 2) through the
/// points, in coordinates centred on `t0`.
fn local_fit(t: &[f64], y: &[f64], t0: f64, fallback: f64) -> (f64, f64) {
    let n = t.len();
    if n == 0 {
        return (fallback, 0.0);
    }
    // Power sums of s = t - t0 and moments of y.
    let (mut s1, mut s2, mut s3, mut s4) = (0.0, 0.0, 0.0, 0.0);
    let (mut m0, mut m1, mut m2) = (0.0, 0.0, 0.0);
    for (&ti, &yi) in t.iter().zip(y) {
        let s = ti - t0;
        let s_2 = s * s;
        s1 += s;
        s2 += s_2;
        s3 += s_2 * s;
        s4 += s_2 * s_2;
        m0 += yi;
        m1 += yi * s;
        m2 += yi * s_2;
    }
    let n_f = n as f64;
    if n >= 3 {
        // Normal equations for y = a + b s + c s^2, solved by Cramer's rule.
        let det = n_f * (s2 * s4 - s3 * s3) - s1 * (s1 * s4 - s3 * s2) + s2 * (s1 * s3 - s2 * s2);
        if det.abs() > 1e-12 {
            let a = (m0 * (s2 * s4 - s3 * s3) - s1 * (m1 * s4 - s3 * m2) + s2 * (m1 * s3 - s2 * m2)) / det;
            let b = (n_f * (m1 * s4 - m2 * s3) - m0 * (s1 * s4 - s3 * s2) + s2 * (s1 * m2 - m1 * s2)) / det;
            return (a, b);
        }
    }
    if n >= 2 {
        let det = n_f * s2 - s1 * s1;
        if det.abs() > 1e-12 {
            return ((m0 * s2 - s1 * m1) / det, (n_f * m1 - s1 * m0) / det);
        }
    }
    (m0 / n_f, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_on_quadratics_including_the_ends() {
        let t: Vec<f64> = (0..40).map(|i| i as f64 * 0.1).collect();
        let y: Vec<f64> = t.iter().map(|&t| 1.0 - 2.0 * t + 0.75 * t * t).collect();
        for (i, (v, d)) in smooth_with_derivative(&t, &y, 0.5).into_iter().enumerate() {
            assert!((v - y[i]).abs() < 1e-9, "value at {i}");
            assert!((d - (-2.0 + 1.5 * t[i])).abs() < 1e-8, "slope at {i}: {d}");
        }
    }

    #[test]
    fn removes_sample_and_hold_steps() {
        // A 5 Hz signal held for two 10 Hz samples, as AxWsu is logged: the smoothed slope of
        // a held ramp is the ramp's slope, not zero-then-spike.
        let t: Vec<f64> = (0..50).map(|i| i as f64 * 0.1).collect();
        let y: Vec<f64> = (0..50).map(|i| (i / 2 * 2) as f64 * 0.1 * 3.0).collect();
        let fit = smooth_with_derivative(&t, &y, 0.5);
        for (_, d) in &fit[6..44] {
            assert!((d - 3.0).abs() < 0.35, "{d}");
        }
    }

    #[test]
    fn short_series_degrade_gracefully() {
        assert_eq!(smooth_with_derivative(&[0.0], &[2.0], 0.5), vec![(2.0, 0.0)]);
        let two = smooth_with_derivative(&[0.0, 0.1], &[1.0, 1.5], 0.5);
        assert!((two[0].1 - 5.0).abs() < 1e-9 && (two[1].0 - 1.5).abs() < 1e-9);
    }
}
