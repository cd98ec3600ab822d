//! The product of an im2col convolution with its filters laid out once at
//! load time, `[c_out / BLOCK][k][BLOCK]`, and the im2col matrix written
//! in groups of positions, `[positions / ROW][k][ROW]`
//! (`engine::im2col`, [`pack_group`]): a register tile of
//! [`BLOCK`] output channels x [`ROW`] positions reads both operands as
//! two sequential streams, with no per-call packing (faer packs its
//! operands on every call, which for a lone crop's weight-heavy layers
//! costs a copy of the filters per product).
//!
//! A lone crop's last layers have 9 to 36 positions: each filter value
//! serves only that many multiply-adds, so those products wait on memory.
//! Tiles prefetch their filters ahead of the hardware, and a product over
//! at most two groups runs in passes over `k` that read each chunk of
//! filters from memory once for all its groups.
//!
//! Each output is its bias followed by one fused multiply-add per `k`, in
//! order, written with `mul_add` (fused on every instruction set), so its
//! bits depend neither on the thread count nor on the batch nor on the
//! position of its tile. A convolution's group whose positions all lie in
//! the first or last output rows leaves out the kernel rows that read only
//! padding ([`Patches`]): each of those steps would add `w * 0` (weights
//! are finite, checked at load), which changes no sum but the sign of an
//! exact zero.

use faer::traits::pulp::{Arch, Simd, WithSimd};
use faer::MatMut;
use std::ops::Range;

use super::kernels::Window;

/// Output channels per filter block: two vectors of eight lanes.
pub const BLOCK: usize = 16;

/// Positions per register tile: with two vectors per position, 12
/// accumulators, leaving AVX2's 16 registers room for the two filter
/// vectors and the broadcast input.
pub const ROW: usize = 6;

/// A `[c_out][k]` weight (and bias) in blocks of [`BLOCK`] output channels.
pub struct PackedFilters {
    values: Vec<f32>,
    bias: Vec<f32>,
    outputs: usize,
    k: usize,
}

impl PackedFilters {
    /// The last block is zero-padded to [`BLOCK`] channels.
    pub fn new(weight: &[f32], bias: Option<&[f32]>, outputs: usize) -> Self {
        let k = weight.len().checked_div(outputs).unwrap_or(0);
        let blocks = outputs.div_ceil(BLOCK);
        let mut values = vec![0.0f32; blocks * k * BLOCK];
        for (o, row) in weight.chunks_exact(k.max(1)).enumerate().take(outputs) {
            let block = &mut values[o / BLOCK * k * BLOCK..];
            for (i, &w) in row.iter().enumerate() {
                block[i * BLOCK + o % BLOCK] = w;
            }
        }
        let mut padded_bias = vec![0.0f32; blocks * BLOCK];
        if let Some(bias) = bias {
            padded_bias[..outputs].copy_from_slice(bias);
        }
        PackedFilters {
            values,
            bias: padded_bias,
            outputs,
            k,
        }
    }

    pub fn outputs(&self) -> usize {
        self.outputs
    }

    /// Values each output sums over (`k`).
    pub fn inputs(&self) -> usize {
        self.k
    }

    /// The blocks of [`BLOCK`] output channels: each one's filters
    /// `[k][BLOCK]` and bias, the last zero-padded.
    pub(crate) fn blocks(&self) -> impl Iterator<Item = (&[f32], &[f32; BLOCK])> {
        self.values
            .chunks_exact((self.k * BLOCK).max(1))
            .zip(self.bias.chunks_exact(BLOCK))
            .map(|(panel, bias)| (panel, bias.try_into().expect("whole blocks")))
    }

    /// The bias without its padding, `[outputs]`.
    pub fn bias(&self) -> &[f32] {
        &self.bias[..self.outputs]
    }

    /// `y[c][p] = bias[c] + sum_k w[c][k] x[k][p]` for the output channels
    /// `first_channel..first_channel + y.len() / positions` (a whole number
    /// of blocks, or the tail), `packed` the groups of every position;
    /// `patches` says where a convolution's im2col groups lie, `None` for
    /// any other matrix.
    pub fn product(
        &self,
        first_channel: usize,
        (packed, patches): (&[f32], Option<Patches>),
        positions: usize,
        y: &mut [f32],
    ) {
        if positions == 0 || y.is_empty() {
            return;
        }
        let channels = y.len() / positions;
        let y = MatMut::from_column_major_slice_mut(y, positions, channels);
        self.product_into(first_channel, (packed, patches), y);
    }

