//! One-sided (upwind) first derivatives from a 7-point stencil.
//!
//! Each scheme maps the values `v[0..7]` at nodes `i-3 ..= i+3` to the left derivative
//! `D^- V(i)` and the right derivative `D^+ V(i)` (Osher & Fedkiw, *Level Set Methods*,
//! chapter 3). They are small pure functions so that the solver can inline them in its
//! vectorised inner loop.

/// A one-sided derivative scheme.
pub trait Stencil: Send + Sync {
    /// How many neighbours on each side the scheme reads (at most 3).
    const REACH: usize;
    /// `(D^- V(i), D^+ V(i))` from `v[m] = V(i - 3 + m)` with `inv_h = 1 / spacing`.
    fn left_right(v: [f32; 7], inv_h: f32) -> (f32, f32);
}

/// First differences `d[m] = (V(i-2+m) - V(i-3+m)) / h`, i.e. `d[m]` is `D^+ V(i-3+m)`.
#[inline(always)]
fn differences(v: [f32; 7], inv_h: f32) -> [f32; 6] {
    [
        (v[1] - v[0]) * inv_h,
        (v[2] - v[1]) * inv_h,
        (v[3] - v[2]) * inv_h,
        (v[4] - v[3]) * inv_h,
        (v[5] - v[4]) * inv_h,
        (v[6] - v[5]) * inv_h,
    ]
}

/// First-order upwind differences.
#[derive(Clone, Copy, Debug)]
pub struct Upwind1;

impl Stencil for Upwind1 {
    const REACH: usize = 1;

    #[inline(always)]
    fn left_right(v: [f32; 7], inv_h: f32) -> (f32, f32) {
        ((v[3] - v[2]) * inv_h, (v[4] - v[3]) * inv_h)
    }
}

/// Second-order ENO: the first difference corrected by the smaller second difference.
#[derive(Clone, Copy, Debug)]
pub struct Eno2;

#[inline(always)]
fn smaller_magnitude(a: f32, b: f32) -> f32 {
    if a.abs() <= b.abs() { a } else { b }
}

impl Stencil for Eno2 {
    const REACH: usize = 2;

    #[inline(always)]
    fn left_right(v: [f32; 7], inv_h: f32) -> (f32, f32) {
        let d = differences(v, inv_h);
        let left = d[2] + 0.5 * smaller_magnitude(d[2] - d[1], d[3] - d[2]);
        let right = d[3] - 0.5 * smaller_magnitude(d[3] - d[2], d[4] - d[3]);
        (left, right)
    }
}

/// Fifth-order WENO (Jiang & Peng) with Osher & Fedkiw's scale-aware epsilon.
///
/// `eps = 1e-6 * max_m d_m^2` over the six first differences of the stencil (shared by the
/// left and the right derivative) plus a floor that only matters for data flat to 1e-10.
/// The nonlinear weights `c_k / (S_k + eps)^2` are evaluated as
/// `c_k / q_k^2` with `q_k = S_k / eps + 1`, multiplied through by `q_1^2 q_2^2 q_3^2`: the
/// same weights with two divisions instead of four, and no overflow or underflow in f32
/// because `1 <= q_k <= 1 + 33 * 1e6` (the smoothness indicators are at most 33 times the
/// largest squared difference).
#[derive(Clone, Copy, Debug)]
pub struct Weno5;

/// Relative epsilon of the WENO5 weights.
const WENO_EPS: f32 = 1e-6;
/// Absolute floor of the epsilon.
const WENO_EPS_FLOOR: f32 = 1e-20;

/// Smoothness indicator from a second difference `e` and a one-sided combination `b`.
#[inline(always)]
fn smoothness(e: f32, b: f32) -> f32 {
    (13.0 / 12.0 * e).mul_add(e, 0.25 * b * b)
}

