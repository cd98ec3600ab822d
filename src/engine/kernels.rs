//! Numeric kernels on caller-provided buffers: dense products on faer,
//! convolution and pooling windows, pooling and ReLU. No kernel allocates.
//!
//! Every product runs with `Par::Seq`: parallelism lives one level up, over
//! objects, so each object's arithmetic (and so its bits) does not depend on
//! the thread count. faer's parallel products split reductions and would.

use faer::linalg::matmul::matmul;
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