    /// [`PackedFilters::product`] into the columns of `y` (positions x
    /// channels from `first_channel`, each column contiguous), e.g. a block
    /// of rows of a whole batch's output.
    pub fn product_into(
        &self,
        first_channel: usize,
        (packed, patches): (&[f32], Option<Patches>),
        y: MatMut<'_, f32>,
    ) {
        let (positions, channels) = (y.nrows(), y.ncols());
        if positions == 0 || channels == 0 {
            return;
        }
        debug_assert_eq!(first_channel % BLOCK, 0);
        debug_assert_eq!(packed.len(), positions.div_ceil(ROW) * ROW * self.k);
        debug_assert!(first_channel + channels <= self.outputs);
        let blocks = first_channel / BLOCK..(first_channel + channels).div_ceil(BLOCK);
        Arch::new().dispatch(Product {
            filters: &self.values[blocks.start * self.k * BLOCK..blocks.end * self.k * BLOCK],
            bias: &self.bias[blocks.start * BLOCK..blocks.end * BLOCK],
            packed,
            patches,
            k: self.k,
            y,
        });
    }
}

/// Where the groups of a convolution's im2col matrix lie: the positions
/// of `images` output maps of `out` (rows, columns) of `window`, the
/// matrix's first group being group `first_group` of the batch.
#[derive(Clone, Copy, Debug)]
pub struct Patches {
    pub window: Window,
    pub images: usize,
    pub out: (usize, usize),
    pub first_group: usize,
}

impl Patches {
    /// The kernel rows that group `group` (of this matrix) must sum, as
    /// steps of one channel's patch (`kernel x kernel`, row by row): a
    /// kernel row is left out when it reads padding for every position of
    /// the group, as it does for whole output rows at the top and bottom
    /// of a map (a lone crop's 6x6 layer: two of its six groups, a third
    /// of their steps each).
    fn live_steps(&self, group: usize) -> Range<usize> {
        let Window {
            kernel,
            stride,
            padding,
            height,
            ..
        } = self.window;
        let (out_h, out_w) = self.out;
        let per_image = out_h * out_w;
        let first = (self.first_group + group) * ROW;
        let last = (self.images * per_image).min(first + ROW);
        let (mut low, mut high) = (kernel, 0);
        for position in first..last {
            // Kernel row `r` of this window reads input row `top + r - padding`.
            let top = position % per_image / out_w * stride;
            low = low.min(padding.saturating_sub(top));
            high = high.max((height + padding).saturating_sub(top).min(kernel));
        }
        if low >= high {
            return 0..kernel * kernel;
        }
        low * kernel..high * kernel
    }

    /// Which of `k` steps group `group` sums, as `(period, live)`: in every
    /// `period` steps (one channel's patch), the steps `live`; one period
    /// of all `k` unless [`Patches::live_steps`] leaves some out.
    fn periods(patches: Option<Self>, group: usize, k: usize) -> (usize, Range<usize>) {
        let patch = patches.map_or(k, |p| p.window.kernel * p.window.kernel);
        let live = patches.map_or(0..k, |p| p.live_steps(group));
        if live.len() == patch || patch == 0 {
            (k, 0..k)
        } else {
            (patch, live)
        }
    }
}

/// The register tile of one block of output channels (`panel`, `[k][BLOCK]`,
/// and `bias`) over [`ROW`] positions whose inputs are rows of `k` values
/// (`rows[p][..k]`, e.g. one point's features each): `tile[p][c] =
/// bias[c] + sum_k panel[k][c] rows[p][k]`, the same sums as
/// [`PackedFilters::product`]'s.
#[inline(always)]
pub(crate) fn tile_rows<S: Simd>(
    simd: S,
    panel: &[f32],
    rows: [&[f32]; ROW],
    bias: &[f32; BLOCK],
) -> [[f32; BLOCK]; ROW] {
    let k = panel.len() / BLOCK;
    let rows = rows.map(|row| &row[..k]);
    // PointNet's filters are small and stay in cache: nothing to prefetch.
    tile::<S, false>(simd, panel, (0..k).map(|i| rows.map(|row| row[i])), bias)
}

