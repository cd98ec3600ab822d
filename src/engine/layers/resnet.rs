//! torchvision-style ResNets of BasicBlocks (`appearance2d.backbone.`):
//! conv1 7x7/2 + BatchNorm + ReLU, max pool 3/2, stages of blocks (the first
//! block of every stage after the first strides 2), global average pool.
//! Block counts and widths come from the tensor names and shapes, so
//! ResNet-18, ResNet-34 and narrow variants all load. BatchNorm is folded
//! in at load time. A batch of crops runs layer by layer, each convolution
//! as `conv` computes it.

use super::conv::{Conv, ConvScratch, Split};
use super::{grow, Params};
use crate::engine::kernels::{self, Planes, Window};
use crate::engine::parallel;
use crate::error::{Error, Result};
use crate::limits;

/// Input channels of the image crop (RGB).
pub const IMAGE_CHANNELS: usize = 3;

/// Floats a buffer of a batch of crops may hold (32 MB): about 30 crops of
/// 84 x 84 through ResNet-34, one crop at the widest and largest limits.
const BATCH_FLOATS: usize = 1 << 23;

struct Block {
    conv1: Conv,
    conv2: Conv,
    downsample: Option<Conv>,
}

pub struct ResNet {
    stem: Conv,
    stages: Vec<Vec<Block>>,
}

const STEM: (usize, usize, usize) = (7, 2, 3);
const POOL: (usize, usize, usize) = (3, 2, 1);

fn pool_window(channels: usize, height: usize, width: usize) -> Window {
    Window {
        channels,
        height,
        width,
        kernel: POOL.0,
        stride: POOL.1,
        padding: POOL.2,
    }
}

/// Activation buffers of a batch of crops.
#[derive(Default)]
pub struct ResNetScratch {
    x: Vec<f32>,
    t: Vec<f32>,
    u: Vec<f32>,
    d: Vec<f32>,
    conv: ConvScratch,
}

impl ResNet {
    /// Loads the network; `crop_size` is the side of the crops it will
    /// mostly run (the model's `crop_size`), from which every
    /// convolution's map size and so its Winograd variant follow. Crops of
    /// another size run correctly, perhaps with more multiplies.
    pub fn load(params: &mut Params, prefix: &str, crop_size: usize) -> Result<Self> {
        let stem = Conv::load(
            params,
            &format!("{prefix}.conv1"),
            &format!("{prefix}.bn1"),
            STEM,
            (IMAGE_CHANNELS, (crop_size, crop_size)),
            Split::ByPositions,
        )?;
        let mut channels = stem.outputs();
        let (sh, sw) = stem.output_size((crop_size, crop_size));
        let mut hw = pool_window(channels, sh, sw).output().unwrap_or((0, 0));
        let mut stages = Vec::new();
        while params.has(&format!(
            "{prefix}.layer{}.0.conv1.weight",
            stages.len() + 1
        )) {
            let stage = stages.len() + 1;
            params.check_depth(
                &format!("{prefix}.layer{stage}"),
                stage,
                limits::MAX_RESNET_STAGES,
            )?;
            let mut blocks = Vec::new();
            while params.has(&format!(
                "{prefix}.layer{stage}.{}.conv1.weight",
                blocks.len()
            )) {
                let name = format!("{prefix}.layer{stage}.{}", blocks.len());
                params.check_depth(&name, blocks.len() + 1, limits::MAX_RESNET_BLOCKS)?;
                let stride = if stage > 1 && blocks.is_empty() { 2 } else { 1 };
                let conv1 = Conv::load(
                    params,
                    &format!("{name}.conv1"),
                    &format!("{name}.bn1"),
                    (3, stride, 1),
                    (channels, hw),
                    Split::ByChannels,
                )?;
                let width = conv1.outputs();
                let mid = conv1.output_size(hw);
                let conv2 = Conv::load(
                    params,
                    &format!("{name}.conv2"),
                    &format!("{name}.bn2"),
                    (3, 1, 1),
                    (width, mid),
                    Split::ByChannels,
                )?;
                let downsample_name = format!("{name}.downsample.0");
                // Only a stage's first block may change shape, so only it may
                // carry a downsample; one anywhere else stays unused and is
                // reported as unexpected.
                let downsample =
                    if blocks.is_empty() && params.has(&format!("{downsample_name}.weight")) {
                        let norm = format!("{name}.downsample.1");
                        Some(Conv::load(
                            params,
                            &downsample_name,
                            &norm,
                            (1, stride, 0),
                            (channels, hw),
                            Split::ByChannels,
                        )?)
                    } else {
                        None
                    };
                if downsample.as_ref().is_some_and(|d| d.outputs() != width) {
                    return Err(Error::Shape {
                        origin: params.file().origin().to_string(),
                        tensor: format!("{downsample_name}.weight"),
                        found: params
                            .file()
                            .shape(&format!("{downsample_name}.weight"))?
                            .to_vec(),
                        expected: format!("[{width}, {channels}, 1, 1]"),
                    });
                }
                if downsample.is_none() && (stride != 1 || width != channels) {
                    return Err(Error::MissingTensor {
                        origin: params.file().origin().to_string(),
                        tensor: format!("{downsample_name}.weight"),
                    });
                }
                channels = width;
                hw = mid;
                blocks.push(Block {
                    conv1,
                    conv2,
                    downsample,
                });
            }
            stages.push(blocks);
        }
        if stages.is_empty() {
            return Err(Error::MissingTensor {
                origin: params.file().origin().to_string(),
                tensor: format!("{prefix}.layer1.0.conv1.weight"),
            });
        }
        Ok(ResNet { stem, stages })
    }

