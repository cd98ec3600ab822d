//! Numeric kernels on caller-provided buffers: dense products (on faer,
//! and a few-row product on weights stored transposed), convolution and
//! pooling windows, pooling and ReLU. No kernel allocates.
//!
//! Every product runs with `Par::Seq`: parallelism lives one level up, over
//! objects, so each object's arithmetic (and so its bits) does not depend on
//! the thread count. faer's parallel products split reductions and would.

use faer::linalg::matmul::matmul;
use faer::traits::pulp::{Arch, Simd, WithSimd};
use faer::{Accum, MatMut, MatRef, Par};

/// `y[rows, out] = x[rows, inp] * w^T + b`, all row-major; `w` is a PyTorch
/// `Linear.weight` `[out, inp]`. The bias is written first and the product
/// accumulated onto it, as `addmm` does.
pub fn linear(w: &[f32], b: Option<&[f32]>, x: &[f32], rows: usize, y: &mut [f32]) {
    if rows == 0 || y.is_empty() {
        return;
    }
    let out = y.len() / rows;
    let inp = w.len() / out;
    debug_assert_eq!(w.len(), out * inp);
    debug_assert_eq!(x.len(), rows * inp);
    debug_assert_eq!(y.len(), rows * out);
    let accum = fill_rows_with_bias(y, b, out);
    matmul(
        MatMut::from_row_major_slice_mut(y, rows, out),
        accum,
        MatRef::from_row_major_slice(x, rows, inp),
        MatRef::from_column_major_slice(w, inp, out),
        1.0f32,
        Par::Seq,
    );
}

/// Writes the bias into every row of `y` (row length `out`) and says how the
/// product must then combine with it.
fn fill_rows_with_bias(y: &mut [f32], b: Option<&[f32]>, out: usize) -> Accum {
    match b {
        Some(b) => {
            for row in y.chunks_exact_mut(out) {
                row.copy_from_slice(b);
            }
            Accum::Add
        }
        None => Accum::Replace,
    }
}

/// Makes the calling thread's one-time allocation of faer's packing buffer
/// (thread-local, sized by the cache, taken on a thread's first product
/// above faer's small-matrix threshold) happen now rather than in a frame.
pub fn prepare_thread() {
    const SIDE: usize = 17; // 17^3 is just over the 16^3 threshold
    let (x, w) = ([0.0f32; SIDE * SIDE], [0.0f32; SIDE * SIDE]);
    let mut y = [0.0f32; SIDE * SIDE];
    linear(&w, None, &x, SIDE, &mut y);
}

/// `y[rows, out] += x[rows, inp] * wt`, all row-major, where `wt` is a
/// weight stored transposed at load time (`[inp, out]`, i.e. `w^T` of a
/// PyTorch `[out, inp]` weight). Each output gets the sum of one fused
/// multiply-add per input in order, started from zero, added to it once;
/// so its bits depend neither on the other rows nor on the vector width.
///
/// For products of a few rows on a small weight, such as the LSTM's
/// recurrent one (a row per running tracklet): faer packs the weight on
/// every call, which took as long as the multiply-adds at these sizes.
pub fn add_transposed_product(x: &[f32], wt: &[f32], rows: usize, y: &mut [f32]) {
    if rows == 0 || y.is_empty() {
        return;
    }
    let (inp, out) = (x.len() / rows, y.len() / rows);
    debug_assert_eq!(x.len(), rows * inp);
    debug_assert_eq!(y.len(), rows * out);
    debug_assert_eq!(wt.len(), inp * out);
    Arch::new().dispatch(TransposedProduct {
        x,
        wt,
        y,
        shape: (inp, out),
    });
}

/// Rows and vectors of [`add_transposed_product`]'s register blocks: eight
/// accumulators, the block's weight vectors and a broadcast input fit
/// AVX2's sixteen registers (three rows spilled and ran at a third of the
/// speed of two).
const BLOCK_ROWS: usize = 2;
const BLOCK_VECTORS: usize = 4;

struct TransposedProduct<'a> {
    x: &'a [f32],
    wt: &'a [f32],
    y: &'a mut [f32],
    shape: (usize, usize),
}

impl WithSimd for TransposedProduct<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let TransposedProduct { x, wt, y, shape } = self;
        let (inp, out) = shape;
        let mut x_rows = x.chunks_exact(inp.max(1));
        let mut y_rows = y.chunks_exact_mut(out);
        loop {
            match y_rows.len() {
                0 => break,
                1 => row_block::<S, 1>(simd, wt, shape, take(&mut x_rows), take_mut(&mut y_rows)),
                _ => row_block::<S, BLOCK_ROWS>(
                    simd,
                    wt,
                    shape,
                    take(&mut x_rows),
                    take_mut(&mut y_rows),
                ),
            }
        }
    }
}

