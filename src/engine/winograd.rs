//! Winograd minimal filtering F(m x m, 3x3) (Lavin and Gray, "Fast
//! Algorithms for Convolutional Neural Networks", 2016) for the stride-1,
//! padding-1 3x3 convolutions: filters are transformed once at load time,
//! input tiles and output tiles per channel, and the element-wise stage is
//! one GEMM per tile element. F(2x2) needs 16 multiplies for 4 outputs
//! (direct: 36), F(3x3) 25 for 9 (direct: 81), F(4x4) 36 for 16 (direct:
//! 144); which one needs the fewest for a map depends on how its side
//! divides into tiles ([`Variant::fewest_multiplies`]).
//!
//! Layouts (all channel-planar, `T` tiles over every image of a batch):
//! filters `[n*n][c_out][c_in]`, zero-padded input planes per channel,
//! transformed inputs `[c_in][n*n][T]`, products `[n*n][c_out][T]` (one
//! whole-layer product per element, so the elements split over threads
//! without changing a product's shape); a channel's tiles run image by
//! image, row by row. The transforms are fixed sequences of IEEE
//! operations per tile (Rust never fuses `a * b + c`), vectorised across
//! tiles, so a value's bits do not depend on its tile's position in a
//! vector, the batch or the instruction set.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::activation::vectorized;

/// Tiles transformed together, one per vector lane: one AVX2 register per
/// row of a tile (sixteen spilled more and measured 1.2-1.8x slower).
const LANES: usize = 8;

/// Which F(m x m, 3x3).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    F2x2,
    F3x3,
    F4x4,
}

/// One vector of lanes: the same value of `LANES` tiles. Every operation
/// below is a loop over the lanes, which the compiler turns into one
/// vector instruction.
type Lanes = [f32; LANES];

#[inline(always)]
fn add(a: Lanes, b: Lanes) -> Lanes {
    let mut out = a;
    for (o, b) in out.iter_mut().zip(b) {
        *o += b;
    }
    out
}

#[inline(always)]
fn sub(a: Lanes, b: Lanes) -> Lanes {
    let mut out = a;
    for (o, b) in out.iter_mut().zip(b) {
        *o -= b;
    }
    out
}

#[inline(always)]
fn scale(k: f32, a: Lanes) -> Lanes {
    let mut out = a;
    for o in out.iter_mut() {
        *o *= k;
    }
    out
}

/// F(M x M, 3x3) with `N = M + 2`: the filter matrix `G` (N x 3, applied
/// once at load time in f64) and the input and output transforms `B^T x`
/// and `A^T x` of one column of `N` values, as straight-line code factored
/// the usual way (shared sums and differences). Applying the matrices
/// coefficient by coefficient relied on the compiler unrolling the loops
/// to drop the zero terms; the straight-line forms need no unrolling, take
/// fewer operations and round less (the largest appearance2d error on the
/// fixtures fell from 1.6e-4 to 5.8e-5).
trait Scheme<const M: usize, const N: usize> {
    const G: [[f64; 3]; N];
    fn input(x: [Lanes; N]) -> [Lanes; N];
    fn output(x: [Lanes; N]) -> [Lanes; M];
}

/// Interpolation points 0, 1, -1 and infinity.
struct F2;

impl Scheme<2, 4> for F2 {
    const G: [[f64; 3]; 4] = [
        [1.0, 0.0, 0.0],
        [0.5, 0.5, 0.5],
        [0.5, -0.5, 0.5],
        [0.0, 0.0, 1.0],
    ];

    /// `B^T` rows `[1, 0, -1, 0]`, `[0, 1, 1, 0]`, `[0, -1, 1, 0]`,
    /// `[0, 1, 0, -1]`.
    #[inline(always)]
    fn input([d0, d1, d2, d3]: [Lanes; 4]) -> [Lanes; 4] {
        [sub(d0, d2), add(d1, d2), sub(d2, d1), sub(d1, d3)]
    }

    /// `A^T` rows `[1, 1, 1, 0]`, `[0, 1, -1, -1]`.
    #[inline(always)]
    fn output([m0, m1, m2, m3]: [Lanes; 4]) -> [Lanes; 2] {
        [add(add(m0, m1), m2), sub(sub(m1, m2), m3)]
    }
}

