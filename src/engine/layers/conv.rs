//! One convolution of a ResNet with its BatchNorm folded in, and how it
//! computes: the stride-1 3x3 ones by Winograd (split over the pool by
//! tile element), the others by im2col and a product on `engine::packed`
//! (the stem in fixed chunks of output positions, the rest in fixed chunks
//! of output channels). Which path runs depends on the convolution and the
//! batch's tile count, never on the thread count.

use super::{grow, Linear, Params};
use crate::engine::im2col::{self, PaddedLayout};
use crate::engine::kernels::{Planes, Window};
use crate::engine::packed::{self, PackedFilters, Patches};
use crate::engine::parallel;
use crate::engine::winograd::{TileGrid, Variant};
use crate::error::Result;
use faer::MatMut;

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
    /// maps (4 tiles and 1) the products would be mostly padding. (F(2x2)
    /// gives a lone 6x6 map 9 tiles, 1.7x fewer multiply-add slots than
    /// im2col for 1.8x the filters; tried on packed products, a lone
    /// crop's layer 3 took 7.13 against 7.47 ms at one thread and 4.25
    /// against 4.16 at two, the whole crop no faster.)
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
pub(super) enum Split {
    /// In chunks of [`POSITION_CHUNK`] output positions, each task packing
    /// its own im2col groups and running every output channel on them:
    /// the stem, whose whole-batch im2col (1 MB a crop) would not stay in
    /// cache and whose 64 output channels make two channel chunks only, so
    /// a lone crop's stem runs on the whole pool too.
    ByPositions,
    /// In chunks of [`CHANNEL_CHUNK`] output channels over the whole
    /// batch's packed im2col: every other convolution.
    ByChannels,
}

/// What gathering one value into a padded plane or an im2col group costs
/// in `parallel`'s units of work (multiply-adds): measured, a lone crop's
/// layer-3 padding and layer-4 im2col ran 9 and 40 us inline, 4-5x their
/// counts of values in multiply-adds. Counted as one, those regions stayed
/// on the calling thread long enough for the idle worker to fall asleep
/// and be woken again by the next region.
const COPY_WORK: usize = 4;

/// Output positions per task of a [`Split::ByPositions`] convolution
/// (a lone 84x84 crop's stem has 1,764: ten tasks). Fixed, so the tasks
/// do not depend on the thread count; a position's sums never depend on
/// the task it is in.
const POSITION_CHUNK: usize = 32 * packed::ROW;

/// A convolution with its BatchNorm folded in.
pub(super) struct Conv {
    /// `[c_out, c_in * k * k]` with the folded bias.
    filters: PackedFilters,
    split: Split,
    method: Method,
    channels: usize,
    size: usize,
    stride: usize,
    padding: usize,
}

/// Buffers of a convolution besides its input and output.
#[derive(Default)]
pub(super) struct ConvScratch {
    /// Winograd input tiles.
    tiles: Vec<f32>,
    /// Zero-padded input planes (Winograd's, or those im2col reads).
    padded: Vec<f32>,
    /// Winograd products.
    products: Vec<f32>,
    /// im2col groups (or input planes, or Winograd tiles) packed for
    /// [`PackedFilters::product`].
    packed: Vec<f32>,
}

impl Conv {
    /// Loads `{name}.weight` (`[out, in, k, k]`, no bias, as torchvision)
    /// and folds the BatchNorm at `{norm}`.
    pub(super) fn load(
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
        Ok(Conv {
            filters: PackedFilters::new(kernel.weight(), kernel.bias(), outputs),
            split,
            method,
            channels,
            size,
            stride,
            padding,
        })
    }

    pub(super) fn outputs(&self) -> usize {
        self.filters.outputs()
    }

    /// Input channels.
    pub(super) fn channels(&self) -> usize {
        self.channels
    }