/// The next `R` rows of `rows` (an input without columns gives empty ones).
#[inline(always)]
fn take<'a, const R: usize>(rows: &mut std::slice::ChunksExact<'a, f32>) -> [&'a [f32]; R] {
    std::array::from_fn(|_| rows.next().unwrap_or(&[]))
}

#[inline(always)]
fn take_mut<'a, const R: usize>(
    rows: &mut std::slice::ChunksExactMut<'a, f32>,
) -> [&'a mut [f32]; R] {
    std::array::from_fn(|_| rows.next().expect("R rows are left"))
}

/// `R` rows of [`add_transposed_product`]: output columns in register
/// blocks of [`BLOCK_VECTORS`] vectors, then single vectors, then scalars,
/// every one summed in the same order.
#[inline(always)]
fn row_block<S: Simd, const R: usize>(
    simd: S,
    wt: &[f32],
    (inp, out): (usize, usize),
    x: [&[f32]; R],
    mut y: [&mut [f32]; R],
) {
    let lanes = S::F32_LANES;
    let mut column = 0;
    while column + BLOCK_VECTORS * lanes <= out {
        column_block::<S, R, BLOCK_VECTORS>(simd, wt, out, column, &x, &mut y);
        column += BLOCK_VECTORS * lanes;
    }
    while column + lanes <= out {
        column_block::<S, R, 1>(simd, wt, out, column, &x, &mut y);
        column += lanes;
    }
    for column in column..out {
        for (x, y) in x.iter().zip(y.iter_mut()) {
            let sum = (0..inp).fold(0.0f32, |sum, k| x[k].mul_add(wt[k * out + column], sum));
            y[column] += sum;
        }
    }
}

/// `V` vectors of output columns from `column` on, for `R` rows: `R x V`
/// accumulators from zero, one multiply-add per input, then added to `y`.
#[inline(always)]
fn column_block<S: Simd, const R: usize, const V: usize>(
    simd: S,
    wt: &[f32],
    out: usize,
    column: usize,
    x: &[&[f32]; R],
    y: &mut [&mut [f32]; R],
) {
    let width = V * S::F32_LANES;
    let mut acc = [[simd.splat_f32s(0.0); V]; R];
    for (k, w) in wt.chunks_exact(out).enumerate() {
        let (w, _) = S::as_simd_f32s(&w[column..column + width]);
        let w: [S::f32s; V] = std::array::from_fn(|j| w[j]);
        for r in 0..R {
            let x = simd.splat_f32s(x[r][k]);
            for j in 0..V {
                acc[r][j] = simd.mul_add_f32s(x, w[j], acc[r][j]);
            }
        }
    }
    for r in 0..R {
        let (y, _) = S::as_mut_simd_f32s(&mut y[r][column..][..width]);
        for j in 0..V {
            y[j] = simd.add_f32s(y[j], acc[r][j]);
        }
    }
}

/// `w^T` of a row-major `[out, inp]` weight: `[inp, out]`, for
/// [`add_transposed_product`].
pub fn transposed(w: &[f32], out: usize) -> Vec<f32> {
    let inp = w.len() / out.max(1);
    (0..inp)
        .flat_map(|k| (0..out).map(move |j| w[j * inp + k]))
        .collect()
}

pub fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

/// Elementwise `acc = max(acc, x)`.
pub fn max_into(acc: &mut [f32], x: &[f32]) {
    for (a, &v) in acc.iter_mut().zip(x) {
        *a = a.max(v);
    }
}

/// The spatial layout of one 2D convolution or pooling window.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

impl Window {
    /// Output size per axis, or `None` when the window never fits (PyTorch
    /// raises in that case).
    pub fn output(&self) -> Option<(usize, usize)> {
        let along = |size: usize| {
            let padded = size + 2 * self.padding;
            (padded >= self.kernel && self.stride > 0)
                .then(|| (padded - self.kernel) / self.stride + 1)
        };
        Some((along(self.height)?, along(self.width)?))
    }

    /// Rows of the im2col matrix: one per (channel, kernel row, kernel column).
    pub fn patch_len(&self) -> usize {
        self.channels * self.kernel * self.kernel
    }
}

/// Where the channel planes of a batch of images sit in a buffer: plane
/// `(channel, image)` starts at `channel * channel_stride + image *
/// image_stride`. Crops come image-major (CHW per image); the network's
/// activations are channel-major (`[C][images][H*W]`) so that one product
/// covers every image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Planes {
    pub images: usize,
    pub channel_stride: usize,
    pub image_stride: usize,
}