    /// Channels of the pooled feature.
    pub fn outputs(&self) -> usize {
        self.stages
            .last()
            .and_then(|s| s.last())
            .map_or(self.stem.outputs(), |b| b.conv2.outputs())
    }

    /// Block counts per stage, e.g. `[3, 4, 6, 3]` for ResNet-34.
    pub fn layout(&self) -> Vec<usize> {
        self.stages.iter().map(Vec::len).collect()
    }

    /// Runs `count` normalised CHW crops of `size x size` (one after the
    /// other in `crops`) and writes their pooled features
    /// (`[count][outputs]`). The crops go through every layer together, as
    /// one product per convolution split over the pool in fixed slices, in
    /// batches of at most [`ResNet::batch_limit`] crops.
    pub fn forward(
        &self,
        crops: &[f32],
        count: usize,
        size: usize,
        scratch: &mut ResNetScratch,
        out: &mut [f32],
    ) {
        let stride = IMAGE_CHANNELS * size * size;
        let batch = self.batch_limit(size);
        parallel::with_workers_awake(|| {
            for (crops, out) in crops[..count * stride]
                .chunks(batch * stride)
                .zip(out.chunks_mut(batch * self.outputs()))
            {
                self.forward_batch(crops, crops.len() / stride, size, scratch, out);
            }
        })
    }

    /// Crops per batch: as many as keep every buffer of the batch within
    /// 32 MB (at least one). It depends on the shapes only, so
    /// which crops share a batch never depends on the thread count.
    pub fn batch_limit(&self, size: usize) -> usize {
        let (mut largest, (sh, sw)) = self.stem.floats_per_image((size, size));
        let mut hw = pool_window(self.stem.outputs(), sh, sw)
            .output()
            .unwrap_or((0, 0));
        for block in self.stages.iter().flatten() {
            let (first, mid) = block.conv1.floats_per_image(hw);
            let (second, out) = block.conv2.floats_per_image(mid);
            let skip = block
                .downsample
                .as_ref()
                .map_or(0, |d| d.floats_per_image(hw).0);
            largest = largest.max(first).max(second).max(skip);
            hw = out;
        }
        (BATCH_FLOATS / largest.max(1)).max(1)
    }