/// Group `group` of a `[k][positions]` matrix whose rows start
/// `row_stride` values apart in `x` (a pointwise convolution's input, or
/// one Winograd element's tiles) laid out as the product reads it: `out`
/// is its `[k][ROW]`, zero past the last position.
pub fn pack_group(x: &[f32], row_stride: usize, positions: usize, group: usize, out: &mut [f32]) {
    let first = group * ROW;
    let count = (positions - first).min(ROW);
    for (k, row) in out.chunks_exact_mut(ROW).enumerate() {
        let start = k * row_stride + first;
        // Value by value: `copy_from_slice` calls `memcpy` for every row
        // of six, which took most of a lone crop's packing time.
        for (i, value) in row.iter_mut().enumerate() {
            *value = if i < count { x[start + i] } else { 0.0 };
        }
    }
}

struct Product<'a> {
    filters: &'a [f32],
    bias: &'a [f32],
    packed: &'a [f32],
    patches: Option<Patches>,
    k: usize,
    /// Positions x channels, each column contiguous.
    y: MatMut<'a, f32>,
}

impl WithSimd for Product<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let Product {
            filters,
            bias,
            packed,
            patches,
            k,
            mut y,
        } = self;
        let (positions, channels) = (y.nrows(), y.ncols());
        let mut write = |block: usize, first: usize, sums: &[[f32; BLOCK]]| {
            let count = (positions - first).min(sums.len());
            let in_block = (channels - block * BLOCK).min(BLOCK);
            for c in 0..in_block {
                let plane = y
                    .as_mut()
                    .col_mut(block * BLOCK + c)
                    .try_as_col_major_mut()
                    .expect("columns are contiguous")
                    .as_slice_mut();
                for (value, sums) in plane[first..first + count].iter_mut().zip(sums) {
                    *value = sums[c];
                }
            }
        };
        let groups = positions.div_ceil(ROW);
        // A last group of at most HALF positions goes two blocks at a time
        // on half-height tiles: the same sums, without the idle half.
        let narrow_tail = (1..=HALF).contains(&(positions % ROW));
        let wide = groups - usize::from(narrow_tail);
        let inputs = |group: usize, steps: Range<usize>| {
            &packed[(group * k + steps.start) * ROW..(group * k + steps.end) * ROW]
        };
        let whole = |bias: &[f32]| -> [f32; BLOCK] { bias.try_into().expect("whole blocks") };
        let pairs = || filters.chunks(2 * k * BLOCK).zip(bias.chunks(2 * BLOCK));
        if groups <= FEW_GROUPS {
            // Few positions: each filter value serves at most 2 x ROW of
            // them, so the filters stream from memory once, in chunks that
            // every group (and the tail) finds in the L1 cache. These
            // products wait on the filters' bytes, not on multiply-adds,
            // so they sum every step.
            for (pair, (panels, biases)) in pairs().enumerate() {
                // An odd last block fills both slots; only the first is read.
                let in_pair = biases.len() / BLOCK;
                let bias: [[f32; BLOCK]; 2] =
                    std::array::from_fn(|b| whole(&biases[b.min(in_pair - 1) * BLOCK..][..BLOCK]));
                let mut sums = [bias.map(|bias| [bias; ROW]); FEW_GROUPS];
                let mut half = bias.map(|bias| [bias; HALF]);
                for start in (0..k).step_by(K_CHUNK) {
                    let steps = start..(start + K_CHUNK).min(k);
                    let panel: [&[f32]; 2] = std::array::from_fn(|b| {
                        let block = &panels[b.min(in_pair - 1) * k * BLOCK..][..k * BLOCK];
                        &block[steps.start * BLOCK..steps.end * BLOCK]
                    });
                    for (group, sums) in sums.iter_mut().enumerate().take(wide) {
                        let x = inputs(group, steps.clone());
                        for (sums, panel) in sums.iter_mut().zip(panel).take(in_pair) {
                            tile_step::<S, true>(simd, sums, panel, packed_steps(x));
                        }
                    }
                    if narrow_tail {
                        let x = inputs(wide, steps);
                        if in_pair == 2 {
                            tile_pair_step(simd, &mut half, panel, half_steps(x));
                        } else {
                            // The odd last block on a full tile: the packed
                            // group is already zero past its last position.
                            tile_step::<S, true>(
                                simd,
                                &mut sums[wide][0],
                                panel[0],
                                packed_steps(x),
                            );
                        }
                    }
                }
                for (group, sums) in sums.iter().enumerate().take(groups) {
                    for (b, sums) in sums.iter().enumerate().take(in_pair) {
                        let sums = if group == wide && in_pair == 2 {
                            &half[b][..]
                        } else {
                            sums
                        };
                        write(2 * pair + b, group * ROW, sums);
                    }
                }
            }
            return;
        }
        let blocks = filters
            .chunks_exact(k * BLOCK)
            .zip(bias.chunks_exact(BLOCK));
        for (block, (panel, bias)) in blocks.enumerate() {
            let bias = &whole(bias);
            for (group, inputs) in packed.chunks_exact(k * ROW).take(wide).enumerate() {
                let (period, live) = Patches::periods(patches, group, k);
                let runs = panel
                    .chunks_exact(period * BLOCK)
                    .zip(inputs.chunks_exact(period * ROW))
                    .map(|(panel, inputs)| {
                        let panel = &panel[live.start * BLOCK..live.end * BLOCK];
                        (
                            panel,
                            packed_steps(&inputs[live.start * ROW..live.end * ROW]),
                        )
                    });
                write(
                    block,
                    group * ROW,
                    &tile_runs::<S, true, _>(simd, runs, bias),
                );
            }
        }
        if narrow_tail {
            let x = inputs(wide, 0..k);
            for (pair, (panels, biases)) in pairs().enumerate() {
                if biases.len() == 2 * BLOCK {
                    let (low, high) = panels.split_at(k * BLOCK);
                    let (low_bias, high_bias) = biases.split_at(BLOCK);
                    let mut half = [[whole(low_bias); HALF], [whole(high_bias); HALF]];
                    tile_pair_step(simd, &mut half, [low, high], half_steps(x));
                    write(2 * pair, wide * ROW, &half[0]);
                    write(2 * pair + 1, wide * ROW, &half[1]);
                } else {
                    // The odd last block on a full tile, as above.
                    let tile = tile::<S, true>(simd, panels, packed_steps(x), &whole(biases));
                    write(2 * pair, wide * ROW, &tile[..HALF]);
                }
            }
        }
    }
}

