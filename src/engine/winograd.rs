//! Winograd minimal filtering F(m x m, 3x3) (Lavin and Gray, "Fast
//! Algorithms for Convolutional Neural Networks", 2016) for the stride-1,
//! padding-1 3x3 convolutions: filters are transformed once at load time,
//! input tiles and output tiles per channel, and the element-wise stage is
//! one GEMM per tile element. F(2x2) needs 16 multiplies for 4 outputs
//! (direct: 36), F(4x4) 36 for 16 (direct: 144).
//!
//! Layouts (all channel-planar, `T` tiles over every image of a batch):
//! filters `[n*n][c_out][c_in]`, transformed inputs `[c_in][n*n][T]`,
//! products `[c_out][n*n][T]`; a channel's tiles run image by image, row
//! by row. The transforms are fixed sequences of IEEE operations per tile
//! (Rust never fuses `a * b + c`), vectorised across tiles, so a value's
//! bits do not depend on its tile's position in a vector, the batch or the
//! instruction set.

use faer::linalg::matmul::matmul;
use faer::traits::pulp::Arch;
use faer::{Accum, MatMut, MatRef, Par};

/// Tiles transformed together, one per vector lane.
const LANES: usize = 16;

/// Which F(m x m, 3x3).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    F2x2,
    F4x4,
}

/// The transform matrices of F(M x M, 3x3) with `N = M + 2`: input
/// `B^T` (N x N), filter `G` (N x 3), output `A^T` (M x N).
struct Scheme<const M: usize, const N: usize> {
    bt: [[f32; N]; N],
    g: [[f64; 3]; N],
    at: [[f32; N]; M],
}

/// Interpolation points 0, 1, -1 and infinity.
const F2: Scheme<2, 4> = Scheme {
    bt: [
        [1.0, 0.0, -1.0, 0.0],
        [0.0, 1.0, 1.0, 0.0],
        [0.0, -1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0, -1.0],
    ],
    g: [
        [1.0, 0.0, 0.0],
        [0.5, 0.5, 0.5],
        [0.5, -0.5, 0.5],
        [0.0, 0.0, 1.0],
    ],
    at: [[1.0, 1.0, 1.0, 0.0], [0.0, 1.0, -1.0, -1.0]],
};