/// The WENO5 value from candidate approximations `phi` and smoothness indicators `s`
/// (both ordered from the upwind side), with `inv_eps = 1 / eps`.
#[inline(always)]
fn weno5_weighted(phi: [f32; 3], s: [f32; 3], inv_eps: f32) -> f32 {
    let q = s.map(|s| s.mul_add(inv_eps, 1.0));
    let qq = q.map(|q| q * q);
    // Weights 0.1, 0.6, 0.3 over q_k^2, multiplied through by qq1 qq2 qq3.
    let w1 = 0.1 * (qq[1] * qq[2]);
    let w2 = 0.6 * (qq[0] * qq[2]);
    let w3 = 0.3 * (qq[0] * qq[1]);
    w1.mul_add(phi[0], w2.mul_add(phi[1], w3 * phi[2])) / (w1 + w2 + w3)
}

/// The WENO5 combination of five differences `v1..v5` ordered from the upwind side, with
/// the epsilon of those five alone (the reference form of [`Weno5`], for tests).
pub fn weno5_combination(v1: f32, v2: f32, v3: f32, v4: f32, v5: f32) -> f32 {
    let largest = (v1 * v1).max(v2 * v2).max(v3 * v3).max(v4 * v4).max(v5 * v5);
    let eps = WENO_EPS * largest + WENO_EPS_FLOOR;
    let phi = [
        v1 * (1.0 / 3.0) - v2 * (7.0 / 6.0) + v3 * (11.0 / 6.0),
        v2 * (-1.0 / 6.0) + v3 * (5.0 / 6.0) + v4 * (1.0 / 3.0),
        v3 * (1.0 / 3.0) + v4 * (5.0 / 6.0) - v5 * (1.0 / 6.0),
    ];
    let s = [
        smoothness(v1 - 2.0 * v2 + v3, v1 - 4.0 * v2 + 3.0 * v3),
        smoothness(v2 - 2.0 * v3 + v4, v2 - v4),
        smoothness(v3 - 2.0 * v4 + v5, 3.0 * v3 - 4.0 * v4 + v5),
    ];
    weno5_weighted(phi, s, 1.0 / eps)
}

impl Stencil for Weno5 {
    const REACH: usize = 3;

