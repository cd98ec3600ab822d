//! torchvision-style ResNets of BasicBlocks (`appearance2d.backbone.`):
//! conv1 7x7/2 + BatchNorm + ReLU, max pool 3/2, stages of blocks (the first
//! block of every stage after the first strides 2), global average pool.
//! Block counts and widths come from the tensor names and shapes, so
//! ResNet-18, ResNet-34 and narrow variants all load. BatchNorm is folded
//! in at load time. A batch of crops runs layer by layer: the stride-1 3x3
//! convolutions by Winograd (split over the pool by tile element), the
//! others by im2col + GEMM (the stem image by image, the rest in fixed
//! chunks of output channels).

use super::{grow, Linear, Params};
use crate::engine::kernels::{self, Planes, Window};
use crate::engine::packed::{self, PackedFilters};
use crate::engine::parallel;
use crate::engine::winograd::{TileGrid, Variant};
use crate::error::{Error, Result};
use crate::limits;
use faer::MatMut;

/// Input channels of the image crop (RGB).
pub const IMAGE_CHANNELS: usize = 3;

/// Fewer tiles than this (a lone crop's 11x11, 6x6 and 3x3 maps) go by
/// im2col, or on packed products where a crop has enough tiles for them
/// ([`WinogradFilters::few_tiles`]): faer's products would have fewer rows
/// than one SIMD micro-kernel,
/// and the transformed filters (2.8x to 4x the direct ones) would be read
/// for too little work. Measured on one 84x84 crop (1 thread, loaded
/// machine): 60 ms with this rule, 470 ms by Winograd everywhere. With the
/// products turned around for few tiles (a row per output channel, the
/// filters as faer's left-hand side; tried with F(3x3)), a lone crop's
/// 6x6 layer still ran 1.7x slower than by im2col and 8 crops' 3x3 layer
/// 1.5x slower.
const WINOGRAD_MIN_TILES: usize = 16;

/// Floats a buffer of a batch of crops may hold (32 MB): about 30 crops of
/// 84 x 84 through ResNet-34, one crop at the widest and largest limits.
const BATCH_FLOATS: usize = 1 << 23;

/// Output channels per parallel task of an im2col convolution's product
/// (two of `packed`'s blocks). Fixed, so the tasks do not depend on the
/// thread count. 32 rather than 16: with faer's products the narrower
/// tasks ran the stem and the strided convolutions about 1.7x slower.
const CHANNEL_CHUNK: usize = 2 * packed::BLOCK;

/// How a convolution computes.
enum Method {
    /// im2col (none for a pointwise stride-1 window) and one product.
    Im2col,
    /// Winograd in the variant with the fewest multiplies on the map size
    /// the model's crops give this convolution; im2col on `filters` for
    /// batches with fewer tiles than it takes.
    Winograd(WinogradFilters),
}

/// A stride-1 3x3 convolution's filters, transformed at load time.
struct WinogradFilters {
    variant: Variant,
    /// `[n*n][c_out][c_in]`, one faer product per element, for batches of
    /// at least [`WINOGRAD_MIN_TILES`] tiles.
    batched: Vec<f32>,
    /// Each element's filters packed for [`PackedFilters::product`], kept
    /// only where one crop has at least a register tile's worth of tiles
    /// ([`packed::ROW`]) but fewer than [`WINOGRAD_MIN_TILES`]: a lone
    /// crop's 11x11 maps (9 tiles of F(4x4)), where Winograd's 2.6x fewer
    /// multiplies outweigh reading 4x the filters. On the 6x6 and 3x3
    /// maps (4 tiles and 1) the products would be mostly padding.
    few_tiles: Option<Vec<PackedFilters>>,
}

impl WinogradFilters {
    fn new(
        variant: Variant,
        weight: &[f32],
        (c_out, c_in): (usize, usize),
        (h, w): (usize, usize),
    ) -> Self {
        let batched = variant.filters(weight, c_out, c_in);
        let per_crop = TileGrid::new(variant, 1, h, w).tiles();
        let few_tiles = (packed::ROW..WINOGRAD_MIN_TILES)
            .contains(&per_crop)
            .then(|| {
                batched
                    .chunks_exact((c_out * c_in).max(1))
                    .map(|element| PackedFilters::new(element, None, c_out))
                    .collect()
            });
        WinogradFilters {
            variant,
            batched,
            few_tiles,
        }
    }

    /// The filters for a batch of `tiles` tiles, if Winograd runs it.
    fn for_tiles(&self, tiles: usize) -> Option<ElementFilters<'_>> {
        if tiles >= WINOGRAD_MIN_TILES {
            Some(ElementFilters::Batched(&self.batched))
        } else {
            self.few_tiles.as_deref().map(ElementFilters::Packed)
        }
    }
}