/// Groups of positions (the tail's included) up to which a product runs
/// in [`K_CHUNK`] passes over every group at once.
const FEW_GROUPS: usize = 2;

/// Steps of `k` per pass of a product over few groups: each pass reads a
/// chunk of two blocks' filters (2 x 64 steps x 64 bytes) from memory once
/// and finds it in the L1 cache for the other group and the tail. The
/// partial sums wait in memory between passes, which leaves every sum's
/// order, and so its bits, as it was.
const K_CHUNK: usize = 64;

/// How many filter steps (of 64 bytes) a tile asks the cache for ahead of
/// its use: the hardware's own prefetch fetched a lone crop's layer-4
/// filters at 11 GB/s of the 17 one core can read.
const PREFETCH_STEPS: usize = 32;

/// Asks the cache for the line at `at` ahead of its use. A hint: it never
/// faults, reads nothing into the program, and changes no value.
#[inline(always)]
fn prefetch(at: *const f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is only a hint to the cache; it cannot fault and
    // has no effect on memory, whatever the address.
    unsafe {
        core::arch::x86_64::_mm_prefetch::<{ core::arch::x86_64::_MM_HINT_T0 }>(at.cast())
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = at;
}

/// A packed group's inputs (`[k][ROW]`), step by step.
#[inline(always)]
fn packed_steps(inputs: &[f32]) -> impl Iterator<Item = [f32; ROW]> + '_ {
    inputs
        .chunks_exact(ROW)
        .map(|x| <[f32; ROW]>::try_from(x).expect("ROW values"))
}

/// The first [`HALF`] positions of a packed group's inputs, step by step.
#[inline(always)]
fn half_steps(inputs: &[f32]) -> impl Iterator<Item = [f32; HALF]> + '_ {
    inputs
        .chunks_exact(ROW)
        .map(|x| <[f32; HALF]>::try_from(&x[..HALF]).expect("HALF values"))
}

/// Positions of a half-height register tile ([`tile_pair_step`]).
const HALF: usize = ROW / 2;

