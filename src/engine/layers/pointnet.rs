//! PointNet (`appearance3d.`): a shared per-point MLP of four Conv1d(k=1),
//! BatchNorm and ReLU layers, max over points, then a head of Linear,
//! BatchNorm, ReLU and Linear. BatchNorm is folded into the preceding layer
//! at load time.
//!
//! The per-point layers run fused, a chunk of points at a time through all
//! four on `engine::packed`'s register tiles, so no layer's output for the
//! whole cloud is ever written: a chunk's activations stay in L1 and the
//! last layer's go straight into the max. Each output is its bias and one
//! fused multiply-add per input in order, so its bits depend on nothing
//! but the point's values.

use faer::traits::pulp::{Arch, Simd, WithSimd};

use super::{grow, Linear, Params};
use crate::engine::kernels;
use crate::engine::packed::{self, PackedFilters, BLOCK, ROW};
use crate::error::Result;

/// Number of per-point layers the contract defines (`point.0` .. `point.3`).
const POINT_LAYERS: usize = 4;
/// Point features: x, y, z in the box frame and reflectance.
pub const POINT_WIDTH: usize = 4;

/// Points that go through the layers together, each block of filters
/// over all of them before the next: eight register tiles, so that a block
/// (4 KB of the last layer's at the paper's widths) is fetched once for
/// eight uses while the chunk's activations (12 KB of the third layer's)
/// stay in L1.
const CHUNK_POINTS: usize = 8 * ROW;

pub struct PointNet {
    /// The per-point layers with their BatchNorm folded in.
    point: Vec<PackedFilters>,
    head_hidden: Linear,
    head_out: Linear,
}

#[derive(Default)]
pub struct PointNetScratch {
    a: Vec<f32>,
    b: Vec<f32>,
    pooled: Vec<f32>,
    hidden: Vec<f32>,
}

#[cfg(test)]
impl PointNetScratch {
    /// Values allocated over all buffers.
    pub(crate) fn capacity(&self) -> usize {
        [&self.a, &self.b, &self.pooled, &self.hidden]
            .iter()
            .map(|v| v.capacity())
            .sum()
    }
}

impl PointNet {
    pub fn load(params: &mut Params, prefix: &str) -> Result<Self> {
        let mut point: Vec<PackedFilters> = Vec::with_capacity(POINT_LAYERS);
        for k in 0..POINT_LAYERS {
            let inputs = point.last().map_or(POINT_WIDTH, PackedFilters::outputs);
            let conv = format!("{prefix}.point.{k}.conv");
            // A kernel-1 Conv1d weight is `[out, in, 1]`: a Linear weight
            // with a trailing unit axis.
            let weight =
                params.tensor(&format!("{conv}.weight"), &[None, Some(inputs), Some(1)])?;
            let outputs = weight.shape()[0];
            let bias = params.tensor(&format!("{conv}.bias"), &[Some(outputs)])?;
            let (scale, shift) = params.batch_norm(&format!("{prefix}.point.{k}.bn"), outputs)?;
            let folded = Linear::from_parts(weight.to_vec(), Some(bias.to_vec()), inputs)
                .fold(&scale, &shift);
            point.push(PackedFilters::new(folded.weight(), folded.bias(), outputs));
        }
        let pooled = point[POINT_LAYERS - 1].outputs();
        let head_hidden = Linear::load_folded(
            params,
            &format!("{prefix}.head.0"),
            &format!("{prefix}.head.1"),
            Some(pooled),
        )?;
        let head_out = Linear::load(
            params,
            &format!("{prefix}.head.3"),
            Some(head_hidden.outputs()),
            true,
        )?;
        Ok(PointNet {
            point,
            head_hidden,
            head_out,
        })
    }

    pub fn outputs(&self) -> usize {
        self.head_out.outputs()
    }

    /// Sizes `scratch` from the layer widths, so that
    /// [`PointNet::forward`] never grows a buffer (the per-point buffers
    /// hold one chunk of points, whatever the cloud's size).
    pub fn reserve(&self, scratch: &mut PointNetScratch) {
        let chunk = self.chunk_len();
        grow(&mut scratch.a, chunk);
        grow(&mut scratch.b, chunk);
        grow(&mut scratch.pooled, self.pooled_len());
        grow(&mut scratch.hidden, self.head_hidden.outputs());
    }

