//! Gathering a convolution's im2col matrix straight into the groups of
//! positions that `engine::packed`'s products read (`[positions /
//! ROW][k][ROW]`): each channel's planes copied once with their zero
//! padding, split by column phase modulo the stride, then every group's
//! taps read from that copy without a bounds test and without
//! intermediate planes.

use super::kernels::{Planes, Window};
use super::packed::ROW;

/// Where [`im2col_group`] finds the values of one image's plane: rows of
/// `row_len` floats, one after another, each row's columns in `phases`
/// runs (column `c` at `(c % phases) * (row_len / phases) + c / phases`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PaddedLayout {
    phases: usize,
    row_len: usize,
    plane_len: usize,
}

impl PaddedLayout {
    /// Unpadded planes read where they are, columns in order: for windows
    /// without padding (every tap lies inside the plane).
    pub fn plain(window: Window) -> Self {
        PaddedLayout {
            phases: 1,
            row_len: window.width,
            plane_len: window.height * window.width,
        }
    }

    /// [`pad_channel`]'s copy: `h + 2p` padded rows, each split by column
    /// phase modulo the stride, so that a tap's values for positions side
    /// by side in an output row lie side by side at any stride (stride 1
    /// leaves plain padded rows).
    pub fn split(window: Window) -> Self {
        let (p, stride) = (window.padding, window.stride);
        let row_len = (window.width + 2 * p).div_ceil(stride) * stride;
        PaddedLayout {
            phases: stride,
            row_len,
            plane_len: (window.height + 2 * p) * row_len,
        }
    }

    /// Floats of one image's plane.
    pub fn plane_len(&self) -> usize {
        self.plane_len
    }
}

/// Channel `channel`'s planes of a batch copied with `window.padding`
/// zeros on every side, laid out as [`PaddedLayout::split`] (`out` is its
/// `[images][plane]`): with the channels one after another, every tap of
/// every window lies inside them, and [`im2col_group`] reads them without
/// a bounds test of its own.
pub fn pad_channel(x: &[f32], window: Window, planes: Planes, channel: usize, out: &mut [f32]) {
    let (h, w, p, stride) = (window.height, window.width, window.padding, window.stride);
    let layout = PaddedLayout::split(window);
    let row_len = layout.row_len;
    let phase_len = row_len / stride;
    for (image, out) in out.chunks_exact_mut(layout.plane_len).enumerate() {
        let source = &x[channel * planes.channel_stride + image * planes.image_stride..][..h * w];
        out.fill(0.0);
        for (row, source) in out[p * row_len..(h + p) * row_len]
            .chunks_exact_mut(row_len)
            .zip(source.chunks_exact(w))
        {
            if stride == 1 {
                row[p..p + w].copy_from_slice(source);
                continue;
            }
            // Padded column c = j + p of source column j: phase c % stride.
            for phase in 0..stride {
                let first = (phase + stride - p % stride) % stride;
                let at = phase * phase_len + (first + p) / stride;
                let values = source.iter().skip(first).step_by(stride);
                for (value, &v) in row[at..].iter_mut().zip(values) {
                    *value = v;
                }
            }
        }
    }
}

/// Group `group` of the im2col matrix of a batch of `images` (positions
/// image after image, row by row) read from its channels' planes in
/// `layout` (one channel's images after another's), packed: `out` is its
/// `[window.patch_len()][ROW]`, zero past the last position, with no
/// intermediate planes.
pub fn im2col_group(
    padded: &[f32],
    (window, layout): (Window, PaddedLayout),
    images: usize,
    (out_h, out_w): (usize, usize),
    group: usize,
    out: &mut [f32],
) {
    let PaddedLayout {
        phases,
        row_len,
        plane_len,
    } = layout;
    let stride = window.stride;
    let phase_len = row_len / phases;
    let per_image = out_h * out_w;
    let count = (images * per_image).saturating_sub(group * ROW).min(ROW);
    // Where each position's window starts in its channel's planes: output
    // column j's at column j * stride, in the first phase (phases divide
    // the stride).
    let mut corner = [0usize; ROW];
    for (r, corner) in corner.iter_mut().enumerate().take(count) {
        let (image, at) = ((group * ROW + r) / per_image, (group * ROW + r) % per_image);
        *corner = image * plane_len + at / out_w * stride * row_len + at % out_w * stride / phases;
    }
    // Corners only grow, by at least one, so when the last lies five after
    // the first, a tap's six values lie side by side (all in one output
    // row, or rows that adjoin).
    let side_by_side = count == ROW && corner[ROW - 1] == corner[0] + ROW - 1;
    let channel_len = images * plane_len;
    let mut rows = out.chunks_exact_mut(ROW);
    for channel in 0..window.channels {
        for ki in 0..window.kernel {
            // Column kj of the window: phase kj % phases, kj / phases into
            // it (counted up rather than divided for every tap).
            let (mut phase, mut column) = (0, 0);
            for _ in 0..window.kernel {
                let Some(row) = rows.next() else { return };
                let tap = channel * channel_len + ki * row_len + phase * phase_len + column;
                phase += 1;
                if phase == phases {
                    (phase, column) = (0, column + 1);
                }
                if side_by_side {
                    let row: &mut [f32; ROW] = row.try_into().expect("ROW values");
                    *row = padded[tap + corner[0]..][..ROW]
                        .try_into()
                        .expect("ROW values");
                } else {
                    for (r, value) in row.iter_mut().enumerate() {
                        *value = if r < count {
                            padded[tap + corner[r]]
                        } else {
                            0.0
                        };
                    }
                }
            }
        }
    }
}
