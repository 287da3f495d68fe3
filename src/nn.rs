//! The multilayer perceptron of the comfort autoencoder and of the Q-networks, on `ndarray`:
//! dense layers, ReLU after every hidden layer, identity at the output, Kaiming-uniform
//! weights drawn from a seed, zero biases; backpropagation written out and Adam.
//!
//! The networks are small (at most a few hundred units, batches of tens to thousands of
//! rows), so a general tensor library mostly adds overhead per operation: here a forward
//! and a backward pass are a handful of matrix products ([`matmul`], the same bits on every
//! CPU) into buffers that are reused between calls.
//! A gradient check against finite differences keeps the backward pass honest.

use ndarray::{Array1, Array2, ArrayView2, ArrayViewMut2, Axis, Zip, s};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Uniform};

use crate::onnx::{Activation, DenseLayer};

/// One dense layer `y = x W^T + b`.
#[derive(Clone, Debug, PartialEq)]
struct Dense {
    /// `W^T`, `[inputs, outputs]`: the forward pass reads its rows contiguously (ONNX's
    /// `Gemm` with `transB = 1` takes `W` itself, which the export writes).
    weight_t: Array2<f32>,
    /// `[outputs]`.
    bias: Array1<f32>,
}

/// A trainable MLP.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    layers: Vec<Dense>,
}

/// What a forward pass keeps for the backward pass, reused between calls of one batch size.
#[derive(Debug, Default)]
pub struct Workspace {
    /// `acts[0]` is the input, `acts[l + 1]` the output of layer `l` (after its activation).
    acts: Vec<Array2<f32>>,
    /// `deltas[l]`: the loss's derivative with respect to layer `l`'s pre-activation output.
    deltas: Vec<Array2<f32>>,
}

/// Gradients (or Adam moments) shaped like a network's parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Gradients {
    layers: Vec<(Array2<f32>, Array1<f32>)>,
}

impl Gradients {
    /// Zeros shaped like `net`.
    pub fn zeros_like(net: &Mlp) -> Self {
        Self {
            layers: net
                .layers
                .iter()
                .map(|d| (Array2::zeros(d.weight_t.raw_dim()), Array1::zeros(d.bias.len())))
                .collect(),
        }
    }
}

impl Mlp {
    /// Layers of the given widths (input first, output last), initialised from `seed`: weights
    /// uniform in `+-sqrt(3 / inputs)` (Kaiming-uniform for ReLU), biases zero.
    pub fn new(widths: &[usize], seed: u64) -> Self {
        assert!(widths.len() >= 2 && widths.iter().all(|&w| w > 0), "an MLP needs at least two positive widths");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let layers = widths
            .windows(2)
            .map(|w| {
                let (inputs, outputs) = (w[0], w[1]);
                let bound = (3.0 / inputs as f64).sqrt();
                let dist = Uniform::new(-bound, bound).expect("a positive bound");
                // Drawn row by row of W, `[outputs, inputs]`.
                let weight = Array2::from_shape_simple_fn((outputs, inputs), || dist.sample(&mut rng) as f32);
                Dense {
                    weight_t: weight.reversed_axes().as_standard_layout().into_owned(),
                    bias: Array1::zeros(outputs),
                }
            })
            .collect();
        Self { layers }
    }

    /// The network of `layers` (ReLU after every hidden layer, identity at the output, as
    /// [`Mlp::dense_layers`] gives them); an error when they do not chain or their activations
    /// are not this network's.
    pub fn from_dense_layers(layers: &[DenseLayer]) -> Result<Self, String> {
        let last = layers.len().checked_sub(1).ok_or("no layers")?;
        let mut out = Vec::with_capacity(layers.len());
        for (i, l) in layers.iter().enumerate() {
            let want = if i < last { Activation::Relu } else { Activation::Identity };
            if l.activation != want || l.weight.len() != l.inputs * l.outputs || l.bias.len() != l.outputs {
                return Err(format!("layer {i} is not a dense layer of this network's form"));
            }
            if i > 0 && layers[i - 1].outputs != l.inputs {
                return Err(format!("layer {i} takes {} inputs after {} outputs", l.inputs, layers[i - 1].outputs));
            }
            let weight = Array2::from_shape_vec((l.outputs, l.inputs), l.weight.clone()).map_err(|e| e.to_string())?;
            let weight_t = weight.reversed_axes().as_standard_layout().into_owned();
            out.push(Dense { weight_t, bias: Array1::from(l.bias.clone()) });
        }
        Ok(Self { layers: out })
    }