/// Interpolation points 0, 1, -1, 2 and infinity.
struct F3;

impl Scheme<3, 5> for F3 {
    const G: [[f64; 3]; 5] = [
        [1.0 / 2.0, 0.0, 0.0],
        [-1.0 / 2.0, -1.0 / 2.0, -1.0 / 2.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 6.0, 1.0 / 3.0, 2.0 / 3.0],
        [0.0, 0.0, 1.0],
    ];

    /// `B^T` rows `[2, -1, -2, 1, 0]`, `[0, -2, -1, 1, 0]`,
    /// `[0, 2, -3, 1, 0]`, `[0, -1, 0, 1, 0]`, `[0, 2, -1, -2, 1]`.
    #[inline(always)]
    fn input([d0, d1, d2, d3, d4]: [Lanes; 5]) -> [Lanes; 5] {
        let (d3_minus_d1, d3_minus_d2) = (sub(d3, d1), sub(d3, d2));
        [
            add(scale(2.0, sub(d0, d2)), d3_minus_d1),
            sub(d3_minus_d2, scale(2.0, d1)),
            add(d3_minus_d2, scale(2.0, sub(d1, d2))),
            d3_minus_d1,
            sub(sub(d4, d2), scale(2.0, d3_minus_d1)),
        ]
    }

    /// `A^T` rows `[1, 1, 1, 1, 0]`, `[0, 1, -1, 2, 0]`, `[0, 1, 1, 4, 1]`.
    #[inline(always)]
    fn output([m0, m1, m2, m3, m4]: [Lanes; 5]) -> [Lanes; 3] {
        let (sum12, diff12) = (add(m1, m2), sub(m1, m2));
        [
            add(add(m0, sum12), m3),
            add(diff12, scale(2.0, m3)),
            add(add(sum12, scale(4.0, m3)), m4),
        ]
    }
}

/// Interpolation points 0, 1, -1, 2, -2 and infinity.
struct F4;

impl Scheme<4, 6> for F4 {
    const G: [[f64; 3]; 6] = [
        [1.0 / 4.0, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ];

    /// `B^T` rows `[4, 0, -5, 0, 1, 0]`, `[0, -4, -4, 1, 1, 0]`,
    /// `[0, 4, -4, -1, 1, 0]`, `[0, -2, -1, 2, 1, 0]`,
    /// `[0, 2, -1, -2, 1, 0]`, `[0, 4, 0, -5, 0, 1]`.
    #[inline(always)]
    fn input([d0, d1, d2, d3, d4, d5]: [Lanes; 6]) -> [Lanes; 6] {
        let (d4_minus_d2, d3_minus_d1) = (sub(d4, d2), sub(d3, d1));
        [
            add(sub(scale(4.0, d0), scale(5.0, d2)), d4),
            sub(add(d3, d4), scale(4.0, add(d1, d2))),
            add(sub(d4, d3), scale(4.0, sub(d1, d2))),
            add(d4_minus_d2, scale(2.0, d3_minus_d1)),
            sub(d4_minus_d2, scale(2.0, d3_minus_d1)),
            add(sub(scale(4.0, d1), scale(5.0, d3)), d5),
        ]
    }

    /// `A^T` rows `[1, 1, 1, 1, 1, 0]`, `[0, 1, -1, 2, -2, 0]`,
    /// `[0, 1, 1, 4, 4, 0]`, `[0, 1, -1, 8, -8, 1]`.
    #[inline(always)]
    fn output([m0, m1, m2, m3, m4, m5]: [Lanes; 6]) -> [Lanes; 4] {
        let (sum12, diff12) = (add(m1, m2), sub(m1, m2));
        let (sum34, diff34) = (add(m3, m4), sub(m3, m4));
        [
            add(add(m0, sum12), sum34),
            add(diff12, scale(2.0, diff34)),
            add(sum12, scale(4.0, sum34)),
            add(add(diff12, scale(8.0, diff34)), m5),
        ]
    }
}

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