impl Planes {
    /// `[C][images][plane]`.
    pub fn channel_major(images: usize, plane: usize) -> Self {
        Planes {
            images,
            channel_stride: images * plane,
            image_stride: plane,
        }
    }

    /// `[images][channels][plane]`.
    pub fn image_major(images: usize, channels: usize, plane: usize) -> Self {
        Planes {
            images,
            channel_stride: plane,
            image_stride: channels * plane,
        }
    }
}

/// The input rows (or columns) that the window of output row (or column)
/// `o` covers, padding left out.
fn covered(o: usize, window: &Window, len: usize) -> std::ops::Range<usize> {
    let first = o * window.stride;
    let end = (first + window.kernel)
        .saturating_sub(window.padding)
        .min(len);
    first.saturating_sub(window.padding).min(end)..end
}

/// The maximum of `values`, negative infinity for none; a NaN loses to any
/// number, as in [`f32::max`].
fn maximum(values: &[f32]) -> f32 {
    values
        .iter()
        .fold(f32::NEG_INFINITY, |best, &v| best.max(v))
}

/// A max pool's first pass, in place on one plane: row `oi` becomes, for
/// every column, the maximum of the input rows that output row `oi`'s
/// windows cover. Rows first because they go a whole row at a time
/// (vectorised); the strided pass over columns ([`max_pool_columns`]) is
/// then left a third of the values. Every row is read before it is
/// overwritten when `padding < stride` (ResNet's 3/2/1 pool). Padded rows
/// never win, as PyTorch pads with negative infinity.
pub fn max_pool_rows(plane: &mut [f32], window: Window, out_h: usize) {
    let width = window.width;
    debug_assert!(
        window.padding < window.stride,
        "a row would be overwritten before it is read"
    );
    for oi in 0..out_h {
        let rows = covered(oi, &window, window.height);
        let (front, back) = plane.split_at_mut((oi + 1) * width);
        let row = &mut front[oi * width..];
        if rows.is_empty() {
            row.fill(f32::NEG_INFINITY);
            continue;
        }
        // rows.start >= oi (padding < stride): this row or a later one.
        let later = |r: usize| &back[(r - oi - 1) * width..][..width];
        if rows.start > oi {
            row.copy_from_slice(later(rows.start));
        }
        for v in row.iter_mut() {
            *v = f32::NEG_INFINITY.max(*v);
        }
        for r in rows.start + 1..rows.end {
            max_into(row, later(r));
        }
    }
}

/// A max pool's second pass: each output value is the maximum of the
/// columns its window covers in the rows [`max_pool_rows`] left. Together
/// they give the maximum of each window as one pass over all its values
/// would (max is exact in any order).
pub fn max_pool_columns(
    rows: &[f32],
    window: Window,
    (out_h, out_w): (usize, usize),
    y: &mut [f32],
) {
    for (row, out) in rows
        .chunks_exact(window.width)
        .take(out_h)
        .zip(y.chunks_exact_mut(out_w))
    {
        for (oj, value) in out.iter_mut().enumerate() {
            *value = maximum(&row[covered(oj, &window, window.width)]);
        }
    }
}

