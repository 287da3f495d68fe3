//! A field with ghost nodes around the grid, filled by linear extrapolation.
//!
//! Ghost nodes let the stencils run without branches at the edges (as in ndarray's `life`
//! example). Extrapolating linearly from the two outermost nodes is the boundary condition
//! of Mitchell's toolbox and of hj_reachability.

use ndarray::{Array3, ArrayView3};

/// Ghost nodes on each side of each axis (enough for WENO5).
pub const GHOSTS: usize = 3;

/// A 3-D f32 field in C order with [`GHOSTS`] ghost nodes on every side.
#[derive(Clone, Debug)]
pub struct PaddedField {
    /// Values including ghosts, C order.
    pub data: Vec<f32>,
    /// Interior shape.
    pub shape: [usize; 3],
    /// Stride of the first axis (a padded plane).
    pub stride0: usize,
    /// Stride of the second axis (a padded row).
    pub stride1: usize,
}

impl PaddedField {
    /// A zero field with interior `shape`.
    pub fn zeros(shape: [usize; 3]) -> Self {
        let p = shape.map(|n| n + 2 * GHOSTS);
        Self { data: vec![0.0; p[0] * p[1] * p[2]], shape, stride0: p[1] * p[2], stride1: p[2] }
    }

    /// A field holding `values`, ghosts filled.
    pub fn from_interior(values: ArrayView3<'_, f32>) -> Self {
        let s = values.shape();
        let mut field = Self::zeros([s[0], s[1], s[2]]);
        field.set_interior(values);
        field
    }

    /// Overwrites the interior with `values` and fills the ghosts.
    pub fn set_interior(&mut self, values: ArrayView3<'_, f32>) {
        assert_eq!(values.shape(), &self.shape);
        for ((i, j, k), &v) in values.indexed_iter() {
            let at = self.index(i, j, k);
            self.data[at] = v;
        }
        self.fill_ghosts();
    }

    /// Linear index of interior node `(i, j, k)`.
    #[inline(always)]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (i + GHOSTS) * self.stride0 + (j + GHOSTS) * self.stride1 + k + GHOSTS
    }

    /// The interior as an owned array.
    pub fn to_interior(&self) -> Array3<f32> {
        let [n0, n1, n2] = self.shape;
        Array3::from_shape_fn((n0, n1, n2), |(i, j, k)| self.data[self.index(i, j, k)])
    }

    /// Copies the interior nodes into `out` (shaped like the interior).
    pub fn copy_interior_into(&self, mut out: ndarray::ArrayViewMut3<'_, f32>) {
        for ((i, j, k), o) in out.indexed_iter_mut() {
            *o = self.data[self.index(i, j, k)];
        }
    }

    /// Fills every ghost node by linear extrapolation along each axis in turn (last axis
    /// first, so that edges and corners extrapolate already-extrapolated values).
    pub fn fill_ghosts(&mut self) {
        let s0 = self.stride0;
        for i in GHOSTS..GHOSTS + self.shape[0] {
            Self::fill_plane_ghosts(&mut self.data[i * s0..][..s0], self.shape);
        }
        self.fill_outer_ghosts();
    }

    /// Fills the ghosts of one interior plane (along the last two axes), given the field's
    /// interior shape. Planes are independent, so the solver does this in parallel.
    pub fn fill_plane_ghosts(plane: &mut [f32], shape: [usize; 3]) {
        let [_, n1, n2] = shape;
        let s1 = n2 + 2 * GHOSTS;
        for j in GHOSTS..GHOSTS + n1 {
            extrapolate(&mut plane[j * s1..][..s1], n2, 1);
        }
        extrapolate_blocks(plane, n1, s1, s1);
    }

    /// Fills the ghost planes along the first axis from the (complete) interior planes.
    pub fn fill_outer_ghosts(&mut self) {
        let p0 = self.shape[0] + 2 * GHOSTS;
        extrapolate_blocks(&mut self.data[..p0 * self.stride0], self.shape[0], self.stride0, self.stride0);
    }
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

    #[test]
    fn ghosts_extend_affine_fields_exactly() {
        let f = |i: f32, j: f32, k: f32| 2.0 * i - 0.5 * j + 3.0 * k + 1.0;
        let values = Array3::from_shape_fn((4, 5, 6), |(i, j, k)| f(i as f32, j as f32, k as f32));
        let field = PaddedField::from_interior(values.view());
        let g = GHOSTS as isize;
        let p = field.shape.map(|n| n + 2 * GHOSTS);
        for a in 0..p[0] {
            for b in 0..p[1] {
                for c in 0..p[2] {
                    let want = f((a as isize - g) as f32, (b as isize - g) as f32, (c as isize - g) as f32);
                    let got = field.data[a * field.stride0 + b * field.stride1 + c];
                    assert!((got - want).abs() < 1e-4, "({a},{b},{c}): {got} vs {want}");
                }
            }
        }
        assert_eq!(field.to_interior(), values);
    }
}