/// Two blocks' register tiles over [`HALF`] positions at once, continuing
/// the partial sums `tiles` (as [`tile_step`] would for each block, in the
/// same order) with the filter steps `panels` (`[steps][BLOCK]` each).
#[inline(always)]
fn tile_pair_step<S: Simd>(
    simd: S,
    tiles: &mut [[[f32; BLOCK]; HALF]; 2],
    panels: [&[f32]; 2],
    steps: impl Iterator<Item = [f32; HALF]>,
) {
    if S::F32_LANES * 2 != BLOCK {
        for ((w0, w1), x) in panels[0]
            .chunks_exact(BLOCK)
            .zip(panels[1].chunks_exact(BLOCK))
            .zip(steps)
        {
            for (tile, w) in tiles.iter_mut().zip([w0, w1]) {
                for (sums, &x) in tile.iter_mut().zip(&x) {
                    for (s, &w) in sums.iter_mut().zip(w) {
                        *s = w.mul_add(x, *s);
                    }
                }
            }
        }
        return;
    }
    let mut acc: [[S::f32s; 4]; HALF] = std::array::from_fn(|p| {
        let ([a, b], [c, d]) = (vectors::<S>(&tiles[0][p]), vectors::<S>(&tiles[1][p]));
        [a, b, c, d]
    });
    let (p0, _) = S::as_simd_f32s(panels[0]);
    let (p1, _) = S::as_simd_f32s(panels[1]);
    let mut ahead = panels.map(|p| p.as_ptr().wrapping_add(PREFETCH_STEPS * BLOCK));
    // Twelve accumulators, the three broadcast inputs and one filter
    // vector at a time: AVX2's sixteen registers.
    for ((w0, w1), x) in p0.chunks_exact(2).zip(p1.chunks_exact(2)).zip(steps) {
        for at in &mut ahead {
            prefetch(*at);
            *at = at.wrapping_add(BLOCK);
        }
        let x = x.map(|x| simd.splat_f32s(x));
        for (j, w) in [w0[0], w0[1], w1[0], w1[1]].into_iter().enumerate() {
            for (acc, &x) in acc.iter_mut().zip(&x) {
                acc[j] = simd.mul_add_f32s(w, x, acc[j]);
            }
        }
    }
    for (p, acc) in acc.iter().enumerate() {
        for (t, tile) in tiles.iter_mut().enumerate() {
            let (low, high) = tile[p].split_at_mut(BLOCK / 2);
            simd.partial_store_f32s(low, acc[2 * t]);
            simd.partial_store_f32s(high, acc[2 * t + 1]);
        }
    }
}

/// One register tile: [`ROW`] positions x [`BLOCK`] channels, `steps`
/// giving the positions' inputs for each `k` in turn. Each sum is the bias
/// followed by one fused multiply-add per `k`, in order; `PREFETCH` asks
/// for the filters ahead ([`PREFETCH_STEPS`]).
#[inline(always)]
fn tile<S: Simd, const PREFETCH: bool>(
    simd: S,
    panel: &[f32],
    steps: impl Iterator<Item = [f32; ROW]>,
    bias: &[f32; BLOCK],
) -> [[f32; BLOCK]; ROW] {
    tile_runs::<S, PREFETCH, _>(simd, std::iter::once((panel, steps)), bias)
}

/// [`tile`] over runs of steps one after another (each its filter steps
/// and inputs), the accumulators kept in registers between them.
#[inline(always)]
fn tile_runs<'a, S: Simd, const PREFETCH: bool, I: Iterator<Item = [f32; ROW]>>(
    simd: S,
    runs: impl Iterator<Item = (&'a [f32], I)>,
    bias: &[f32; BLOCK],
) -> [[f32; BLOCK]; ROW] {
    let mut tile = [*bias; ROW];
    if S::F32_LANES * 2 != BLOCK {
        for (panel, steps) in runs {
            lane_steps(&mut tile, panel, steps);
        }
        return tile;
    }
    // Accumulators straight from the bias (through memory, PointNet's
    // short tiles ran 4 % slower).
    let (b, _) = S::as_simd_f32s(bias);
    let mut acc = [[b[0], b[1]]; ROW];
    for (panel, steps) in runs {
        vector_steps::<S, PREFETCH>(simd, &mut acc, panel, steps);
    }
    store(simd, &acc, &mut tile);
    tile
}

