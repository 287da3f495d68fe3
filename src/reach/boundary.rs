//! A field with ghost nodes around the grid, filled by linear extrapolation, over `N` axes.
//!
//! Ghost nodes let the stencils run without branches at the edges (as in ndarray's `life`
//! example). Extrapolating linearly from the two outermost nodes is the boundary condition
//! of Mitchell's toolbox and of hj_reachability.
//!
//! The solver works on *planes*: for fixed interior indices of the first `N - 2` axes, the
//! padded block over the last two axes, which is contiguous. Planes are independent, so the
//! solver computes them, and fills their ghosts, in parallel.

use ndarray::{ArrayD, ArrayViewD, ArrayViewMutD, IxDyn};

/// Ghost nodes on each side of each axis (enough for WENO5).
pub const GHOSTS: usize = 3;

/// An `N`-axis f32 field in C order with [`GHOSTS`] ghost nodes on every side.
#[derive(Clone, Debug)]
pub struct PaddedField<const N: usize> {
    /// Values including ghosts, C order.
    pub data: Vec<f32>,
    /// Interior shape.
    pub shape: [usize; N],
    /// Stride of each axis in `data`.
    pub strides: [usize; N],
}

impl<const N: usize> PaddedField<N> {
    /// A zero field with interior `shape`.
    pub fn zeros(shape: [usize; N]) -> Self {
        let padded = shape.map(|n| n + 2 * GHOSTS);
        let mut strides = [1; N];
        for d in (0..N.saturating_sub(1)).rev() {
            strides[d] = strides[d + 1] * padded[d + 1];
        }
        Self { data: vec![0.0; padded.iter().product()], shape, strides }
    }

    /// A field holding `values` (shaped `shape`), ghosts filled.
    pub fn from_interior(values: ArrayViewD<'_, f32>) -> Self {
        let shape: [usize; N] = values.shape().try_into().expect("values of N axes");
        let mut field = Self::zeros(shape);
        field.set_interior(values);
        field
    }

    /// Where each run of interior nodes along the last axis starts in `data`, one run per
    /// interior index of the other axes, in C order.
    fn runs(&self) -> impl Iterator<Item = usize> + '_ {
        let outer: usize = self.shape[..N - 1].iter().product();
        (0..outer).map(move |flat| {
            let mut rest = flat;
            let mut at = GHOSTS;
            for d in (0..N - 1).rev() {
                at += (rest % self.shape[d] + GHOSTS) * self.strides[d];
                rest /= self.shape[d];
            }
            at
        })
    }

    /// Overwrites the interior with `values` and fills the ghosts.
    pub fn set_interior(&mut self, values: ArrayViewD<'_, f32>) {
        assert_eq!(values.shape(), &self.shape[..]);
        let values = values.as_standard_layout();
        let flat = values.as_slice().expect("standard layout");
        let n = self.shape[N - 1];
        let starts: Vec<usize> = self.runs().collect();
        for (run, at) in starts.into_iter().enumerate() {
            self.data[at..at + n].copy_from_slice(&flat[run * n..(run + 1) * n]);
        }
        self.fill_ghosts();
    }

    /// Linear index of interior node `node`.
    #[inline(always)]
    pub fn index(&self, node: [usize; N]) -> usize {
        (0..N).map(|d| (node[d] + GHOSTS) * self.strides[d]).sum()
    }

    /// The interior as an owned array.
    pub fn to_interior(&self) -> ArrayD<f32> {
        let mut out = ArrayD::zeros(IxDyn(&self.shape));
        self.copy_interior_into(out.view_mut());
        out
    }

    /// Copies the interior nodes into `out` (shaped like the interior, standard layout), run
    /// by run along the last axis, in parallel.
    pub fn copy_interior_into(&self, mut out: ArrayViewMutD<'_, f32>) {
        use rayon::prelude::*;
        assert_eq!(out.shape(), &self.shape[..]);
        let n = self.shape[N - 1];
        let starts: Vec<usize> = self.runs().collect();
        let flat = out.as_slice_mut().expect("standard layout");
        flat.par_chunks_mut(n)
            .zip(starts.par_iter())
            .for_each(|(dst, &at)| dst.copy_from_slice(&self.data[at..at + n]));
    }

    /// Fills every ghost node by linear extrapolation along each axis in turn (last axis
    /// first, so that edges and corners extrapolate already-extrapolated values).
    pub fn fill_ghosts(&mut self) {
        let planes = plane_starts(self.shape, self.strides);
        let (plane, shape) = (planes.plane, self.shape);
        for &at in &planes.starts {
            Self::fill_plane_ghosts(&mut self.data[at..at + plane], shape);
        }
        self.fill_outer_ghosts();
    }

    /// Fills the ghosts of one interior plane (along the last two axes), given the field's
    /// interior shape.
    pub fn fill_plane_ghosts(plane: &mut [f32], shape: [usize; N]) {
        let (n1, n2) = (shape[N - 2], shape[N - 1]);
        let s1 = n2 + 2 * GHOSTS;
        for j in GHOSTS..GHOSTS + n1 {
            extrapolate(&mut plane[j * s1..][..s1], n2, 1);
        }
        extrapolate_blocks(plane, n1, s1, s1);
    }

    /// Fills the ghost positions along the first `N - 2` axes from the (complete) planes:
    /// axis `N - 3` first (over the interior of the axes before it), then on to axis 0 (over
    /// every padded position of the axes after it).
    pub fn fill_outer_ghosts(&mut self) {
        for d in (0..N.saturating_sub(2)).rev() {
            let block = self.strides[d];
            // Interior positions of the axes before `d`.
            let outer: usize = self.shape[..d].iter().product();
            for flat in 0..outer {
                let mut rest = flat;
                let mut at = 0;
                for e in (0..d).rev() {
                    at += (rest % self.shape[e] + GHOSTS) * self.strides[e];
                    rest /= self.shape[e];
                }
                let len = (self.shape[d] + 2 * GHOSTS) * block;
                extrapolate_blocks(&mut self.data[at..at + len], self.shape[d], block, block);
            }
        }
    }
}