    #[inline(always)]
    fn left_right(v: [f32; 7], inv_h: f32) -> (f32, f32) {
        let [d0, d1, d2, d3, d4, d5] = differences(v, inv_h);
        let largest = (d0 * d0).max(d1 * d1).max(d2 * d2).max(d3 * d3).max(d4 * d4).max(d5 * d5);
        let inv_eps = 1.0 / WENO_EPS.mul_add(largest, WENO_EPS_FLOOR);
        // Second differences; the middle two serve both sides.
        let e1 = d0 - 2.0 * d1 + d2;
        let e2 = d1 - 2.0 * d2 + d3;
        let e3 = d2 - 2.0 * d3 + d4;
        let e4 = d3 - 2.0 * d4 + d5;
        // Left derivative: v1..v5 = d0..d4.
        let left = weno5_weighted(
            [
                d0 * (1.0 / 3.0) - d1 * (7.0 / 6.0) + d2 * (11.0 / 6.0),
                d1 * (-1.0 / 6.0) + d2 * (5.0 / 6.0) + d3 * (1.0 / 3.0),
                d2 * (1.0 / 3.0) + d3 * (5.0 / 6.0) - d4 * (1.0 / 6.0),
            ],
            [
                smoothness(e1, d0 - 4.0 * d1 + 3.0 * d2),
                smoothness(e2, d1 - d3),
                smoothness(e3, 3.0 * d2 - 4.0 * d3 + d4),
            ],
            inv_eps,
        );
        // Right derivative: v1..v5 = d5..d1.
        let right = weno5_weighted(
            [
                d5 * (1.0 / 3.0) - d4 * (7.0 / 6.0) + d3 * (11.0 / 6.0),
                d4 * (-1.0 / 6.0) + d3 * (5.0 / 6.0) + d2 * (1.0 / 3.0),
                d3 * (1.0 / 3.0) + d2 * (5.0 / 6.0) - d1 * (1.0 / 6.0),
            ],
            [
                smoothness(e4, d5 - 4.0 * d4 + 3.0 * d3),
                smoothness(e3, d4 - d2),
                smoothness(e2, 3.0 * d3 - 4.0 * d2 + d1),
            ],
            inv_eps,
        );
        (left, right)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(f: impl Fn(f64) -> f64, x: f64, h: f64) -> [f32; 7] {
        std::array::from_fn(|m| f(x + (m as f64 - 3.0) * h) as f32)
    }

    fn error<S: Stencil>(f: impl Fn(f64) -> f64, df: impl Fn(f64) -> f64, x: f64, h: f64) -> f64 {
        let (l, r) = S::left_right(samples(&f, x, h), (1.0 / h) as f32);
        (f64::from(l) - df(x)).abs().max((f64::from(r) - df(x)).abs())
    }

    #[test]
    fn every_scheme_is_exact_on_lines() {
        let f = |x: f64| 3.0 * x - 1.0;
        for (l, r) in [
            Upwind1::left_right(samples(f, 0.3, 0.1), 10.0),
            Eno2::left_right(samples(f, 0.3, 0.1), 10.0),
            Weno5::left_right(samples(f, 0.3, 0.1), 10.0),
        ] {
            assert!((l - 3.0).abs() < 1e-4 && (r - 3.0).abs() < 1e-4, "{l} {r}");
        }
    }

    #[test]
    fn eno2_is_exact_on_parabolas() {
        let (l, r) = Eno2::left_right(samples(|x| x * x, 0.5, 0.1), 10.0);
        assert!((l - 1.0).abs() < 1e-4 && (r - 1.0).abs() < 1e-4, "{l} {r}");
    }

    /// Observed order on a smooth function: halving h divides the error by about 2^order.
    fn observed_order<S: Stencil>() -> f64 {
        let (f, df) = (|x: f64| (2.0 * x).sin(), |x: f64| 2.0 * (2.0 * x).cos());
        let e1 = error::<S>(f, df, 0.4, 0.08);
        let e2 = error::<S>(f, df, 0.4, 0.04);
        (e1 / e2).log2()
    }

    #[test]
    fn orders_of_accuracy_on_smooth_data() {
        assert!((observed_order::<Upwind1>() - 1.0).abs() < 0.2);
        assert!((observed_order::<Eno2>() - 2.0).abs() < 0.3);
        assert!(observed_order::<Weno5>() > 4.0, "{}", observed_order::<Weno5>());
    }

    #[test]
    fn weno5_does_not_oscillate_across_a_kink() {
        // |x| sampled around 0: one-sided derivatives must stay within [-1, 1].
        for x in [-0.15, -0.05, 0.0, 0.05, 0.15] {
            let (l, r) = Weno5::left_right(samples(f64::abs, x, 0.1), 10.0);
            assert!(l.abs() <= 1.0 + 1e-3 && r.abs() <= 1.0 + 1e-3, "x = {x}: {l} {r}");
        }
    }

    #[test]
    fn weno5_matches_its_reference_form() {
        // The fused left/right form differs from the textbook one only in sharing epsilon.
        let v = samples(|x| (3.0 * x).sin() + x.abs(), 0.05, 0.1);
        let d: [f32; 6] = std::array::from_fn(|m| (v[m + 1] - v[m]) * 10.0);
        let (l, r) = Weno5::left_right(v, 10.0);
        assert!((l - weno5_combination(d[0], d[1], d[2], d[3], d[4])).abs() < 1e-3);
        assert!((r - weno5_combination(d[5], d[4], d[3], d[2], d[1])).abs() < 1e-3);
    }

    #[test]
    fn weno5_is_finite_on_flat_data() {
        let (l, r) = Weno5::left_right([2.0; 7], 4.0);
        assert_eq!((l, r), (0.0, 0.0));
    }

    #[test]
    fn left_and_right_mirror() {
        // Mirroring the data swaps and negates the one-sided derivatives.
        let v = samples(|x| (3.0 * x).exp().sin(), 0.2, 0.05);
        let mut m = v;
        m.reverse();
        let (l, r) = Weno5::left_right(v, 20.0);
        let (ml, mr) = Weno5::left_right(m, 20.0);
        assert!((l + mr).abs() < 1e-4 && (r + ml).abs() < 1e-4);
    }
}