/// Which products the Winograd element stage runs.
#[derive(Clone, Copy)]
enum ElementFilters<'a> {
    Batched(&'a [f32]),
    Packed(&'a [PackedFilters]),
}

/// How a convolution's im2col product is split into tasks.
#[derive(Clone, Copy)]
enum Split {
    /// Image by image on faer, each product over every output channel:
    /// the stem, whose whole-batch im2col planes (1 MB a crop) would not
    /// stay in cache, and whose product ran 1.5x slower by chunks of 32
    /// channels on faer. A product per image keeps the stem's output of a
    /// crop independent of the crops it runs with.
    ByImages,
    /// By chunks of output channels on [`PackedFilters`], whose sums do
    /// not depend on the batch either: every other convolution.
    ByChannels,
}

/// The filters of a convolution's im2col product, `[c_out, c_in * k * k]`
/// with the folded bias, as its [`Split`] reads them.
enum Filters {
    ByImages(Linear),
    ByChannels(PackedFilters),
}

impl Filters {
    fn outputs(&self) -> usize {
        match self {
            Filters::ByImages(filters) => filters.outputs(),
            Filters::ByChannels(filters) => filters.outputs(),
        }
    }

    /// The folded bias, `[c_out]`.
    fn bias(&self) -> &[f32] {
        match self {
            Filters::ByImages(filters) => filters.bias().unwrap_or_default(),
            Filters::ByChannels(filters) => filters.bias(),
        }
    }
}

/// A convolution with its BatchNorm folded in.
struct Conv {
    filters: Filters,
    method: Method,
    channels: usize,
    size: usize,
    stride: usize,
    padding: usize,
}

/// Buffers of a convolution besides its input and output.
#[derive(Default)]
struct ConvScratch {
    /// im2col planes or Winograd input tiles.
    col: Vec<f32>,
    /// Winograd's zero-padded input planes.
    padded: Vec<f32>,
    /// Winograd products.
    products: Vec<f32>,
    /// im2col planes (or input planes, or Winograd tiles) packed for
    /// [`PackedFilters::product`].
    packed: Vec<f32>,
}

impl Conv {
    /// Loads `{name}.weight` (`[out, in, k, k]`, no bias, as torchvision)
    /// and folds the BatchNorm at `{norm}`.
    fn load(
        params: &mut Params,
        name: &str,
        norm: &str,
        geometry: (usize, usize, usize),
        (channels, (h, w)): (usize, (usize, usize)),
        split: Split,
    ) -> Result<Self> {
        let (size, stride, padding) = geometry;
        let weight = params.tensor(
            &format!("{name}.weight"),
            &[None, Some(channels), Some(size), Some(size)],
        )?;
        let outputs = weight.shape()[0];
        let (scale, shift) = params.batch_norm(norm, outputs)?;
        let patch = channels * size * size;
        let kernel = Linear::from_parts(weight.to_vec(), None, patch).fold(&scale, &shift);
        let method = if (size, stride, padding) == (3, 1, 1) {
            let variant = Variant::fewest_multiplies(h, w);
            Method::Winograd(WinogradFilters::new(
                variant,
                kernel.weight(),
                (outputs, channels),
                (h, w),
            ))
        } else {
            Method::Im2col
        };
        let filters = match split {
            Split::ByImages => Filters::ByImages(kernel),
            Split::ByChannels => {
                Filters::ByChannels(PackedFilters::new(kernel.weight(), kernel.bias(), outputs))
            }
        };
        Ok(Conv {
            filters,
            method,
            channels,
            size,
            stride,
            padding,
        })
    }

    fn outputs(&self) -> usize {
        self.filters.outputs()
    }

    /// The output map size for an `h x w` input.
    fn output_size(&self, (h, w): (usize, usize)) -> (usize, usize) {
        self.window(h, w).output().unwrap_or((0, 0))
    }

    fn window(&self, height: usize, width: usize) -> Window {
        Window {
            channels: self.channels,
            height,
            width,
            kernel: self.size,
            stride: self.stride,
            padding: self.padding,
        }
    }

    /// The largest buffer this convolution fills for one `h x w` image
    /// (output, im2col planes, Winograd tiles or products), in floats, and
    /// its output size.
    fn floats_per_image(&self, (h, w): (usize, usize)) -> (usize, (usize, usize)) {
        let window = self.window(h, w);
        let (oh, ow) = window.output().unwrap_or((0, 0));
        let output = self.outputs() * oh * ow;
        let unfolded = match self.method {
            Method::Winograd(WinogradFilters { variant, .. }) => {
                let tiles = variant.elements() * TileGrid::new(variant, 1, h, w).tiles();
                (self.channels * tiles).max(self.outputs() * tiles)
            }
            Method::Im2col => window.patch_len() * oh * ow,
        };
        (output.max(unfolded), (oh, ow))
    }

    /// Writes the convolution of every image of `x` (laid out as
    /// `planes`, each `h x w`) into `y` as `[c_out][images][oh * ow]`
    /// and returns the output size. Runs on the pool, each task a fixed
    /// slice of the work.
    fn forward(
        &self,
        x: &[f32],
        planes: Planes,
        (h, w): (usize, usize),
        scratch: &mut ConvScratch,
        y: &mut Vec<f32>,
    ) -> (usize, usize) {
        let window = self.window(h, w);
        let (oh, ow) = window
            .output()
            .expect("every window pads by (k - 1) / 2, so any size >= 1 fits");
        let positions = planes.images * oh * ow;
        let y = grow(y, self.outputs() * positions);
        let winograd = match &self.method {
            Method::Winograd(filters) => {
                let tiles = TileGrid::new(filters.variant, planes.images, h, w).tiles();
                filters
                    .for_tiles(tiles)
                    .map(|element| (filters.variant, element))
            }
            Method::Im2col => None,
        };
        match winograd {
            Some(filters) => self.winograd(filters, x, planes, (h, w), scratch, y),
            None => match &self.filters {
                Filters::ByImages(filters) => {
                    im2col_by_images(filters, x, planes, window, (oh, ow), &mut scratch.col, y)
                }
                Filters::ByChannels(filters) => {
                    let k = window.patch_len();
                    let groups = positions.div_ceil(packed::ROW);
                    let packed = grow(&mut scratch.packed, groups * packed::ROW * k);
                    let pointwise = self.size == 1 && self.stride == 1 && self.padding == 0;
                    let group_len = k * packed::ROW;
                    if pointwise && planes == Planes::channel_major(planes.images, h * w) {
                        parallel::for_each_chunk(packed, group_len, group_len, |group, out| {
                            packed::pack_group(x, positions, positions, group, out)
                        });
                    } else {
                        parallel::for_each_chunk(packed, group_len, group_len, |group, out| {
                            packed::im2col_group(x, window, planes, (oh, ow), group, out)
                        });
                    }
                    let packed = &*packed;
                    let chunk = CHANNEL_CHUNK * positions;
                    parallel::for_each_chunk(y, chunk, chunk * k, |i, y| {
                        filters.product(i * CHANNEL_CHUNK, packed, positions, y)
                    });
                }
            },
        }
        (oh, ow)
    }

    /// The stride-1 3x3 convolution by Winograd: input tiles per input
    /// channel, one product per tile element, output tiles per output
    /// channel.
    fn winograd(
        &self,
        (variant, filters): (Variant, ElementFilters<'_>),
        x: &[f32],
        planes: Planes,
        (h, w): (usize, usize),
        scratch: &mut ConvScratch,
        y: &mut [f32],
    ) {
        let grid = TileGrid::new(variant, planes.images, h, w);
        let per_channel = variant.elements() * grid.tiles();
        let (c_in, c_out) = (self.channels, self.outputs());
        let padded_len = grid.padded_len();
        let padded = grow(&mut scratch.padded, c_in * padded_len);
        let tiles = grow(&mut scratch.col, c_in * per_channel);
        let products = grow(&mut scratch.products, c_out * per_channel);
        debug_assert_eq!(planes, Planes::channel_major(planes.images, h * w));
        let plane = planes.images * h * w;
        parallel::for_each_chunk(padded, padded_len, padded_len, |c, out| {
            grid.pad(&x[c * plane..(c + 1) * plane], out)
        });
        let padded = &*padded;
        // Transforms cost ~10 operations per value; products `c_in` per value.
        parallel::for_each_chunk(tiles, per_channel, 10 * per_channel, |c, out| {
            variant.input_channel(&padded[c * padded_len..(c + 1) * padded_len], grid, out)
        });
        let t = grid.tiles();
        let block = c_out * t;
        let tiles = &*tiles;
        match filters {
            ElementFilters::Batched(filters) => {
                parallel::for_each_chunk(products, block, block * c_in, |element, out| {
                    variant.element_products(filters, (c_out, c_in), tiles, element, out)
                })
            }
            ElementFilters::Packed(filters) => {
                // Element e's tiles are rows `tiles[k][e][..]`, `elements * t` apart.
                let elements = variant.elements();
                let group_len = c_in * packed::ROW;
                let per_element = t.div_ceil(packed::ROW) * group_len;
                let packed = grow(&mut scratch.packed, elements * per_element);
                parallel::for_each_chunk(packed, per_element, per_element, |element, out| {
                    for (group, out) in out.chunks_exact_mut(group_len).enumerate() {
                        packed::pack_group(&tiles[element * t..], elements * t, t, group, out);
                    }
                });
                let packed = &*packed;
                parallel::for_each_chunk(products, block, block * c_in, |element, out| {
                    let own = &packed[element * per_element..(element + 1) * per_element];
                    filters[element].product(0, own, t, out)
                });
            }
        }
        let bias = self.filters.bias();
        let products = &*products;
        parallel::for_each_chunk(y, plane, 10 * per_channel, |c, out| {
            let bias = bias.get(c).copied().unwrap_or(0.0);
            variant.output_channel(products, (c, c_out), bias, grid, out)
        });
    }
}

/// A convolution by im2col and products image by image, each image's
/// planes and product one task writing its rows of every output plane.
fn im2col_by_images(
    filters: &Linear,
    x: &[f32],
    planes: Planes,
    window: Window,
    (oh, ow): (usize, usize),
    col: &mut Vec<f32>,
    y: &mut [f32],
) {
    let per_image = oh * ow;
    let positions = planes.images * per_image;
    let k = window.patch_len();
    let col = grow(col, k * positions);
    let (weight, bias) = (filters.weight(), filters.bias());
    let matrix = MatMut::from_column_major_slice_mut(y, positions, filters.outputs());
    let work = per_image * k * filters.outputs();
    let one = Planes {
        images: 1,
        ..planes
    };
    parallel::for_each_chunk_with_rows(
        col,
        k * per_image,
        matrix,
        per_image,
        work,
        |image, col, rows| {
            let x = &x[image * planes.image_stride..];
            for (index, plane) in col.chunks_exact_mut(per_image).enumerate() {
                kernels::im2col_plane(x, window, one, (oh, ow), index, plane);
            }
            kernels::planar_product_into(weight, bias, col, rows);
        },
    );
}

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
            Split::ByImages,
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
        for (crops, out) in crops[..count * stride]
            .chunks(batch * stride)
            .zip(out.chunks_mut(batch * self.outputs()))
        {
            self.forward_batch(crops, crops.len() / stride, size, scratch, out);
        }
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
        let stem_out = &t[..stem_len];
        // ReLU after the pool, on a quarter of the values: max and ReLU
        // commute, so the result is the same bit for bit.
        parallel::for_each_chunk(pooled, pooled_plane, plane * 9, |k, y| {
            kernels::max_pool(&stem_out[k * plane..(k + 1) * plane], pool, ph, pw, y);
            kernels::relu(y);
        });
        hw = (ph, pw);
        for block in self.stages.iter().flatten() {
            let planes = Planes::channel_major(count, hw.0 * hw.1);
            let input_len = block.conv1.channels * count * hw.0 * hw.1;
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
    use crate::engine::layers::test_support::file;

    fn bn(prefix: &str, c: usize) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        vec![
            (format!("{prefix}.weight"), vec![c], vec![1.0; c]),
            (format!("{prefix}.bias"), vec![c], vec![0.0; c]),
            (format!("{prefix}.running_mean"), vec![c], vec![0.0; c]),
            (
                format!("{prefix}.running_var"),
                vec![c],
                vec![1.0 - 1e-5; c],
            ),
        ]
    }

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

    /// The convolutions whose products go by chunks of output channels
    /// (packed filters, packed im2col groups) against the definition
    /// summed in f64: a strided
    /// `conv` on `x` (`[c_in][images][h][w]`) against the convolution's
    /// definition summed in f64 from the unfolded `weight`, within `tolerance`.
    fn check_against_definition(
        conv: &Conv,
        (x, weight): (&[f32], &[f32]),
        (c_in, c_out, images): (usize, usize, usize),
        (h, w): (usize, usize),
        (size, stride, padding): (usize, usize, usize),
        tolerance: f64,
    ) {
        let mut y = Vec::new();
        let planes = Planes::channel_major(images, h * w);
        let (oh, ow) = conv.forward(x, planes, (h, w), &mut ConvScratch::default(), &mut y);
        for (o, image, i, j) in (0..c_out).flat_map(|o| {
            (0..images)
                .flat_map(move |n| (0..oh).flat_map(move |i| (0..ow).map(move |j| (o, n, i, j))))
        }) {
            let mut expected = 0.0f64;
            for c in 0..c_in {
                for ki in 0..size {
                    for kj in 0..size {
                        let (yi, xj) = (
                            (i * stride + ki) as isize - padding as isize,
                            (j * stride + kj) as isize - padding as isize,
                        );
                        if (0..h as isize).contains(&yi) && (0..w as isize).contains(&xj) {
                            let value =
                                x[(c * images + image) * h * w + yi as usize * w + xj as usize];
                            expected += f64::from(weight[((o * c_in + c) * size + ki) * size + kj])
                                * f64::from(value);
                        }
                    }
                }
            }
            let got = y[(o * images + image) * oh * ow + i * ow + j];
            assert!(
                (f64::from(got) - expected).abs() < tolerance,
                "k{size} s{stride}: out {o} image {image} ({i}, {j}): {got} vs {expected}"
            );
        }
    }

    /// A convolution `c` (BatchNorm `n`, the identity) with the given
    /// weight, loaded for `h x w` maps.
    fn conv_with(
        weight: &[f32],
        (c_in, c_out): (usize, usize),
        (h, w): (usize, usize),
        (size, stride, padding): (usize, usize, usize),
    ) -> Conv {
        let mut tensors = vec![("c.weight", vec![c_out, c_in, size, size], weight.to_vec())];
        let norm = bn("n", c_out);
        tensors.extend(
            norm.iter()
                .map(|(n, s, v)| (n.as_str(), s.clone(), v.clone())),
        );
        let f = file(&tensors);
        let mut params = Params::new(&f);
        Conv::load(
            &mut params,
            "c",
            "n",
            (size, stride, padding),
            (c_in, (h, w)),
            Split::ByChannels,
        )
        .unwrap()
    }

    /// 3x3, a pointwise 1x1 and a stride-1 3x3 on a map too small for
    /// Winograd tiles, over two images with a channel tail past the last
    /// whole block.
    #[test]
    fn convolutions_by_channel_chunks_match_the_definition() {
        let (c_in, c_out, images) = (3, 2 * CHANNEL_CHUNK + 5, 2);
        // 5x4: every group of six positions spans rows; 2x8: groups
        // within one row (padding at both ends) and across rows and images.
        let shapes = [(5, 4), (2, 8)].into_iter();
        let geometries = [(3, 2, 1), (1, 1, 0), (3, 1, 1)];
        for ((h, w), geometry) in
            shapes.flat_map(|shape| geometries.into_iter().map(move |g| (shape, g)))
        {
            let (size, _, _) = geometry;
            let x: Vec<f32> = (0..c_in * images * h * w)
                .map(|i| ((i * 29) % 31) as f32 / 8.0 - 1.9)
                .collect();
            let weight: Vec<f32> = (0..c_out * c_in * size * size)
                .map(|i| ((i * 13) % 19) as f32 / 9.0 - 1.0)
                .collect();
            let conv = conv_with(&weight, (c_in, c_out), (h, w), geometry);
            assert!(matches!(conv.filters, Filters::ByChannels(_)));
            check_against_definition(
                &conv,
                (&x, &weight),
                (c_in, c_out, images),
                (h, w),
                geometry,
                1e-4,
            );
        }
    }

    /// A stride-1 3x3 on 11x11 maps: one image's 9 F(4x4) tiles run on
    /// the packed element products, two images' 18 on faer's.
    #[test]
    fn winograd_on_few_tiles_matches_the_definition() {
        let (c_in, c_out, (h, w)) = (5, 2 * packed::BLOCK + 5, (11, 11));
        let weight: Vec<f32> = (0..c_out * c_in * 9)
            .map(|i| ((i * 13) % 19) as f32 / 9.0 - 1.0)
            .collect();
        let conv = conv_with(&weight, (c_in, c_out), (h, w), (3, 1, 1));
        let Method::Winograd(filters) = &conv.method else {
            panic!("a stride-1 3x3 convolution goes by Winograd");
        };
        assert_eq!(filters.variant, Variant::F4x4);
        assert!(matches!(
            filters.for_tiles(9),
            Some(ElementFilters::Packed(_))
        ));
        assert!(matches!(
            filters.for_tiles(18),
            Some(ElementFilters::Batched(_))
        ));
        for images in [1, 2] {
            let x: Vec<f32> = (0..c_in * images * h * w)
                .map(|i| ((i * 29) % 31) as f32 / 8.0 - 1.9)
                .collect();
            // F(4x4)'s transforms round more than a direct sum.
            check_against_definition(
                &conv,
                (&x, &weight),
                (c_in, c_out, images),
                (h, w),
                (3, 1, 1),
                2e-4,
            );
        }
    }
}