/// Interpolation points 0, 1, -1, 2, -2 and infinity.
const F4: Scheme<4, 6> = Scheme {
    bt: [
        [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
        [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
        [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
        [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
        [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
        [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
    ],
    g: [
        [1.0 / 4.0, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ],
    at: [
        [1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
        [0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
        [0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
        [0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
    ],
};

/// How the output maps of a batch are cut into tiles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TileGrid {
    pub images: usize,
    pub height: usize,
    pub width: usize,
    rows: usize,
    cols: usize,
    tile: usize,
}

impl TileGrid {
    pub fn new(variant: Variant, images: usize, height: usize, width: usize) -> Self {
        let tile = variant.tile();
        TileGrid {
            images,
            height,
            width,
            rows: height.div_ceil(tile),
            cols: width.div_ceil(tile),
            tile,
        }
    }

    /// Tiles over all images (`T`).
    pub fn tiles(&self) -> usize {
        self.images * self.rows * self.cols
    }

    /// Image, and top-left output position, of tile `t`.
    fn origin(&self, t: usize) -> (usize, usize, usize) {
        let per_image = self.rows * self.cols;
        let (image, within) = (t / per_image, t % per_image);
        (
            image,
            within / self.cols * self.tile,
            within % self.cols * self.tile,
        )
    }
}

impl Variant {
    /// Output side `m` of a tile.
    pub fn tile(self) -> usize {
        match self {
            Variant::F2x2 => 2,
            Variant::F4x4 => 4,
        }
    }

    /// Elements `n * n` of a transformed tile.
    pub fn elements(self) -> usize {
        (self.tile() + 2).pow(2)
    }

    /// Transforms PyTorch 3x3 filters `[c_out][c_in][3][3]` into
    /// `[n*n][c_out][c_in]` (in f64, rounded once).
    pub fn filters(self, weight: &[f32], c_out: usize, c_in: usize) -> Vec<f32> {
        match self {
            Variant::F2x2 => transform_filters(&F2, weight, c_out, c_in),
            Variant::F4x4 => transform_filters(&F4, weight, c_out, c_in),
        }
    }

    /// Transforms one input channel, `grid.images` planes of
    /// `height x width` values with the zero padding of 1, into its
    /// `[n*n][T]` tiles.
    pub fn input_channel(self, planes: &[f32], grid: TileGrid, tiles: &mut [f32]) {
        match self {
            Variant::F2x2 => transform_input(&F2, planes, grid, tiles),
            Variant::F4x4 => transform_input(&F4, planes, grid, tiles),
        }
    }

    /// Turns one output channel's `[n*n][T]` products into its planes,
    /// adding `bias`.
    pub fn output_channel(self, products: &[f32], bias: f32, grid: TileGrid, planes: &mut [f32]) {
        match self {
            Variant::F2x2 => transform_output(&F2, products, bias, grid, planes),
            Variant::F4x4 => transform_output(&F4, products, bias, grid, planes),
        }
    }

    /// The element-wise stage for output channels `first..first + count`:
    /// for every tile element `e`, one sequential product
    /// `products[c][e][t] = sum_k filters[e][c][k] * tiles[k][e][t]`.
    pub fn products(
        self,
        filters: &[f32],
        (c_out, c_in): (usize, usize),
        tiles: &[f32],
        first: usize,
        products: &mut [f32],
    ) {
        let elements = self.elements();
        let t = tiles.len() / (elements * c_in);
        if t == 0 || products.is_empty() {
            return;
        }
        let count = products.len() / (elements * t);
        debug_assert_eq!(products.len(), count * elements * t);
        let stride = elements * t;
        for e in 0..elements {
            let w = &filters[(e * c_out + first) * c_in..(e * c_out + first + count) * c_in];
            matmul(
                MatMut::from_column_major_slice_with_stride_mut(
                    &mut products[e * t..],
                    t,
                    count,
                    stride,
                ),
                Accum::Replace,
                MatRef::from_column_major_slice_with_stride(&tiles[e * t..], t, c_in, stride),
                MatRef::from_column_major_slice(w, c_in, count),
                1.0f32,
                Par::Seq,
            );
        }
    }
}

fn transform_filters<const M: usize, const N: usize>(
    s: &Scheme<M, N>,
    weight: &[f32],
    c_out: usize,
    c_in: usize,
) -> Vec<f32> {
    let mut out = vec![0.0f32; N * N * c_out * c_in];
    for (pair, g) in weight.chunks_exact(9).enumerate() {
        // G g G^T
        let mut left = [[0.0f64; 3]; N];
        for (row, gi) in left.iter_mut().zip(&s.g) {
            for (j, v) in row.iter_mut().enumerate() {
                *v = gi[0] * f64::from(g[j])
                    + gi[1] * f64::from(g[3 + j])
                    + gi[2] * f64::from(g[6 + j]);
            }
        }
        for (i, li) in left.iter().enumerate() {
            for (j, gj) in s.g.iter().enumerate() {
                let u = li[0] * gj[0] + li[1] * gj[1] + li[2] * gj[2];
                out[(i * N + j) * c_out * c_in + pair] = u as f32;
            }
        }
    }
    out
}

/// `out[i] = sum_k coefficients[i][k] * x[k]` over lanes of tiles, skipping
/// the zero coefficients (the matrices are constants, so the compiler drops
/// those terms).
#[inline(always)]
fn combine<const R: usize, const N: usize>(
    coefficients: &[[f32; N]; R],
    x: &[[f32; LANES]; N],
) -> [[f32; LANES]; R] {
    let mut out = [[0.0f32; LANES]; R];
    for (row, c) in out.iter_mut().zip(coefficients) {
        for (&ck, xk) in c.iter().zip(x) {
            if ck != 0.0 {
                for (o, &v) in row.iter_mut().zip(xk) {
                    *o += ck * v;
                }
            }
        }
    }
    out
}

/// `coefficients * d * coefficients^T` for a lane group of `N x N` tiles
/// stored `d[row][col][lane]`.
#[inline(always)]
fn sandwich<const R: usize, const N: usize>(
    coefficients: &[[f32; N]; R],
    d: &[[[f32; LANES]; N]; N],
) -> [[[f32; LANES]; R]; R] {
    // Columns first: left[i][col] = sum_k c[i][k] d[k][col].
    let mut left = [[[0.0f32; LANES]; N]; R];
    for col in 0..N {
        let column: [[f32; LANES]; N] = std::array::from_fn(|k| d[k][col]);
        let mixed = combine(coefficients, &column);
        for i in 0..R {
            left[i][col] = mixed[i];
        }
    }
    // Then rows: out[i][j] = sum_k left[i][k] c[j][k].
    std::array::from_fn(|i| combine(coefficients, &left[i]))
}

/// Copies at most one lane group, as vector moves where it is whole
/// (`copy_from_slice` would call `memcpy` for every 64 bytes).
#[inline(always)]
fn copy_lanes(source: &[f32], out: &mut [f32]) {
    match (
        <&[f32; LANES]>::try_from(source),
        <&mut [f32; LANES]>::try_from(&mut *out),
    ) {
        (Ok(source), Ok(out)) => *out = *source,
        _ => {
            for (o, &v) in out.iter_mut().zip(source) {
                *o = v;
            }
        }
    }
}

fn transform_input<const M: usize, const N: usize>(
    s: &Scheme<M, N>,
    planes: &[f32],
    grid: TileGrid,
    tiles: &mut [f32],
) {
    let (h, w) = (grid.height, grid.width);
    let total = grid.tiles();
    debug_assert_eq!(tiles.len(), N * N * total);
    Arch::new().dispatch(
        #[inline(always)]
        || {
            for start in (0..total).step_by(LANES) {
                let lanes = LANES.min(total - start);
                let mut d = [[[0.0f32; LANES]; N]; N];
                for lane in 0..lanes {
                    let (image, top, left) = grid.origin(start + lane);
                    let plane = &planes[image * h * w..(image + 1) * h * w];
                    for (r, row) in d.iter_mut().enumerate() {
                        let y = (top + r).wrapping_sub(1);
                        if y >= h {
                            continue;
                        }
                        for (c, v) in row.iter_mut().enumerate() {
                            let x = (left + c).wrapping_sub(1);
                            if x < w {
                                v[lane] = plane[y * w + x];
                            }
                        }
                    }
                }
                let v = sandwich(&s.bt, &d);
                for (e, values) in v.iter().flatten().enumerate() {
                    let out = &mut tiles[e * total + start..e * total + start + lanes];
                    copy_lanes(&values[..lanes], out);
                }
            }
        },
    );
}

fn transform_output<const M: usize, const N: usize>(
    s: &Scheme<M, N>,
    products: &[f32],
    bias: f32,
    grid: TileGrid,
    planes: &mut [f32],
) {
    let (h, w) = (grid.height, grid.width);
    let total = grid.tiles();
    debug_assert_eq!(products.len(), N * N * total);
    Arch::new().dispatch(
        #[inline(always)]
        || {
            for start in (0..total).step_by(LANES) {
                let lanes = LANES.min(total - start);
                let mut p = [[[0.0f32; LANES]; N]; N];
                for (e, values) in p.iter_mut().flatten().enumerate() {
                    let source = &products[e * total + start..e * total + start + lanes];
                    copy_lanes(source, &mut values[..lanes]);
                }
                let y = sandwich(&s.at, &p);
                for lane in 0..lanes {
                    let (image, top, left) = grid.origin(start + lane);
                    let plane = &mut planes[image * h * w..(image + 1) * h * w];
                    for (r, row) in y.iter().enumerate().take(h.saturating_sub(top)) {
                        for (c, v) in row.iter().enumerate().take(w.saturating_sub(left)) {
                            plane[(top + r) * w + left + c] = v[lane] + bias;
                        }
                    }
                }
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct 3x3 convolution, stride 1, zero padding 1, summed in f64.
    fn direct(x: &[f32], w: &[f32], c_in: usize, c_out: usize, h: usize, wd: usize) -> Vec<f64> {
        let mut y = vec![0.0f64; c_out * h * wd];
        for o in 0..c_out {
            for i in 0..h {
                for j in 0..wd {
                    let mut acc = 0.0f64;
                    for c in 0..c_in {
                        for ki in 0..3 {
                            for kj in 0..3 {
                                let (yi, xj) = ((i + ki).wrapping_sub(1), (j + kj).wrapping_sub(1));
                                if yi < h && xj < wd {
                                    acc += f64::from(w[((o * c_in + c) * 3 + ki) * 3 + kj])
                                        * f64::from(x[(c * h + yi) * wd + xj]);
                                }
                            }
                        }
                    }
                    y[(o * h + i) * wd + j] = acc;
                }
            }
        }
        y
    }

    /// A small deterministic pseudo-random sequence in [-1, 1).
    fn values(n: usize, seed: u32) -> Vec<f32> {
        let mut state = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                (state >> 8) as f32 / (1u32 << 23) as f32 - 1.0
            })
            .collect()
    }

    /// Both variants agree with the direct sum on maps whose sides are and
    /// are not multiples of the tile, and with more tiles than one lane
    /// group.
    #[test]
    fn winograd_matches_direct_convolution() {
        let (c_in, c_out) = (5, 3);
        for variant in [Variant::F2x2, Variant::F4x4] {
            for (h, w) in [(1, 1), (3, 3), (6, 7), (11, 9), (21, 21)] {
                let x = values(c_in * h * w, 7);
                let weight = values(c_out * c_in * 9, 11);
                let filters = variant.filters(&weight, c_out, c_in);
                let grid = TileGrid::new(variant, 1, h, w);
                let t = grid.tiles();
                let e = variant.elements();
                let mut tiles = vec![f32::NAN; c_in * e * t];
                for (plane, out) in x.chunks_exact(h * w).zip(tiles.chunks_exact_mut(e * t)) {
                    variant.input_channel(plane, grid, out);
                }
                let mut products = vec![f32::NAN; c_out * e * t];
                variant.products(&filters, (c_out, c_in), &tiles, 0, &mut products);
                let mut y = vec![f32::NAN; c_out * h * w];
                for (o, (p, plane)) in products
                    .chunks_exact(e * t)
                    .zip(y.chunks_exact_mut(h * w))
                    .enumerate()
                {
                    variant.output_channel(p, o as f32, grid, plane);
                }
                let expected = direct(&x, &weight, c_in, c_out, h, w);
                for (k, (&got, &want)) in y.iter().zip(&expected).enumerate() {
                    let want = want + (k / (h * w)) as f64;
                    assert!(
                        (f64::from(got) - want).abs() < 1e-5 * (1.0 + want.abs()),
                        "{variant:?} {h}x{w} at {k}: {got} vs {want}"
                    );
                }
            }
        }
    }

    /// A tile's transforms do not depend on where it sits in a batch or in
    /// a lane group: two images transformed together give each image's own
    /// tiles bit for bit, and back again its own planes. (The products'
    /// bits are faer's and depend on their shapes, which is why the
    /// network fixes its chunks.)
    #[test]
    fn transforms_of_a_batch_are_those_of_each_image() {
        let (h, w) = (11, 13);
        for variant in [Variant::F2x2, Variant::F4x4] {
            let e = variant.elements();
            let images = [values(h * w, 1), values(h * w, 2)];
            let single = TileGrid::new(variant, 1, h, w);
            let batch = TileGrid::new(variant, 2, h, w);
            let (t, bt) = (single.tiles(), batch.tiles());
            assert_eq!(bt, 2 * t);
            let mut together = vec![0.0; e * bt];
            variant.input_channel(&images.concat(), batch, &mut together);
            let mut planes = vec![0.0; 2 * h * w];
            variant.output_channel(&together, 0.25, batch, &mut planes);
            for (b, image) in images.iter().enumerate() {
                let mut alone = vec![0.0; e * t];
                variant.input_channel(image, single, &mut alone);
                for k in 0..e {
                    assert_eq!(
                        together[k * bt + b * t..k * bt + (b + 1) * t],
                        alone[k * t..(k + 1) * t],
                        "{variant:?} image {b} element {k}"
                    );
                }
                let mut plane = vec![0.0; h * w];
                variant.output_channel(&alone, 0.25, single, &mut plane);
                assert_eq!(
                    planes[b * h * w..(b + 1) * h * w],
                    plane[..],
                    "{variant:?} image {b}"
                );
            }
        }
    }
}