/// Continues a register tile's partial sums `tile` with the filter steps
/// `panel` (`[steps][BLOCK]`), as [`tile`] would.
#[inline(always)]
fn tile_step<S: Simd, const PREFETCH: bool>(
    simd: S,
    tile: &mut [[f32; BLOCK]; ROW],
    panel: &[f32],
    steps: impl Iterator<Item = [f32; ROW]>,
) {
    if S::F32_LANES * 2 != BLOCK {
        lane_steps(tile, panel, steps);
        return;
    }
    let mut acc = tile.map(|sums| vectors::<S>(&sums));
    vector_steps::<S, PREFETCH>(simd, &mut acc, panel, steps);
    store(simd, &acc, tile);
}

/// The steps of a tile with two vectors per position.
#[inline(always)]
fn vector_steps<S: Simd, const PREFETCH: bool>(
    simd: S,
    acc: &mut [[S::f32s; 2]; ROW],
    panel: &[f32],
    steps: impl Iterator<Item = [f32; ROW]>,
) {
    let mut ahead = panel.as_ptr().wrapping_add(PREFETCH_STEPS * BLOCK);
    let (panel, _) = S::as_simd_f32s(panel);
    for (w, x) in panel.chunks_exact(2).zip(steps) {
        if PREFETCH {
            prefetch(ahead);
            ahead = ahead.wrapping_add(BLOCK);
        }
        let (low, high) = (w[0], w[1]);
        for (acc, &x) in acc.iter_mut().zip(&x) {
            let x = simd.splat_f32s(x);
            acc[0] = simd.mul_add_f32s(low, x, acc[0]);
            acc[1] = simd.mul_add_f32s(high, x, acc[1]);
        }
    }
}

/// One position's partial sums as two vectors.
#[inline(always)]
fn vectors<S: Simd>(sums: &[f32; BLOCK]) -> [S::f32s; 2] {
    let (v, _) = S::as_simd_f32s(sums);
    [v[0], v[1]]
}

#[inline(always)]
fn store<S: Simd>(simd: S, acc: &[[S::f32s; 2]; ROW], tile: &mut [[f32; BLOCK]; ROW]) {
    for (out, acc) in tile.iter_mut().zip(acc) {
        let (low, high) = out.split_at_mut(BLOCK / 2);
        simd.partial_store_f32s(low, acc[0]);
        simd.partial_store_f32s(high, acc[1]);
    }
}