    /// The network the project's own ONNX export of it holds (`onnx::export::read_mlp`).
    pub fn from_onnx(bytes: &[u8]) -> Result<Self, String> {
        Self::from_dense_layers(&crate::onnx::export::read_mlp(bytes)?)
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.layers[0].weight_t.nrows()
    }

    /// Output width.
    pub fn outputs(&self) -> usize {
        self.layers[self.layers.len() - 1].weight_t.ncols()
    }

    /// Number of parameters.
    pub fn parameters(&self) -> usize {
        self.layers.iter().map(|d| d.weight_t.len() + d.bias.len()).sum()
    }

    /// The output for a `[n, inputs]` batch.
    pub fn forward(&self, x: ArrayView2<'_, f32>) -> Array2<f32> {
        let mut ws = Workspace::default();
        self.forward_with(x, &mut ws).to_owned()
    }

    /// The output for a `[n, inputs]` batch, keeping in `ws` what [`Mlp::backward`] needs.
    pub fn forward_with<'w>(&self, x: ArrayView2<'_, f32>, ws: &'w mut Workspace) -> ArrayView2<'w, f32> {
        assert_eq!(x.ncols(), self.inputs(), "input width");
        let n = x.nrows();
        let shapes_differ = ws.acts.len() != self.layers.len() + 1 || ws.acts[0].nrows() != n;
        if shapes_differ {
            ws.acts = std::iter::once(self.inputs())
                .chain(self.layers.iter().map(|d| d.weight_t.ncols()))
                .map(|w| Array2::zeros((n, w)))
                .collect();
            ws.deltas = self.layers.iter().map(|d| Array2::zeros((n, d.weight_t.ncols()))).collect();
        }
        ws.acts[0].assign(&x);
        let last = self.layers.len() - 1;
        for (l, d) in self.layers.iter().enumerate() {
            let (before, after) = ws.acts.split_at_mut(l + 1);
            let (input, out) = (&before[l], &mut after[0]);
            // out = b (broadcast), then out += x W^T.
            out.assign(&d.bias.broadcast((n, d.bias.len())).expect("bias broadcasts over rows"));
            matmul(input.view(), d.weight_t.view(), out.view_mut(), true);
            if l < last {
                out.mapv_inplace(|v| v.max(0.0));
            }
        }
        ws.acts[last + 1].view()
    }