    /// Values of one chunk's stored activations, `[CHUNK_POINTS][width]`
    /// at the widest layer but the last (whose outputs go straight into
    /// the max; the first layer reads the points themselves).
    fn chunk_len(&self) -> usize {
        let hidden = &self.point[..POINT_LAYERS - 1];
        let widest = hidden.iter().map(PackedFilters::outputs).max();
        widest.unwrap_or(0) * CHUNK_POINTS
    }

    /// The pooled feature padded to whole blocks of channels.
    fn pooled_len(&self) -> usize {
        self.point[POINT_LAYERS - 1]
            .outputs()
            .next_multiple_of(BLOCK)
    }

    /// `points` is row-major `[P, 4]` with `P >= 1`; writes the feature.
    pub fn forward(&self, points: &[f32], scratch: &mut PointNetScratch, out: &mut [f32]) {
        let PointNetScratch {
            a,
            b,
            pooled,
            hidden,
        } = scratch;
        let chunk_len = self.chunk_len();
        let pooled = grow(pooled, self.pooled_len());
        // max over points of ReLU(v) is max(0, max over points of v): the
        // pool starts at 0 and the last layer's outputs go in as they are.
        pooled.fill(0.0);
        Arch::new().dispatch(PerPoint {
            layers: &self.point,
            points,
            a: grow(a, chunk_len),
            b: grow(b, chunk_len),
            pooled,
        });
        let pooled = &pooled[..self.point[POINT_LAYERS - 1].outputs()];
        let hidden = grow(hidden, self.head_hidden.outputs());
        self.head_hidden.forward(pooled, 1, hidden);
        kernels::relu(hidden);
        self.head_out.forward(hidden, 1, out);
    }
}

/// The per-point layers over a cloud, [`CHUNK_POINTS`] points at a time,
/// maxed into `pooled`.
struct PerPoint<'a> {
    layers: &'a [PackedFilters],
    /// `[P][POINT_WIDTH]`, `P >= 1`.
    points: &'a [f32],
    /// A chunk's activations, `[CHUNK_POINTS][channels]` (rows
    /// `len / CHUNK_POINTS` apart), in turn.
    a: &'a mut [f32],
    b: &'a mut [f32],
    /// `[channels]` padded to whole blocks.
    pooled: &'a mut [f32],
}

impl WithSimd for PerPoint<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let PerPoint {
            layers,
            points,
            a,
            b,
            pooled,
        } = self;
        let count = points.len() / POINT_WIDTH;
        // Every layer's input rows are `stride` values apart.
        let stride = a.len() / CHUNK_POINTS;
        for chunk in 0..count.div_ceil(CHUNK_POINTS) {
            let first = chunk * CHUNK_POINTS;
            let groups = (count - first).min(CHUNK_POINTS).div_ceil(ROW);
            // The last group repeats the cloud's last point: the max over
            // points does not change.
            let point = |r: usize| {
                let p = (first + r).min(count - 1);
                &points[p * POINT_WIDTH..(p + 1) * POINT_WIDTH]
            };
            let (mut output, mut spare) = (&mut *a, &mut *b);
            for (depth, layer) in layers.iter().enumerate() {
                let is_last = depth + 1 == layers.len();
                for (block, (panel, bias)) in layer.blocks().enumerate() {
                    let channels = (layer.outputs() - block * BLOCK).min(BLOCK);
                    // Group after group on one block: its filters stay in L1.
                    for group in 0..groups {
                        let rows: [&[f32]; ROW] = std::array::from_fn(|r| {
                            let r = group * ROW + r;
                            if depth == 0 {
                                point(r)
                            } else {
                                &spare[r * stride..(r + 1) * stride]
                            }
                        });
                        let tile = packed::tile_rows(simd, panel, rows, bias);
                        if is_last {
                            let pooled = &mut pooled[block * BLOCK..(block + 1) * BLOCK];
                            for sums in &tile {
                                kernels::max_into(pooled, sums);
                            }
                            continue;
                        }
                        let out = output[group * ROW * stride..].chunks_exact_mut(stride);
                        for (row, sums) in out.zip(&tile) {
                            let row = &mut row[block * BLOCK..block * BLOCK + channels];
                            for (value, &sum) in row.iter_mut().zip(sums) {
                                *value = sum.max(0.0);
                            }
                        }
                    }
                }
                std::mem::swap(&mut output, &mut spare);
            }
        }
    }
}