/// The steps of a tile on plain arrays (the same operations in the same
/// order), for instruction sets without eight-lane vectors.
#[inline(always)]
fn lane_steps(
    tile: &mut [[f32; BLOCK]; ROW],
    panel: &[f32],
    steps: impl Iterator<Item = [f32; ROW]>,
) {
    for (w, x) in panel.chunks_exact(BLOCK).zip(steps) {
        for (sums, &x) in tile.iter_mut().zip(&x) {
            for (s, &w) in sums.iter_mut().zip(w) {
                *s = w.mul_add(x, *s);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_product_matches_the_sum_in_order() {
        // 37 channels (two blocks and a tail), 13 positions (two groups
        // and a tail) or 9 (few: one group and a tail), k = 5; expected
        // values summed in f64 and compared within f32 rounding.
        for positions in [13, 9] {
            product_matches_the_sum_in_order(positions);
        }
    }

    fn product_matches_the_sum_in_order(positions: usize) {
        let (outputs, k) = (37, 5);
        let weight: Vec<f32> = (0..outputs * k)
            .map(|i| ((i * 37) % 23) as f32 / 7.0 - 1.5)
            .collect();
        let bias: Vec<f32> = (0..outputs).map(|c| c as f32 * 0.25 - 2.0).collect();
        let x: Vec<f32> = (0..k * positions)
            .map(|i| ((i * 11) % 17) as f32 / 5.0 - 1.0)
            .collect();
        let filters = PackedFilters::new(&weight, Some(&bias), outputs);
        let mut packed = vec![f32::NAN; positions.div_ceil(ROW) * ROW * k];
        for (group, out) in packed.chunks_exact_mut(k * ROW).enumerate() {
            pack_group(&x, positions, positions, group, out);
        }
        let mut y = vec![f32::NAN; outputs * positions];
        let (head, tail) = y.split_at_mut(2 * BLOCK * positions);
        filters.product(0, (&packed, None), positions, head);
        filters.product(2 * BLOCK, (&packed, None), positions, tail);
        for c in 0..outputs {
            for p in 0..positions {
                let expected: f64 = f64::from(bias[c])
                    + (0..k)
                        .map(|i| f64::from(weight[c * k + i]) * f64::from(x[i * positions + p]))
                        .sum::<f64>();
                let got = f64::from(y[c * positions + p]);
                assert!(
                    (got - expected).abs() < 1e-5,
                    "{positions} positions, channel {c} position {p}: {got} vs {expected}"
                );
            }
        }
    }

    /// Hand-counted: with a 3x3 window and padding 1, a group of first-row
    /// positions reads kernel row 0 from the padding only, one of last-row
    /// positions kernel row 2; a group across rows needs every row.
    #[test]
    fn groups_of_edge_rows_leave_out_the_kernel_rows_on_padding() {
        let window = |side: usize, stride: usize| Window {
            channels: 2,
            height: side,
            width: side,
            kernel: 3,
            stride,
            padding: 1,
        };
        let patches = |window, images, out| Patches {
            window,
            images,
            out,
            first_group: 0,
        };
        // 6x6 maps, two images: twelve groups of one output row each.
        let six = patches(window(6, 1), 2, (6, 6));
        let live: Vec<_> = (0..12).map(|g| six.live_steps(g)).collect();
        let (first, middle, last) = (3..9, 0..9, 0..6);
        let image = [
            first.clone(),
            middle.clone(),
            middle.clone(),
            middle.clone(),
            middle,
            last,
        ];
        assert_eq!(live, [image.clone(), image].concat());
        // Stride 2 from 11x11: output row 5 reads input rows 9, 10, 11.
        let strided = patches(window(11, 2), 1, (6, 6));
        assert_eq!([strided.live_steps(0), strided.live_steps(5)], [3..9, 0..6]);
        // 3x3 maps: the first group spans rows 0 and 1, the tail is row 2.
        let three = patches(window(3, 1), 1, (3, 3));
        assert_eq!([three.live_steps(0), three.live_steps(1)], [0..9, 0..6]);
        // A matrix that starts at group 5 of the batch.
        let later = Patches {
            first_group: 5,
            ..six
        };
        assert_eq!(later.live_steps(0), 0..6);
        // k = 2 channels x 9 steps: the live steps of each channel's 9.
        let periods = |patches, group| Patches::periods(patches, group, 18);
        assert_eq!(periods(Some(six), 0), (9, 3..9));
        assert_eq!(periods(Some(six), 5), (9, 0..6));
        assert_eq!(periods(Some(six), 1), (18, 0..18));
        assert_eq!(periods(None, 0), (18, 0..18));
    }

    /// A last group of at most three positions runs on half-height tiles
    /// two blocks at a time (and the odd block on a full tile), and at
    /// most two groups run in passes of K_CHUNK steps: the same bits as
    /// when those positions sit in full groups of many.
    #[test]
    fn few_positions_and_narrow_tails_give_the_bits_of_full_groups() {
        // 3 blocks (a pair and an odd one), k over two passes and a part.
        let (outputs, k) = (3 * BLOCK, 2 * K_CHUNK + 7);
        let weight: Vec<f32> = (0..outputs * k)
            .map(|i| ((i * 37) % 23) as f32 / 7.0 - 1.5)
            .collect();
        let bias: Vec<f32> = (0..outputs).map(|c| c as f32 * 0.25 - 2.0).collect();
        let filters = PackedFilters::new(&weight, Some(&bias), outputs);
        let run = |positions: usize| {
            // Position p's inputs do not depend on how many positions run.
            let x: Vec<f32> = (0..k)
                .flat_map(|i| {
                    (0..positions).map(move |p| ((i * 11 + p * 5) % 17) as f32 / 5.0 - 1.0)
                })
                .collect();
            let mut packed = vec![0.0; positions.div_ceil(ROW) * ROW * k];
            for (group, out) in packed.chunks_exact_mut(k * ROW).enumerate() {
                pack_group(&x, positions, positions, group, out);
            }
            let mut y = vec![f32::NAN; outputs * positions];
            filters.product(0, (&packed, None), positions, &mut y);
            y
        };
        let full = run(18);
        for positions in [1, 2, 3, 6, 8, 9, 12, 15] {
            let y = run(positions);
            for c in 0..outputs {
                for p in 0..positions {
                    assert_eq!(
                        y[c * positions + p].to_bits(),
                        full[c * 18 + p].to_bits(),
                        "{positions} positions: channel {c} position {p}"
                    );
                }
            }
        }
    }
}