    /// Backpropagates `grad_out` (the loss's derivative with respect to the output of the last
    /// [`Mlp::forward_with`] through `ws`) into `grads` (overwritten).
    pub fn backward(&self, ws: &mut Workspace, grad_out: ArrayView2<'_, f32>, grads: &mut Gradients) {
        match crate::cpu::kernels() {
            // SAFETY: `cpu::kernels` checked at run time that this CPU has the features each
            // build uses.
            #[cfg(target_arch = "x86_64")]
            crate::cpu::Kernels::Avx512 => unsafe { self.backward_avx512(ws, grad_out, grads) },
            #[cfg(target_arch = "x86_64")]
            crate::cpu::Kernels::Avx2 => unsafe { self.backward_avx2(ws, grad_out, grads) },
            _ => self.backward_here(ws, grad_out, grads),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn backward_avx2(&self, ws: &mut Workspace, grad_out: ArrayView2<'_, f32>, grads: &mut Gradients) {
        self.backward_here(ws, grad_out, grads);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
    fn backward_avx512(&self, ws: &mut Workspace, grad_out: ArrayView2<'_, f32>, grads: &mut Gradients) {
        self.backward_here(ws, grad_out, grads);
    }

    /// The backward pass (its element-wise loops vectorise for the caller's instruction set).
    #[inline(always)]
    fn backward_here(&self, ws: &mut Workspace, grad_out: ArrayView2<'_, f32>, grads: &mut Gradients) {
        let last = self.layers.len() - 1;
        ws.deltas[last].assign(&grad_out);
        for l in (0..=last).rev() {
            let (gw, gb) = &mut grads.layers[l];
            let delta = &ws.deltas[l];
            // dW^T = x^T delta, db = sum of delta's rows.
            matmul(ws.acts[l].t(), delta.view(), gw.view_mut(), false);
            gb.assign(&delta.sum_axis(Axis(0)));
            if l > 0 {
                let (lower, upper) = ws.deltas.split_at_mut(l);
                let below = &mut lower[l - 1];
                // d(input) = delta W, through the ReLU that made the input: zero where it was.
                matmul(upper[0].view(), self.layers[l].weight_t.t(), below.view_mut(), false);
                Zip::from(below).and(&ws.acts[l]).for_each(|g, &a| {
                    if a <= 0.0 {
                        *g = 0.0;
                    }
                });
            }
        }
    }

    /// Sets every parameter to `other`'s (same widths), as for a target network.
    pub fn copy_from(&mut self, other: &Mlp) {
        for (d, o) in self.layers.iter_mut().zip(&other.layers) {
            d.weight_t.assign(&o.weight_t);
            d.bias.assign(&o.bias);
        }
    }

    /// Moves every parameter a fraction `tau` of the way to `other`'s (Polyak averaging).
    pub fn blend_from(&mut self, other: &Mlp, tau: f32) {
        for (d, o) in self.layers.iter_mut().zip(&other.layers) {
            blend(flat(d.weight_t.view_mut()), o.weight_t.as_slice().expect("standard layout"), tau);
            blend(flat(d.bias.view_mut()), o.bias.as_slice().expect("standard layout"), tau);
        }
    }

    /// The layers for ONNX export.
    pub fn dense_layers(&self) -> Vec<DenseLayer> {
        let last = self.layers.len() - 1;
        self.layers
            .iter()
            .enumerate()
            .map(|(i, d)| DenseLayer {
                weight: d.weight_t.t().iter().copied().collect(),
                bias: d.bias.to_vec(),
                inputs: d.weight_t.nrows(),
                outputs: d.weight_t.ncols(),
                activation: if i < last { Activation::Relu } else { Activation::Identity },
            })
            .collect()
    }
}

/// Adam (Kingma & Ba) with bias correction and no weight decay.
#[derive(Clone, Debug)]
pub struct Adam {
    learning_rate: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    steps: i32,
    m: Gradients,
    v: Gradients,
}

impl Adam {
    /// For the parameters of `net`, with `beta1 = 0.9`, `beta2 = 0.999`, `eps = 1e-8`.
    pub fn new(net: &Mlp, learning_rate: f64) -> Self {
        Self {
            learning_rate: learning_rate as f32,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            steps: 0,
            m: Gradients::zeros_like(net),
            v: Gradients::zeros_like(net),
        }
    }

    /// One step of `net` against `grads`.
    pub fn step(&mut self, net: &mut Mlp, grads: &Gradients) {
        self.steps += 1;
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        let rule = AdamRule {
            b1,
            b2,
            eps,
            lr_t: self.learning_rate / (1.0 - b1.powi(self.steps)),
            v_correction: 1.0 / (1.0 - b2.powi(self.steps)),
        };
        for (l, d) in net.layers.iter_mut().enumerate() {
            let (gw, gb) = &grads.layers[l];
            let ((mw, mb), (vw, vb)) = (&mut self.m.layers[l], &mut self.v.layers[l]);
            rule.apply(
                flat(d.weight_t.view_mut()),
                flat(mw.view_mut()),
                flat(vw.view_mut()),
                gw.as_slice().expect("contiguous"),
            );
            rule.apply(
                flat(d.bias.view_mut()),
                flat(mb.view_mut()),
                flat(vb.view_mut()),
                gb.as_slice().expect("contiguous"),
            );
        }
    }
}

/// `dst += tau (src - dst)`, with AVX-512 or AVX2 where the CPU has them (target-network
/// averaging runs over every parameter after every update).
fn blend(dst: &mut [f32], src: &[f32], tau: f32) {
    #[inline(always)]
    fn here(dst: &mut [f32], src: &[f32], tau: f32) {
        for (w, &v) in dst.iter_mut().zip(src) {
            *w += tau * (v - *w);
        }
    }
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn avx2(dst: &mut [f32], src: &[f32], tau: f32) {
        here(dst, src, tau);
    }
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
    fn avx512(dst: &mut [f32], src: &[f32], tau: f32) {
        here(dst, src, tau);
    }
    match crate::cpu::kernels() {
        // SAFETY: `cpu::kernels` checked at run time that this CPU has the features each
        // build uses.
        #[cfg(target_arch = "x86_64")]
        crate::cpu::Kernels::Avx512 => unsafe { avx512(dst, src, tau) },
        #[cfg(target_arch = "x86_64")]
        crate::cpu::Kernels::Avx2 => unsafe { avx2(dst, src, tau) },
        _ => here(dst, src, tau),
    }
}

/// One Adam step's constants.
#[derive(Clone, Copy)]
struct AdamRule {
    b1: f32,
    b2: f32,
    eps: f32,
    /// The learning rate over the first moment's bias correction.
    lr_t: f32,
    /// One over the second moment's bias correction.
    v_correction: f32,
}

impl AdamRule {
    /// Updates parameters `p` and moments `m`, `v` with gradients `g`, with AVX-512 or AVX2
    /// where the CPU has them (the loop is a large share of a DQN update).
    fn apply(self, p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
        match crate::cpu::kernels() {
            // SAFETY: `cpu::kernels` checked at run time that this CPU has the features the
            // chosen build uses.
            #[cfg(target_arch = "x86_64")]
            crate::cpu::Kernels::Avx512 => unsafe { self.apply_avx512(p, m, v, g) },
            #[cfg(target_arch = "x86_64")]
            crate::cpu::Kernels::Avx2 => unsafe { self.apply_avx2(p, m, v, g) },
            _ => self.apply_here(p, m, v, g),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn apply_avx2(self, p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
        self.apply_here(p, m, v, g);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
    fn apply_avx512(self, p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
        self.apply_here(p, m, v, g);
    }

    #[inline(always)]
    fn apply_here(self, p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
        let Self { b1, b2, eps, lr_t, v_correction } = self;
        for (((p, m), v), &g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= lr_t * *m / ((*v * v_correction).sqrt() + eps);
        }
    }
}

/// `c = a b`, or `c += a b` with `accumulate`, for views of any strides, on this thread.
///
/// The same bits on every CPU (docs/architecture.md, "Results that do not depend on the
/// CPU"): each `c[i][j]` is summed over `k` in order, one product and one addition at a time
/// (no fused multiply-add), and the vector units work across `j` only, so the baseline,
/// AVX2 and AVX-512 builds of the loop compute every element identically.
pub fn matmul(a: ArrayView2<'_, f32>, b: ArrayView2<'_, f32>, mut c: ArrayViewMut2<'_, f32>, accumulate: bool) {
    let ((m, k), (k2, n)) = (a.dim(), b.dim());
    assert!(k == k2 && c.dim() == (m, n), "matmul shapes {:?} x {:?} -> {:?}", a.dim(), b.dim(), c.dim());
    let b = b.as_standard_layout();
    let b = b.as_slice().expect("standard layout is contiguous");
    if !accumulate {
        c.fill(0.0);
    }
    match c.as_slice_mut() {
        Some(out) => tiles(a, b, out, n),
        None => {
            let mut out = c.to_owned();
            tiles(a, b, out.as_slice_mut().expect("owned arrays are contiguous"), n);
            c.assign(&out);
        }
    }
}

/// Rows and columns of a tile held in registers.
const MR: usize = 4;
const NR: usize = 16;

/// `out += a b` for `b` of `k` contiguous rows of `n` and `out` of `m` contiguous rows of
/// `n`, in tiles of `MR x NR` held in registers, in the build for this CPU. Every element is
/// still summed over `k` in order from its value in `out`: the tiles change which loads are
/// shared, not the arithmetic.
fn tiles(a: ArrayView2<'_, f32>, b: &[f32], out: &mut [f32], n: usize) {
    #[inline(always)]
    fn here(a: ArrayView2<'_, f32>, b: &[f32], out: &mut [f32], n: usize) {
        let (m, k) = a.dim();
        let a = a.as_standard_layout();
        let a = a.as_slice().expect("standard layout is contiguous");
        let full = n - n % NR;
        let mut i0 = 0;
        while i0 + MR <= m {
            for j0 in (0..full).step_by(NR) {
                let mut acc = [[0.0f32; NR]; MR];
                for r in 0..MR {
                    for t in 0..NR {
                        acc[r][t] = out[(i0 + r) * n + j0 + t];
                    }
                }
                for kk in 0..k {
                    let mut bv = [0.0f32; NR];
                    bv.copy_from_slice(&b[kk * n + j0..kk * n + j0 + NR]);
                    for r in 0..MR {
                        let ar = a[(i0 + r) * k + kk];
                        for t in 0..NR {
                            acc[r][t] += ar * bv[t];
                        }
                    }
                }
                for r in 0..MR {
                    out[(i0 + r) * n + j0..(i0 + r) * n + j0 + NR].copy_from_slice(&acc[r]);
                }
            }
            i0 += MR;
        }
        // The rest, row by row, in the same order.
        for i in 0..m {
            let from = if i < i0 { full } else { 0 };
            if from == n {
                continue;
            }
            let row = &mut out[i * n + from..(i + 1) * n];
            for kk in 0..k {
                let aik = a[i * k + kk];
                for (o, &bkj) in row.iter_mut().zip(&b[kk * n + from..(kk + 1) * n]) {
                    *o += aik * bkj;
                }
            }
        }
    }
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn avx2(a: ArrayView2<'_, f32>, b: &[f32], out: &mut [f32], n: usize) {
        here(a, b, out, n);
    }
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
    fn avx512(a: ArrayView2<'_, f32>, b: &[f32], out: &mut [f32], n: usize) {
        here(a, b, out, n);
    }
    match crate::cpu::kernels() {
        // SAFETY: `cpu::kernels` checked at run time that this CPU has the features each
        // build uses.
        #[cfg(target_arch = "x86_64")]
        crate::cpu::Kernels::Avx512 => unsafe { avx512(a, b, out, n) },
        #[cfg(target_arch = "x86_64")]
        crate::cpu::Kernels::Avx2 => unsafe { avx2(a, b, out, n) },
        _ => here(a, b, out, n),
    }
}

/// A contiguous array's elements.
fn flat<D: ndarray::Dimension>(a: ndarray::ArrayViewMut<'_, f32, D>) -> &mut [f32] {
    a.into_slice().expect("parameters are contiguous")
}

/// Row `i` of `x` as a `[1, width]` view.
pub fn row(x: ArrayView2<'_, f32>, i: usize) -> ArrayView2<'_, f32> {
    x.slice_move(s![i..i + 1, ..])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn batch(n: usize, width: usize, seed: u64) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Array2::from_shape_simple_fn((n, width), || rng.random_range(-1.0..1.0))
    }

    /// Half the sum of squared outputs, and its derivative.
    fn loss(y: ArrayView2<'_, f32>) -> (f64, Array2<f32>) {
        (y.iter().map(|&v| 0.5 * f64::from(v) * f64::from(v)).sum(), y.to_owned())
    }

    #[test]
    fn backward_matches_finite_differences() {
        let mut net = Mlp::new(&[3, 6, 5, 2], 4);
        // Biases away from zero so that ReLU kinks are not at the probe points.
        for d in &mut net.layers {
            d.bias.iter_mut().enumerate().for_each(|(i, b)| *b = 0.1 * (i as f32 + 1.0));
        }
        let x = batch(7, 3, 1);
        let mut ws = Workspace::default();
        let (_, g_out) = loss(net.forward_with(x.view(), &mut ws));
        let mut grads = Gradients::zeros_like(&net);
        net.backward(&mut ws, g_out.view(), &mut grads);
        let h = 1e-3f32;
        let mut worst = 0.0f64;
        for l in 0..net.layers.len() {
            for idx in 0..net.layers[l].weight_t.len() {
                let probe = |net: &Mlp| loss(net.forward(x.view()).view()).0;
                let (r, c) = (idx / net.layers[l].weight_t.ncols(), idx % net.layers[l].weight_t.ncols());
                let mut plus = net.clone();
                plus.layers[l].weight_t[[r, c]] += h;
                let mut minus = net.clone();
                minus.layers[l].weight_t[[r, c]] -= h;
                let numeric = (probe(&plus) - probe(&minus)) / (2.0 * f64::from(h));
                worst = worst.max((numeric - f64::from(grads.layers[l].0[[r, c]])).abs());
            }
            for j in 0..net.layers[l].bias.len() {
                let probe = |net: &Mlp| loss(net.forward(x.view()).view()).0;
                let mut plus = net.clone();
                plus.layers[l].bias[j] += h;
                let mut minus = net.clone();
                minus.layers[l].bias[j] -= h;
                let numeric = (probe(&plus) - probe(&minus)) / (2.0 * f64::from(h));
                worst = worst.max((numeric - f64::from(grads.layers[l].1[j])).abs());
            }
        }
        assert!(worst < 2e-3, "largest gradient error {worst}");
    }

    #[test]
    fn forward_is_the_layers_composed() {
        let net = Mlp::new(&[2, 3, 1], 9);
        let x = batch(4, 2, 2);
        let y = net.forward(x.view());
        for i in 0..4 {
            let (d0, d1) = (&net.layers[0], &net.layers[1]);
            let h: Vec<f32> = (0..3).map(|j| (d0.weight_t.column(j).dot(&x.row(i)) + d0.bias[j]).max(0.0)).collect();
            let want = d1.weight_t.column(0).dot(&Array1::from(h)) + d1.bias[0];
            assert!((y[[i, 0]] - want).abs() < 1e-6);
        }
        // The same through a workspace sized for another batch first.
        let mut ws = Workspace::default();
        net.forward_with(batch(9, 2, 3).view(), &mut ws);
        assert_eq!(net.forward_with(x.view(), &mut ws), y);
        assert_eq!(net.forward(row(x.view(), 2)).row(0), y.row(2));
    }

    /// Adam fits a linear map (a one-layer network) from noise-free samples.
    #[test]
    fn adam_fits_a_linear_map() {
        let mut net = Mlp::new(&[2, 1], 1);
        let mut opt = Adam::new(&net, 0.05);
        let x = batch(64, 2, 5);
        let target = x.map_axis(Axis(1), |r| 1.5 * r[0] - 0.5 * r[1] + 0.25).insert_axis(Axis(1));
        let (mut ws, mut grads) = (Workspace::default(), Gradients::zeros_like(&net));
        for _ in 0..500 {
            let y = net.forward_with(x.view(), &mut ws).to_owned();
            let g = (&y - &target) * (2.0 / 64.0);
            net.backward(&mut ws, g.view(), &mut grads);
            opt.step(&mut net, &grads);
        }
        let d = &net.layers[0];
        assert!((d.weight_t[[0, 0]] - 1.5).abs() < 1e-3 && (d.weight_t[[1, 0]] + 0.5).abs() < 1e-3, "{:?}", d.weight_t);
        assert!((d.bias[0] - 0.25).abs() < 1e-3, "{}", d.bias[0]);
    }

    #[test]
    fn the_onnx_export_reads_back_as_the_same_network() {
        let net = Mlp::new(&[7, 16, 16, 35], 3);
        let onnx = crate::onnx::export_mlp(&net.dense_layers(), "observation", "scores", "test");
        assert_eq!(Mlp::from_onnx(&onnx).unwrap(), net);
    }

    #[test]
    fn copies_and_blends() {
        let a = Mlp::new(&[3, 5, 2], 1);
        let mut b = Mlp::new(&[3, 5, 2], 2);
        assert_ne!(a, b);
        let mut c = b.clone();
        c.blend_from(&a, 0.5);
        let mid = (&a.layers[0].weight_t + &b.layers[0].weight_t) * 0.5;
        assert!(c.layers[0].weight_t.iter().zip(&mid).all(|(x, y)| (x - y).abs() < 1e-6));
        b.copy_from(&a);
        assert_eq!(a, b);
        assert_eq!((a.inputs(), a.outputs(), a.parameters()), (3, 2, 3 * 5 + 5 + 5 * 2 + 2));
    }
}