    /// Height and width of one image's zero-padded plane, in which every
    /// tile's `n x n` input window lies whole.
    fn padded_side(&self) -> (usize, usize) {
        (self.rows * self.tile + 2, self.cols * self.tile + 2)
    }

    /// Floats of one channel's padded planes (all images).
    pub fn padded_len(&self) -> usize {
        let (ph, pw) = self.padded_side();
        self.images * ph * pw
    }

    /// Copies one channel's planes (`images` of `height x width`) into
    /// zero-padded planes (one row and column of zeros above and left of
    /// the image, as many as the tiles need below and right), so that the
    /// input transform reads every window without a bounds test.
    pub fn pad(&self, planes: &[f32], padded: &mut [f32]) {
        let (h, w) = (self.height, self.width);
        let (ph, pw) = self.padded_side();
        debug_assert_eq!(padded.len(), self.padded_len());
        for (image, out) in planes
            .chunks_exact(h * w)
            .zip(padded.chunks_exact_mut(ph * pw))
        {
            for (r, row) in out.chunks_exact_mut(pw).enumerate() {
                match r.checked_sub(1).filter(|&y| y < h) {
                    Some(y) => {
                        row[0] = 0.0;
                        row[1..=w].copy_from_slice(&image[y * w..(y + 1) * w]);
                        row[w + 1..].fill(0.0);
                    }
                    None => row.fill(0.0),
                }
            }
        }
    }

    /// The tile after `cell` (image by image, row by row), the first being
    /// `Cell::default()`. A counter rather than an iterator chain: the
    /// chain's `next` was not inlined into the vectorised transforms and
    /// ran out of line, as baseline code, once per tile.
    #[inline(always)]
    fn next_cell(self, mut cell: Cell) -> Cell {
        cell.left += self.tile;
        if cell.left >= self.cols * self.tile {
            cell.left = 0;
            cell.top += self.tile;
            if cell.top >= self.rows * self.tile {
                cell.top = 0;
                cell.image += 1;
            }
        }
        cell
    }
}

/// One tile's image and top-left output position.
#[derive(Clone, Copy, Default)]
struct Cell {
    image: usize,
    top: usize,
    left: usize,
}

impl Variant {
    /// Output side `m` of a tile.
    pub fn tile(self) -> usize {
        match self {
            Variant::F2x2 => 2,
            Variant::F3x3 => 3,
            Variant::F4x4 => 4,
        }
    }

    /// The variant with the fewest multiplies per `height x width` map
    /// (tiles times elements; on a tie the smaller tile, whose
    /// transforms round less). It depends on how the sides divide into
    /// tiles: on ResNet-34's maps at 84x84, F(3x3) on 21, 6 and 3 (where
    /// F(4x4)'s tiles would reach past the map, to 24, 8 and 4) and
    /// F(4x4) on 11; F(2x2) only on maps of one or two pixels.
    pub fn fewest_multiplies(height: usize, width: usize) -> Self {
        [Variant::F2x2, Variant::F3x3, Variant::F4x4]
            .into_iter()
            .min_by_key(|&v| TileGrid::new(v, 1, height, width).tiles() * v.elements())
            .unwrap_or(Variant::F4x4)
    }

    /// Elements `n * n` of a transformed tile.
    pub fn elements(self) -> usize {
        (self.tile() + 2).pow(2)
    }

    /// Transforms PyTorch 3x3 filters `[c_out][c_in][3][3]` into
    /// `[n*n][c_out][c_in]` (in f64, rounded once).
    pub fn filters(self, weight: &[f32], c_out: usize, c_in: usize) -> Vec<f32> {
        match self {
            Variant::F2x2 => transform_filters::<2, 4, F2>(weight, c_out, c_in),
            Variant::F3x3 => transform_filters::<3, 5, F3>(weight, c_out, c_in),
            Variant::F4x4 => transform_filters::<4, 6, F4>(weight, c_out, c_in),
        }
    }

    /// Transforms one input channel, `grid.images` planes zero-padded by
    /// [`TileGrid::pad`], into its `[n*n][T]` tiles.
    pub fn input_channel(self, padded: &[f32], grid: TileGrid, tiles: &mut [f32]) {
        match self {
            Variant::F2x2 => transform_input::<2, 4, F2>(padded, grid, tiles),
            Variant::F3x3 => transform_input::<3, 5, F3>(padded, grid, tiles),
            Variant::F4x4 => transform_input::<4, 6, F4>(padded, grid, tiles),
        }
    }

