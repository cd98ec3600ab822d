//! PointNet (`appearance3d.`): a shared per-point MLP of four Conv1d(k=1) +
//! BatchNorm + ReLU layers, max over points, then a Linear + BatchNorm + ReLU
//! + Linear head. BatchNorm is folded into the preceding layer at load time.

use super::{grow, Linear, Params};
use crate::engine::kernels;
use crate::error::Result;

/// Number of per-point layers the contract defines (`point.0` .. `point.3`).
const POINT_LAYERS: usize = 4;
/// Point features: x, y, z in the box frame and reflectance.
pub const POINT_WIDTH: usize = 4;

pub struct PointNet {
    point: Vec<Linear>,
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
        let mut point: Vec<Linear> = Vec::with_capacity(POINT_LAYERS);
        for k in 0..POINT_LAYERS {
            let inputs = point.last().map_or(POINT_WIDTH, Linear::outputs);
            let conv = format!("{prefix}.point.{k}.conv");
            // A kernel-1 Conv1d weight is `[out, in, 1]`: a Linear weight
            // with a trailing unit axis.
            let weight =
                params.tensor(&format!("{conv}.weight"), &[None, Some(inputs), Some(1)])?;
            let outputs = weight.shape()[0];
            let bias = params.tensor(&format!("{conv}.bias"), &[Some(outputs)])?;
            let (scale, shift) = params.batch_norm(&format!("{prefix}.point.{k}.bn"), outputs)?;
            point.push(
                Linear::from_parts(weight.to_vec(), Some(bias.to_vec()), inputs)
                    .fold(&scale, &shift),
            );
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

    /// Sizes `scratch` for clouds of `points` points, from the layer widths,
    /// so that [`PointNet::forward`] on them never grows a buffer.
    pub fn reserve(&self, scratch: &mut PointNetScratch, points: usize) {
        let widest = self.point.iter().map(Linear::outputs).max().unwrap_or(0);
        grow(&mut scratch.a, points * widest);
        grow(&mut scratch.b, points * widest);
        grow(&mut scratch.pooled, self.point[POINT_LAYERS - 1].outputs());
        grow(&mut scratch.hidden, self.head_hidden.outputs());
    }

    /// `points` is row-major `[P, 4]` with `P >= 1`; writes the feature.
    pub fn forward(&self, points: &[f32], scratch: &mut PointNetScratch, out: &mut [f32]) {
        let count = points.len() / POINT_WIDTH;
        let PointNetScratch {
            a,
            b,
            pooled,
            hidden,
        } = scratch;
        let mut input: &[f32] = points;
        let (mut current, mut spare) = (a, b);
        for (k, layer) in self.point.iter().enumerate() {
            let y = grow(current, count * layer.outputs());
            layer.forward(input, count, y);
            // The last layer's ReLU is folded into the max below.
            if k + 1 < POINT_LAYERS {
                kernels::relu(y);
            }
            std::mem::swap(&mut current, &mut spare);
            input = &spare[..count * layer.outputs()];
        }
        // max over points of ReLU(v) is max(0, max over points of v): the
        // pool starts at 0 and the last layer's outputs go in as they are,
        // one pass over them fewer.
        let width = self.point[POINT_LAYERS - 1].outputs();
        let pooled = grow(pooled, width);
        pooled.fill(0.0);
        for row in input.chunks_exact(width) {
            kernels::max_into(pooled, row);
        }
        let hidden = grow(hidden, self.head_hidden.outputs());
        self.head_hidden.forward(pooled, 1, hidden);
        kernels::relu(hidden);
        self.head_out.forward(hidden, 1, out);
    }
}