    /// The output map size for an `h x w` input.
    pub(super) fn output_size(&self, (h, w): (usize, usize)) -> (usize, usize) {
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
    pub(super) fn floats_per_image(&self, (h, w): (usize, usize)) -> (usize, (usize, usize)) {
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
    pub(super) fn forward(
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
            None => {
                let k = window.patch_len();
                let group_len = k * packed::ROW;
                let groups = positions.div_ceil(packed::ROW);
                let packed = grow(&mut scratch.packed, groups * group_len);
                let filters = &self.filters;
                let pointwise = self.size == 1 && self.stride == 1 && self.padding == 0;
                let channel_major = planes == Planes::channel_major(planes.images, h * w);
                // im2col reads a zero-padded copy, without bounds tests;
                // channel-major planes without padding are their own (a
                // strided 1x1 reads a quarter of them, not worth a copy).
                let (padded, layout): (&[f32], _) = if self.padding == 0 && channel_major {
                    (x, PaddedLayout::plain(window))
                } else {
                    let layout = PaddedLayout::split(window);
                    let channel_len = planes.images * layout.plane_len();
                    let padded = grow(&mut scratch.padded, self.channels * channel_len);
                    let work = channel_len * COPY_WORK;
                    parallel::for_each_chunk(padded, channel_len, work, |c, out| {
                        im2col::pad_channel(x, window, planes, c, out)
                    });
                    (&*padded, layout)
                };
                let images = planes.images;
                let patches = |first_group| {
                    (self.padding > 0).then_some(Patches {
                        window,
                        images,
                        out: (oh, ow),
                        first_group,
                    })
                };
                match self.split {
                    Split::ByPositions => {
                        let matrix =
                            MatMut::from_column_major_slice_mut(y, positions, self.outputs());
                        let chunk_groups = POSITION_CHUNK / packed::ROW;
                        let work = POSITION_CHUNK * k * self.outputs();
                        parallel::for_each_chunk_with_rows(
                            packed,
                            chunk_groups * group_len,
                            matrix,
                            POSITION_CHUNK,
                            work,
                            |task, packed, rows| {
                                for (g, out) in packed.chunks_exact_mut(group_len).enumerate() {
                                    let group = task * chunk_groups + g;
                                    im2col::im2col_group(
                                        padded,
                                        (window, layout),
                                        images,
                                        (oh, ow),
                                        group,
                                        out,
                                    );
                                }
                                let first_group = task * chunk_groups;
                                filters.product_into(0, (packed, patches(first_group)), rows);
                            },
                        );
                    }
                    Split::ByChannels => {
                        let work = group_len * COPY_WORK;
                        if pointwise && channel_major {
                            parallel::for_each_chunk(packed, group_len, work, |group, out| {
                                packed::pack_group(x, positions, positions, group, out)
                            });
                        } else {
                            parallel::for_each_chunk(packed, group_len, work, |group, out| {
                                let geometry = (window, layout);
                                im2col::im2col_group(padded, geometry, images, (oh, ow), group, out)
                            });
                        }
                        let packed = &*packed;
                        let chunk = CHANNEL_CHUNK * positions;
                        parallel::for_each_chunk(y, chunk, chunk * k, |i, y| {
                            filters.product(i * CHANNEL_CHUNK, (packed, patches(0)), positions, y)
                        });
                    }
                }
            }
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
        let tiles = grow(&mut scratch.tiles, c_in * per_channel);
        let products = grow(&mut scratch.products, c_out * per_channel);
        debug_assert_eq!(planes, Planes::channel_major(planes.images, h * w));
        let plane = planes.images * h * w;
        // Transforms cost ~10 operations per value; products `c_in` per value.
        // A channel's padded copy is read only by its own input transform.
        let work = padded_len + 10 * per_channel;
        parallel::for_each_chunk_pair(
            (padded, padded_len),
            (tiles, per_channel),
            work,
            |c, padded, out| {
                grid.pad(&x[c * plane..(c + 1) * plane], padded);
                variant.input_channel(padded, grid, out)
            },
        );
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
                // Each task packs its element's tiles and runs its product
                // on them while they are in cache.
                let work = block * c_in;
                parallel::for_each_chunk_pair(
                    (packed, per_element),
                    (products, block),
                    work,
                    |element, packed, out| {
                        for (group, out) in packed.chunks_exact_mut(group_len).enumerate() {
                            packed::pack_group(&tiles[element * t..], elements * t, t, group, out);
                        }
                        filters[element].product(0, (packed, None), t, out)
                    },
                );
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::layers::test_support::{file, identity_batch_norm as bn};
    use crate::engine::layers::Params;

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

    /// [`check_against_definition`] on a batch of one image and of two.
    fn check_one_and_two_images(
        conv: &Conv,
        weight: &[f32],
        (c_in, c_out): (usize, usize),
        (h, w): (usize, usize),
        geometry: (usize, usize, usize),
        tolerance: f64,
    ) {
        for images in [1, 2] {
            let x = test_values(c_in * images * h * w, (29, 31, 8.0, 1.9));
            let shape = (c_in, c_out, images);
            check_against_definition(conv, (&x, weight), shape, (h, w), geometry, tolerance);
        }
    }

    /// `len` deterministic values `((i * a) % b) / d - shift`, a few
    /// distinct ones of both signs.
    fn test_values(len: usize, (a, b, d, shift): (usize, usize, f32, f32)) -> Vec<f32> {
        (0..len).map(|i| ((i * a) % b) as f32 / d - shift).collect()
    }

    /// A convolution `c` (BatchNorm `n`, the identity) with the given
    /// weight, loaded for `h x w` maps.
    fn conv_with(
        weight: &[f32],
        (c_in, c_out): (usize, usize),
        (h, w): (usize, usize),
        (size, stride, padding): (usize, usize, usize),
        split: Split,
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
            split,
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
        let geometries = [(3, 2, 1), (1, 1, 0), (1, 2, 0), (3, 1, 1)];
        for ((h, w), geometry) in
            shapes.flat_map(|shape| geometries.into_iter().map(move |g| (shape, g)))
        {
            let (size, _, _) = geometry;
            let x = test_values(c_in * images * h * w, (29, 31, 8.0, 1.9));
            let weight = test_values(c_out * c_in * size * size, (13, 19, 9.0, 1.0));
            let conv = conv_with(&weight, (c_in, c_out), (h, w), geometry, Split::ByChannels);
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

    /// A stem-like 7x7/2 and a 3x3/2 by chunks of positions: one image of
    /// 15x15 outputs (225 positions: a whole chunk and a tail) and two
    /// (three chunks, the middle one across both images), with a channel
    /// tail past the last whole block.
    #[test]
    fn convolutions_by_position_chunks_match_the_definition() {
        let (c_in, c_out, (h, w)) = (3, 2 * packed::BLOCK + 5, (30, 30));
        const { assert!(15 * 15 > POSITION_CHUNK && 15 * 15 < 2 * POSITION_CHUNK) };
        for geometry in [(7, 2, 3), (3, 2, 1)] {
            let (size, _, _) = geometry;
            let weight = test_values(c_out * c_in * size * size, (13, 19, 9.0, 1.0));
            let conv = conv_with(&weight, (c_in, c_out), (h, w), geometry, Split::ByPositions);
            check_one_and_two_images(&conv, &weight, (c_in, c_out), (h, w), geometry, 1e-4);
        }
    }

    /// A lone crop's layer-3 shapes by im2col (too few Winograd tiles):
    /// stride 1 on 6x6 maps and stride 2 from 11x11, one to three images,
    /// whose first and last output rows' groups leave out the kernel row
    /// that reads only padding.
    #[test]
    fn edge_rows_without_their_padding_match_the_definition() {
        let (c_in, c_out) = (4, CHANNEL_CHUNK + 5);
        for ((h, w), geometry) in [((6, 6), (3, 1, 1)), ((11, 11), (3, 2, 1))] {
            let weight = test_values(c_out * c_in * 9, (13, 19, 9.0, 1.0));
            let conv = conv_with(&weight, (c_in, c_out), (h, w), geometry, Split::ByChannels);
            for images in [1, 2, 3] {
                let x = test_values(c_in * images * h * w, (29, 31, 8.0, 1.9));
                let shape = (c_in, c_out, images);
                check_against_definition(&conv, (&x, &weight), shape, (h, w), geometry, 1e-4);
            }
        }
    }

    /// A stride-1 3x3 on 11x11 maps: one image's 9 F(4x4) tiles run on
    /// the packed element products, two images' 18 on faer's.
    #[test]
    fn winograd_on_few_tiles_matches_the_definition() {
        let (c_in, c_out, (h, w)) = (5, 2 * packed::BLOCK + 5, (11, 11));
        let weight = test_values(c_out * c_in * 9, (13, 19, 9.0, 1.0));
        let conv = conv_with(&weight, (c_in, c_out), (h, w), (3, 1, 1), Split::ByChannels);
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
        // F(4x4)'s transforms round more than a direct sum.
        check_one_and_two_images(&conv, &weight, (c_in, c_out), (h, w), (3, 1, 1), 2e-4);
    }
}