    fn forward_batch(
        &self,
        crops: &[f32],
        count: usize,
        size: usize,
        scratch: &mut ResNetScratch,
        out: &mut [f32],
    ) {
        let ResNetScratch { x, t, u, d, conv } = scratch;
        let input = Planes::image_major(count, IMAGE_CHANNELS, size * size);
        let mut hw = self.stem.forward(crops, input, (size, size), conv, t);
        let channels = self.stem.outputs();
        let stem_len = channels * count * hw.0 * hw.1;
        let pool = pool_window(channels, hw.0, hw.1);
        let (ph, pw) = pool
            .output()
            .expect("every window pads by (k - 1) / 2, so any size >= 1 fits");
        let pooled = grow(x, channels * count * ph * pw);
        let (plane, pooled_plane) = (hw.0 * hw.1, ph * pw);
        // The stem's output is not needed after the pool, so the pool's
        // row pass runs in place on it.
        parallel::for_each_chunk(&mut t[..stem_len], plane, plane * 3, |_, plane| {
            kernels::max_pool_rows(plane, pool, ph)
        });
        let rows = &t[..stem_len];
        // ReLU after the pool, on a quarter of the values: max and ReLU
        // commute, so the result is the same bit for bit.
        parallel::for_each_chunk(pooled, pooled_plane, pooled_plane * 3, |k, y| {
            kernels::max_pool_columns(&rows[k * plane..(k + 1) * plane], pool, (ph, pw), y);
            kernels::relu(y);
        });
        hw = (ph, pw);
        for block in self.stages.iter().flatten() {
            let planes = Planes::channel_major(count, hw.0 * hw.1);
            let input_len = block.conv1.channels() * count * hw.0 * hw.1;
            let mid = block.conv1.forward(&x[..input_len], planes, hw, conv, t);
            let (mid_plane, mid_len) = (
                count * mid.0 * mid.1,
                block.conv1.outputs() * count * mid.0 * mid.1,
            );
            parallel::for_each_chunk(&mut t[..mid_len], mid_plane, mid_plane, |_, y| {
                kernels::relu(y)
            });
            let mid_planes = Planes::channel_major(count, mid.0 * mid.1);
            let out_hw = block.conv2.forward(&t[..mid_len], mid_planes, mid, conv, u);
            let out_len = block.conv2.outputs() * count * out_hw.0 * out_hw.1;
            let identity: &[f32] = match &block.downsample {
                Some(downsample) => {
                    downsample.forward(&x[..input_len], planes, hw, conv, d);
                    &d[..out_len]
                }
                None => &x[..out_len],
            };
            let out_plane = count * out_hw.0 * out_hw.1;
            parallel::for_each_chunk(&mut u[..out_len], out_plane, out_plane, |c, y| {
                let skip = &identity[c * out_plane..(c + 1) * out_plane];
                for (v, &skip) in y.iter_mut().zip(skip) {
                    *v = (*v + skip).max(0.0);
                }
            });
            std::mem::swap(x, u);
            hw = out_hw;
        }
        let positions = hw.0 * hw.1;
        let features = self.outputs();
        // Planes run channel by channel, image by image; `out` is per image.
        let means = grow(t, features * count);
        kernels::mean_planes(&x[..features * count * positions], positions, means);
        for (image, row) in out.chunks_exact_mut(features).take(count).enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = means[c * count + image];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::layers::test_support::{file, identity_batch_norm as bn};

    /// A one-channel ResNet with one block whose convolutions are all
    /// "pick the centre pixel" kernels: every layer is the identity (plus
    /// ReLU), so the network is relu, max pool, then `relu(x + x)` = 2x.
    #[test]
    fn identity_network_reduces_to_pooling() {
        let mut centre7 = vec![0.0; 3 * 49];
        centre7[24] = 1.0; // red channel, centre tap
        let mut centre3 = vec![0.0; 9];
        centre3[4] = 1.0;
        let mut tensors = vec![
            ("r.conv1.weight".to_string(), vec![1, 3, 7, 7], centre7),
            (
                "r.layer1.0.conv1.weight".to_string(),
                vec![1, 1, 3, 3],
                centre3.clone(),
            ),
            (
                "r.layer1.0.conv2.weight".to_string(),
                vec![1, 1, 3, 3],
                centre3,
            ),
        ];
        tensors.extend(bn("r.bn1", 1));
        tensors.extend(bn("r.layer1.0.bn1", 1));
        tensors.extend(bn("r.layer1.0.bn2", 1));
        let refs: Vec<(&str, Vec<usize>, Vec<f32>)> = tensors
            .iter()
            .map(|(n, s, v)| (n.as_str(), s.clone(), v.clone()))
            .collect();
        let f = file(&refs);
        let mut params = Params::new(&f);
        let net = ResNet::load(&mut params, "r", 8).unwrap();
        params.finish().unwrap();
        assert_eq!(net.layout(), vec![1]);
        // 8x8 red channel with value r*8+c; stride-2 stem picks even pixels
        // (4x4 of 16r'+2c'), pool 3/2 pad 1 keeps the max of each window.
        let mut crop = vec![0.0; 3 * 64];
        for (i, v) in crop[..64].iter_mut().enumerate() {
            *v = i as f32;
        }
        let mut out = [0.0];
        net.forward(&crop, 1, 8, &mut ResNetScratch::default(), &mut out);
        // stem output s[i][j] = 16i + 2j (i, j < 4); pool output 2x2 takes
        // windows rows {0,1},{1,2,3} x cols {0,1},{1,2,3}: maxima 18, 22, 50, 54.
        let expected = 2.0 * (18.0 + 22.0 + 50.0 + 54.0) / 4.0;
        assert!((out[0] - expected).abs() < 1e-4, "{} vs {expected}", out[0]);
        // A batch of three: the same crop, it doubled (every layer is
        // positively homogeneous) and zeros.
        let batch: Vec<f32> = [1.0, 2.0, 0.0]
            .iter()
            .flat_map(|&k| crop.iter().map(move |v| v * k))
            .collect();
        let mut out = [f32::NAN; 3];
        net.forward(&batch, 3, 8, &mut ResNetScratch::default(), &mut out);
        for (got, want) in out.iter().zip([expected, 2.0 * expected, 0.0]) {
            assert!((got - want).abs() < 1e-4, "{out:?}");
        }
        // The stem's im2col planes, 3 x 7 x 7 x (4 x 4), are the largest
        // buffer of a crop.
        assert_eq!(net.batch_limit(8), BATCH_FLOATS / (147 * 16));
    }
}
