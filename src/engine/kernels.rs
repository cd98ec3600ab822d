//! Numeric kernels on caller-provided buffers: dense products on faer,
//! im2col, pooling and ReLU. No kernel allocates.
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

/// Channel-planar product: `y[c_out][p] = b[c_out] + sum_k w[c_out, k] * x[k][p]`
/// for `positions` positions, where `x` holds `k` planes and `y` is a
/// `positions x c_out` column-major view (column `c` is output plane `c`,
/// possibly a row block of longer planes). This is a 1x1 convolution, and
/// the GEMM of a convolution after im2col.
pub fn planar_product_into(w: &[f32], b: Option<&[f32]>, x: &[f32], mut y: MatMut<'_, f32>) {
    let (positions, c_out) = (y.nrows(), y.ncols());
    if positions == 0 || c_out == 0 {
        return;
    }
    let k = w.len() / c_out;
    debug_assert_eq!(x.len(), k * positions);
    let accum = match b {
        Some(b) => {
            for (c, &bias) in b.iter().enumerate().take(c_out) {
                y.as_mut().col_mut(c).fill(bias);
            }
            Accum::Add
        }
        None => Accum::Replace,
    };
    matmul(
        y,
        accum,
        MatRef::from_column_major_slice(x, positions, k),
        MatRef::from_column_major_slice(w, k, c_out),
        1.0f32,
        Par::Seq,
    );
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

    /// The (channel, kernel row, kernel column) of im2col row `index`.
    pub fn tap(&self, index: usize) -> (usize, usize, usize) {
        let k = self.kernel;
        (index / (k * k), index / k % k, index % k)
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

/// Writes plane `index` (one (channel, kernel row, kernel column) of
/// [`Window::patch_len`]) of the im2col matrix of a batch: `images *
/// out_h * out_w` values, image after image, zero where the window leaves
/// the image. Followed by one [`planar_product_into`], the planes make a
/// convolution of every image at once.
pub fn im2col_plane(
    x: &[f32],
    window: Window,
    planes: Planes,
    (out_h, out_w): (usize, usize),
    index: usize,
    plane: &mut [f32],
) {
    let Window {
        height,
        width,
        stride,
        padding,
        ..
    } = window;
    let (channel, ki, kj) = window.tap(index);
    let positions = out_h * out_w;
    debug_assert_eq!(plane.len(), planes.images * positions);
    for (image, out) in plane.chunks_exact_mut(positions).enumerate() {
        let start = channel * planes.channel_stride + image * planes.image_stride;
        let source = &x[start..start + height * width];
        for oi in 0..out_h {
            let row = out[oi * out_w..(oi + 1) * out_w].iter_mut();
            let yi = (oi * stride + ki).wrapping_sub(padding);
            if yi >= height {
                row.for_each(|v| *v = 0.0);
                continue;
            }
            let source = &source[yi * width..(yi + 1) * width];
            for (oj, v) in row.enumerate() {
                let xj = (oj * stride + kj).wrapping_sub(padding);
                *v = if xj < width { source[xj] } else { 0.0 };
            }
        }
    }
}

/// Max pooling of a CHW image; padded positions never win (as PyTorch pads
/// with negative infinity).
pub fn max_pool(x: &[f32], window: Window, out_h: usize, out_w: usize, y: &mut [f32]) {
    let Window {
        height,
        width,
        kernel,
        stride,
        padding,
        ..
    } = window;
    for (channel, out) in x
        .chunks_exact(height * width)
        .zip(y.chunks_exact_mut(out_h * out_w))
    {
        for oi in 0..out_h {
            for oj in 0..out_w {
                let mut best = f32::NEG_INFINITY;
                for ki in 0..kernel {
                    let yi = (oi * stride + ki).wrapping_sub(padding);
                    if yi >= height {
                        continue;
                    }
                    for kj in 0..kernel {
                        let xj = (oj * stride + kj).wrapping_sub(padding);
                        if xj < width {
                            best = best.max(channel[yi * width + xj]);
                        }
                    }
                }
                out[oi * out_w + oj] = best;
            }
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

    /// [`planar_product_into`] of whole planes `y[c_out][positions]`.
    fn planar_product(w: &[f32], b: Option<&[f32]>, x: &[f32], positions: usize, y: &mut [f32]) {
        let c_out = y.len() / positions;
        planar_product_into(
            w,
            b,
            x,
            MatMut::from_column_major_slice_mut(y, positions, c_out),
        );
    }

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
    fn planar_product_is_a_pointwise_convolution() {
        // Two input channels over three positions, one output channel.
        let x = [1.0, 2.0, 3.0, 10.0, 20.0, 30.0];
        let w = [2.0, -0.5];
        let mut y = [0.0; 3];
        planar_product(&w, Some(&[1.0]), &x, 3, &mut y);
        assert_eq!(y, [-2.0, -5.0, -8.0]);
    }

    #[test]
    fn convolution_by_im2col_matches_direct_sum() {
        // 1 channel 3x3 image, 2x2 kernel of ones, stride 1, padding 1:
        // each output is the sum of the in-bounds pixels under the window.
        let x: Vec<f32> = (1..=9).map(|v| v as f32).collect();
        let window = Window {
            channels: 1,
            height: 3,
            width: 3,
            kernel: 2,
            stride: 1,
            padding: 1,
        };
        let (oh, ow) = window.output().unwrap();
        assert_eq!((oh, ow), (4, 4));
        let mut col = vec![f32::NAN; window.patch_len() * oh * ow];
        for (index, plane) in col.chunks_exact_mut(oh * ow).enumerate() {
            im2col_plane(
                &x,
                window,
                Planes::channel_major(1, 9),
                (oh, ow),
                index,
                plane,
            );
        }
        let mut y = vec![0.0; oh * ow];
        planar_product(&[1.0; 4], None, &col, oh * ow, &mut y);
        #[rustfmt::skip]
        let expected = [
            1.0, 3.0, 5.0, 3.0,
            5.0, 12.0, 16.0, 9.0,
            11.0, 24.0, 28.0, 15.0,
            7.0, 15.0, 17.0, 9.0,
        ];
        assert_eq!(y, expected);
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
        max_pool(&x, window, oh, ow, &mut y);
        assert_eq!(y, [-1.0, -2.0, -4.0, -5.0]);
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