    /// Turns output channel `channel`'s products (its `[T]` row of every
    /// element's `[c_out][T]` block) into its planes, adding `bias`.
    pub fn output_channel(
        self,
        products: &[f32],
        (channel, c_out): (usize, usize),
        bias: f32,
        grid: TileGrid,
        planes: &mut [f32],
    ) {
        let own = Products {
            values: products,
            channel,
            c_out,
            tiles: grid.tiles(),
        };
        match self {
            Variant::F2x2 => transform_output::<2, 4, F2>(own, bias, grid, planes),
            Variant::F3x3 => transform_output::<3, 5, F3>(own, bias, grid, planes),
            Variant::F4x4 => transform_output::<4, 6, F4>(own, bias, grid, planes),
        }
    }

    /// The element-wise stage for tile element `element`: one sequential
    /// product `products[c][t] = sum_k filters[element][c][k] *
    /// tiles[k][element][t]` into that element's `[c_out][T]` block. Its
    /// shape is the whole layer's, so its bits never depend on how the
    /// elements are spread over threads.
    pub fn element_products(
        self,
        filters: &[f32],
        (c_out, c_in): (usize, usize),
        tiles: &[f32],
        element: usize,
        products: &mut [f32],
    ) {
        let elements = self.elements();
        let t = tiles.len() / (elements * c_in);
        if t == 0 || products.is_empty() {
            return;
        }
        debug_assert_eq!(products.len(), c_out * t);
        let w = &filters[element * c_out * c_in..(element + 1) * c_out * c_in];
        matmul(
            MatMut::from_column_major_slice_mut(products, t, c_out),
            Accum::Replace,
            MatRef::from_column_major_slice_with_stride(
                &tiles[element * t..],
                t,
                c_in,
                elements * t,
            ),
            MatRef::from_column_major_slice(w, c_in, c_out),
            1.0f32,
            Par::Seq,
        );
    }
}

/// One output channel's view of the products `[n*n][c_out][T]`.
#[derive(Clone, Copy)]
struct Products<'a> {
    values: &'a [f32],
    channel: usize,
    c_out: usize,
    tiles: usize,
}

impl Products<'_> {
    /// Element `element` of tiles `start..start + lanes`.
    fn lanes(&self, element: usize, start: usize, lanes: usize) -> &[f32] {
        let row = (element * self.c_out + self.channel) * self.tiles;
        &self.values[row + start..row + start + lanes]
    }
}

fn transform_filters<const M: usize, const N: usize, S: Scheme<M, N>>(
    weight: &[f32],
    c_out: usize,
    c_in: usize,
) -> Vec<f32> {
    let mut out = vec![0.0f32; N * N * c_out * c_in];
    for (pair, g) in weight.chunks_exact(9).enumerate() {
        // G g G^T
        let mut left = [[0.0f64; 3]; N];
        for (row, gi) in left.iter_mut().zip(&S::G) {
            for (j, v) in row.iter_mut().enumerate() {
                *v = gi[0] * f64::from(g[j])
                    + gi[1] * f64::from(g[3 + j])
                    + gi[2] * f64::from(g[6 + j]);
            }
        }
        for (i, li) in left.iter().enumerate() {
            for (j, gj) in S::G.iter().enumerate() {
                let u = li[0] * gj[0] + li[1] * gj[1] + li[2] * gj[2];
                out[(i * N + j) * c_out * c_in + pair] = u as f32;
            }
        }
    }
    out
}