/// Mean of each plane of `positions` values.
pub fn mean_planes(x: &[f32], positions: usize, y: &mut [f32]) {
    for (plane, out) in x.chunks_exact(positions).zip(y.iter_mut()) {
        *out = plane.iter().sum::<f32>() / positions as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_matches_hand_computation() {
        // w = [[1, 2, 3], [-1, 0, 2]], b = [0.5, -1]
        let w = [1.0, 2.0, 3.0, -1.0, 0.0, 2.0];
        let b = [0.5, -1.0];
        let x = [1.0, 1.0, 1.0, 2.0, -1.0, 0.5];
        let mut y = [0.0; 4];
        linear(&w, Some(&b), &x, 2, &mut y);
        assert_eq!(y, [6.5, 0.0, 2.0, -2.0]);
        linear(&w, None, &x, 2, &mut y);
        assert_eq!(y, [6.0, 1.0, 1.5, -1.0]);
    }

    /// Every output of the few-row product is its starting value plus the
    /// sum, from zero, of one fused multiply-add per input in order,
    /// whichever block (two rows, one row; four vectors, one vector,
    /// scalars) computes it; and it is within f64 rounding of the product.
    #[test]
    fn transposed_product_sums_each_output_in_order() {
        let value =
            |i: usize, salt: usize| ((i * 7919 + salt * 104_729) % 2003) as f32 / 1001.0 - 1.0;
        for rows in 0..=5 {
            for inp in [0, 1, 7, 32] {
                for out in [1, 7, 8, 9, 31, 33, 45, 128] {
                    let w: Vec<f32> = (0..out * inp).map(|i| value(i, 1)).collect();
                    let x: Vec<f32> = (0..rows * inp).map(|i| value(i, 2)).collect();
                    let start: Vec<f32> = (0..rows * out).map(|i| value(i, 3)).collect();
                    let mut y = start.clone();
                    add_transposed_product(&x, &transposed(&w, out), rows, &mut y);
                    for (r, c) in (0..rows).flat_map(|r| (0..out).map(move |c| (r, c))) {
                        let terms = (0..inp).map(|k| (x[r * inp + k], w[c * inp + k]));
                        let sum = terms.clone().fold(0.0f32, |s, (x, w)| x.mul_add(w, s));
                        let exact: f64 = terms.map(|(x, w)| f64::from(x) * f64::from(w)).sum();
                        let at = r * out + c;
                        assert_eq!(
                            y[at].to_bits(),
                            (start[at] + sum).to_bits(),
                            "rows {rows} inp {inp} out {out} at ({r}, {c})"
                        );
                        let error = (f64::from(y[at]) - (f64::from(start[at]) + exact)).abs();
                        assert!(
                            error < 1e-5,
                            "rows {rows} inp {inp} out {out}: off by {error}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn transposed_weight_swaps_rows_and_columns() {
        // w = [[1, 2, 3], [4, 5, 6]] ([out = 2, inp = 3]).
        assert_eq!(
            transposed(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2),
            [1.0, 4.0, 2.0, 5.0, 3.0, 6.0]
        );
    }

    #[test]
    fn strided_convolution_output_size_follows_pytorch() {
        let window = Window {
            channels: 3,
            height: 84,
            width: 84,
            kernel: 7,
            stride: 2,
            padding: 3,
        };
        assert_eq!(window.output(), Some((42, 42)));
        let tiny = Window {
            height: 1,
            width: 1,
            kernel: 7,
            padding: 0,
            ..window
        };
        assert_eq!(tiny.output(), None);
    }

    #[test]
    fn max_pool_ignores_padding_and_takes_window_maximum() {
        let x = [-1.0, -2.0, -3.0, -4.0, -5.0, -6.0, -7.0, -8.0, -9.0];
        let window = Window {
            channels: 1,
            height: 3,
            width: 3,
            kernel: 3,
            stride: 2,
            padding: 1,
        };
        let (oh, ow) = window.output().unwrap();
        let mut y = [0.0; 4];
        let mut plane = x;
        max_pool_rows(&mut plane, window, oh);
        max_pool_columns(&plane, window, (oh, ow), &mut y);
        assert_eq!(y, [-1.0, -2.0, -4.0, -5.0]);
    }

    #[test]
    fn two_pass_max_pool_is_the_maximum_over_each_window() {
        // Odd and even sides, negative values (so zero padding would win
        // if it were counted) and a NaN, which loses to any number.
        for (height, width) in [(9, 8), (8, 9), (1, 1), (2, 5)] {
            let window = Window {
                channels: 1,
                height,
                width,
                kernel: 3,
                stride: 2,
                padding: 1,
            };
            let x: Vec<f32> = (0..height * width)
                .map(|i| -((i * 37 % 23) as f32) - 0.5)
                .collect();
            let mut plane = x.clone();
            plane[width.min(height * width - 1)] = f32::NAN;
            let with_nan = plane.clone();
            let (oh, ow) = window.output().unwrap();
            let mut y = vec![0.0; oh * ow];
            max_pool_rows(&mut plane, window, oh);
            max_pool_columns(&plane, window, (oh, ow), &mut y);
            for oi in 0..oh {
                for oj in 0..ow {
                    let mut best = f32::NEG_INFINITY;
                    for i in (2 * oi).saturating_sub(1)..(2 * oi + 2).min(height) {
                        for j in (2 * oj).saturating_sub(1)..(2 * oj + 2).min(width) {
                            let v = with_nan[i * width + j];
                            if v > best {
                                best = v;
                            }
                        }
                    }
                    assert_eq!(y[oi * ow + oj], best, "{height}x{width} at ({oi}, {oj})");
                }
            }
        }
    }

    #[test]
    fn relu_and_means() {
        let mut v = [-1.0, 0.0, 2.0];
        relu(&mut v);
        assert_eq!(v, [0.0, 0.0, 2.0]);
        let mut m = [0.0; 2];
        mean_planes(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 3, &mut m);
        assert_eq!(m, [2.0, 5.0]);
    }
}