/// Where the interior planes of a field start, and how long each is.
pub struct Planes {
    /// Offsets in `data`, in C order of the first `N - 2` axes' interior indices.
    pub starts: Vec<usize>,
    /// Length of a plane.
    pub plane: usize,
}

/// The interior planes of a field of interior `shape` and `strides`.
pub fn plane_starts<const N: usize>(shape: [usize; N], strides: [usize; N]) -> Planes {
    let plane = (shape[N - 2] + 2 * GHOSTS) * strides[N - 2];
    let outer: usize = shape[..N - 2].iter().product();
    let starts = (0..outer)
        .map(|flat| {
            let mut rest = flat;
            let mut at = 0;
            for d in (0..N - 2).rev() {
                at += (rest % shape[d] + GHOSTS) * strides[d];
                rest /= shape[d];
            }
            at
        })
        .collect();
    Planes { starts, plane }
}

/// Extrapolates the ghosts of a 1-D line of `n` interior values with `GHOSTS` ghosts on
/// each side, element stride `stride`.
fn extrapolate(line: &mut [f32], n: usize, stride: usize) {
    let at = |m: usize| m * stride;
    let (first, second) = (line[at(GHOSTS)], line[at(GHOSTS + 1)]);
    let (last, before) = (line[at(GHOSTS + n - 1)], line[at(GHOSTS + n - 2)]);
    for g in 1..=GHOSTS {
        line[at(GHOSTS - g)] = first + g as f32 * (first - second);
        line[at(GHOSTS + n - 1 + g)] = last + g as f32 * (last - before);
    }
}

/// [`extrapolate`] applied to contiguous blocks of `block` values at stride `stride`:
/// element-wise over the block, which the compiler vectorises.
fn extrapolate_blocks(data: &mut [f32], n: usize, stride: usize, block: usize) {
    for g in 1..=GHOSTS {
        for (lo, near, far) in [(GHOSTS - g, GHOSTS, GHOSTS + 1), (GHOSTS + n - 1 + g, GHOSTS + n - 1, GHOSTS + n - 2)]
        {
            for e in 0..block {
                let (a, b) = (data[near * stride + e], data[far * stride + e]);
                data[lo * stride + e] = a + g as f32 * (a - b);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_affine<const N: usize>(shape: [usize; N], f: impl Fn(&[f32]) -> f32) {
        let values = ArrayD::from_shape_fn(IxDyn(&shape), |idx| {
            let x: Vec<f32> = (0..N).map(|d| idx[d] as f32).collect();
            f(&x)
        });
        let field = PaddedField::<N>::from_interior(values.view());
        let padded = shape.map(|n| n + 2 * GHOSTS);
        for (flat, &got) in field.data.iter().enumerate() {
            let mut rest = flat;
            let mut x = vec![0.0f32; N];
            for d in (0..N).rev() {
                x[d] = (rest % padded[d]) as f32 - GHOSTS as f32;
                rest /= padded[d];
            }
            let want = f(&x);
            assert!((got - want).abs() < 1e-3, "{x:?}: {got} vs {want}");
        }
        assert_eq!(field.to_interior(), values);
    }

    #[test]
    fn ghosts_extend_affine_fields_exactly_in_three_and_four_axes() {
        check_affine([4, 5, 6], |x| 2.0 * x[0] - 0.5 * x[1] + 3.0 * x[2] + 1.0);
        check_affine([3, 4, 5, 6], |x| 2.0 * x[0] - 0.5 * x[1] + 3.0 * x[2] - x[3] + 1.0);
    }
}