/// `T x T^T` for a lane group of `N x N` tiles stored `x[row][col][lane]`,
/// with `T` a 1-D transform of `N` values into `R`: columns first, then
/// rows. Only `#[inline(always)]` code runs in here: a function left out
/// of line is compiled without the caller's target features, as baseline
/// SSE2. So `transform` is an inlined closure (a function item's `Fn` shim
/// was not inlined), and the loops are plain (`std::array::from_fn` was
/// not inlined either).
#[inline(always)]
fn sandwich<const R: usize, const N: usize>(
    transform: impl Fn([Lanes; N]) -> [Lanes; R],
    x: &[[Lanes; N]; N],
    left: &mut [[Lanes; N]; R],
    out: &mut [[Lanes; R]; R],
) {
    for col in 0..N {
        let mut column = [[0.0f32; LANES]; N];
        for (value, row) in column.iter_mut().zip(x) {
            *value = row[col];
        }
        for (row, value) in left.iter_mut().zip(transform(column)) {
            row[col] = value;
        }
    }
    for (row, mixed) in out.iter_mut().zip(left.iter()) {
        *row = transform(*mixed);
    }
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

fn transform_input<const M: usize, const N: usize, S: Scheme<M, N>>(
    padded: &[f32],
    grid: TileGrid,
    tiles: &mut [f32],
) {
    let (ph, pw) = grid.padded_side();
    let total = grid.tiles();
    debug_assert_eq!(tiles.len(), N * N * total);
    debug_assert_eq!(padded.len(), grid.padded_len());
    vectorized(
        #[inline(always)]
        || {
            // Buffers live across lane groups: zeroing them per group
            // called memset for every eight tiles. A short last group
            // leaves its unused lanes holding the previous group's
            // values, which are transformed and never written.
            let mut d = [[[0.0f32; LANES]; N]; N];
            let mut left = [[[0.0f32; LANES]; N]; N];
            let mut v = [[[0.0f32; LANES]; N]; N];
            let mut cell = Cell::default();
            for start in (0..total).step_by(LANES) {
                let lanes = LANES.min(total - start);
                for lane in 0..lanes {
                    let origin = cell.image * ph * pw + cell.top * pw + cell.left;
                    let window = &padded[origin..origin + (N - 1) * pw + N];
                    for (r, row) in d.iter_mut().enumerate() {
                        for (value, &x) in row.iter_mut().zip(&window[r * pw..r * pw + N]) {
                            value[lane] = x;
                        }
                    }
                    cell = grid.next_cell(cell);
                }
                sandwich(
                    #[inline(always)]
                    |x| S::input(x),
                    &d,
                    &mut left,
                    &mut v,
                );
                for (e, values) in v.iter().flatten().enumerate() {
                    let out = &mut tiles[e * total + start..e * total + start + lanes];
                    copy_lanes(&values[..lanes], out);
                }
            }
        },
    );
}

fn transform_output<const M: usize, const N: usize, S: Scheme<M, N>>(
    products: Products,
    bias: f32,
    grid: TileGrid,
    planes: &mut [f32],
) {
    let total = grid.tiles();
    let (h, w) = (grid.height, grid.width);
    debug_assert_eq!(products.tiles, total);
    vectorized(
        #[inline(always)]
        || {
            // As in `transform_input`, buffers live across lane groups.
            let mut p = [[[0.0f32; LANES]; N]; N];
            let mut left = [[[0.0f32; LANES]; N]; M];
            let mut y = [[[0.0f32; LANES]; M]; M];
            let mut cell = Cell::default();
            for start in (0..total).step_by(LANES) {
                let lanes = LANES.min(total - start);
                for (e, values) in p.iter_mut().flatten().enumerate() {
                    copy_lanes(products.lanes(e, start, lanes), &mut values[..lanes]);
                }
                sandwich(
                    #[inline(always)]
                    |x| S::output(x),
                    &p,
                    &mut left,
                    &mut y,
                );
                for lane in 0..lanes {
                    let origin = cell.image * h * w + cell.top * w + cell.left;
                    let (rows, cols) = (M.min(h - cell.top), M.min(w - cell.left));
                    for (r, row) in y.iter().enumerate().take(rows) {
                        let out = &mut planes[origin + r * w..origin + r * w + cols];
                        for (o, v) in out.iter_mut().zip(row) {
                            *o = v[lane] + bias;
                        }
                    }
                    cell = grid.next_cell(cell);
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
        for variant in [Variant::F2x2, Variant::F3x3, Variant::F4x4] {
            for (h, w) in [(1, 1), (3, 3), (6, 7), (11, 9), (21, 21)] {
                let x = values(c_in * h * w, 7);
                let weight = values(c_out * c_in * 9, 11);
                let filters = variant.filters(&weight, c_out, c_in);
                let grid = TileGrid::new(variant, 1, h, w);
                let t = grid.tiles();
                let e = variant.elements();
                let mut tiles = vec![f32::NAN; c_in * e * t];
                let mut padded = vec![f32::NAN; grid.padded_len()];
                for (plane, out) in x.chunks_exact(h * w).zip(tiles.chunks_exact_mut(e * t)) {
                    grid.pad(plane, &mut padded);
                    variant.input_channel(&padded, grid, out);
                }
                let mut products = vec![f32::NAN; c_out * e * t];
                for (element, block) in products.chunks_exact_mut(c_out * t).enumerate() {
                    variant.element_products(&filters, (c_out, c_in), &tiles, element, block);
                }
                let mut y = vec![f32::NAN; c_out * h * w];
                for (o, plane) in y.chunks_exact_mut(h * w).enumerate() {
                    variant.output_channel(&products, (o, c_out), o as f32, grid, plane);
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

    /// Multiplies per map counted by hand (tiles x elements): F(2x2) 16 a
    /// tile, F(3x3) 25, F(4x4) 36.
    #[test]
    fn variant_with_fewest_multiplies() {
        for (side, expected) in [
            (1, Variant::F2x2),  // 16 / 25 / 36
            (2, Variant::F2x2),  // 16 / 25 / 36
            (3, Variant::F3x3),  // 64 / 25 / 36
            (4, Variant::F4x4),  // 64 / 100 / 36
            (6, Variant::F3x3),  // 144 / 100 / 144
            (8, Variant::F4x4),  // 256 / 225 / 144
            (11, Variant::F4x4), // 576 / 400 / 324
            (21, Variant::F3x3), // 1936 / 1225 / 1296
        ] {
            assert_eq!(Variant::fewest_multiplies(side, side), expected, "{side}");
        }
        // 3 x 8: F(3x3) 3 x 25 = 75, F(4x4) 2 x 36 = 72, F(2x2) 8 x 16.
        assert_eq!(Variant::fewest_multiplies(3, 8), Variant::F4x4);
    }

    /// A tile's transforms do not depend on where it sits in a batch or in
    /// a lane group: two images transformed together give each image's own
    /// tiles bit for bit, and back again its own planes. (The products'
    /// bits are faer's and depend on their shapes, which is why the
    /// network fixes its chunks.)
    #[test]
    fn transforms_of_a_batch_are_those_of_each_image() {
        let (h, w) = (11, 13);
        for variant in [Variant::F2x2, Variant::F3x3, Variant::F4x4] {
            let e = variant.elements();
            let images = [values(h * w, 1), values(h * w, 2)];
            let single = TileGrid::new(variant, 1, h, w);
            let batch = TileGrid::new(variant, 2, h, w);
            let (t, bt) = (single.tiles(), batch.tiles());
            assert_eq!(bt, 2 * t);
            let transform = |planes: &[f32], grid: TileGrid| {
                let mut padded = vec![f32::NAN; grid.padded_len()];
                grid.pad(planes, &mut padded);
                let mut tiles = vec![f32::NAN; e * grid.tiles()];
                variant.input_channel(&padded, grid, &mut tiles);
                tiles
            };
            let together = transform(&images.concat(), batch);
            let mut planes = vec![0.0; 2 * h * w];
            variant.output_channel(&together, (0, 1), 0.25, batch, &mut planes);
            for (b, image) in images.iter().enumerate() {
                let alone = transform(image, single);
                for k in 0..e {
                    assert_eq!(
                        together[k * bt + b * t..k * bt + (b + 1) * t],
                        alone[k * t..(k + 1) * t],
                        "{variant:?} image {b} element {k}"
                    );
                }
                let mut plane = vec![0.0; h * w];
                variant.output_channel(&alone, (0, 1), 0.25, single, &mut plane);
                assert_eq!(
                    planes[b * h * w..(b + 1) * h * w],
                    plane[..],
                    "{variant:?} image {b}"
                );
            }
        }
    }
}
