//! GNN association (MODEL.md section 5): node updates with affinity-weighted
//! neighbour aggregation between tracklets and the graph's detections, and
//! the edge-regression MLP that turns node differences (and, in version 2,
//! the pair's geometric features `g_ij`) into affinities, layer after layer.
//! Widths may change between layers. The geometric features themselves are
//! computed once per frame by [`pair_geometry`].
//!
//! Only nodes with at least one edge take part: a node without edges
//! neither receives nor sends anything, and its affinities are zero, so
//! leaving it out changes no output. The contract's per-edge products are
//! regrouped by linearity into one product per layer over all nodes
//! (`self(h_u) + neighbor(sum_v A_uv (h_v - h_u))`, and the edge MLP's
//! first layer as `W h_i - W h_j`): six small products a layer, each
//! mostly call overhead at the shipped size, became three.

use crate::engine::activation;
use crate::engine::contract::{wrap_theta, Version, BOX3D, BOX3D_THETA};
use crate::engine::kernels;
use crate::engine::layers::{grow, Linear, Params};
use crate::engine::parallel;
use crate::error::{Error, Result};
use crate::limits;

/// Width of the geometric edge features `g_ij` (MODEL.md section 5, v2).
pub const GEOMETRY_WIDTH: usize = 10;

struct Layer {
    /// `[self | neighbor]`: `gnn.layers.{l}.self.weight` and
    /// `gnn.layers.{l}.neighbor.weight` side by side (`[out, 2 in]`) with
    /// the self bias, applied to a node's `[h_u ; sum_v A_uv (h_v - h_u)]`.
    node: Linear,
    /// The node columns of `gnn.edges.{l}.0`, applied to `h_i - h_j` as
    /// `W h_i - W h_j`.
    edge_hidden: Linear,
    /// The geometry columns of `gnn.edges.{l}.0` (`[hidden, 10]`, row-major)
    /// when the layer takes `[h_i - h_j ; g_ij]`.
    edge_geometry: Option<Vec<f32>>,
    /// `gnn.edges.{l}.2`, to one logit.
    edge_out: Linear,
}

pub struct Gnn {
    layers: Vec<Layer>,
}

/// Node and edge buffers of one frame.
#[derive(Default)]
pub struct GnnScratch {
    graph: Graph,
    /// Node features, then the next layer's: `[nodes, width]`.
    nodes: Vec<f32>,
    next: Vec<f32>,
    /// Each node's `[h_u ; sum_v A_uv (h_v - h_u)]`: `[nodes, 2 width]`.
    gathered: Vec<f32>,
    /// `W h` of the edge MLP's first layer: `[nodes, hidden]`.
    edge_nodes: Vec<f32>,
    /// The edges' geometric features, `[edges, 10]`.
    geometry: Vec<f32>,
    /// The edge MLP's bias plus its geometry columns applied to `g_ij`:
    /// `[edges, hidden]`.
    edge_offset: Vec<f32>,
    /// The current affinity of every edge.
    affinity: Vec<f32>,
}

impl Gnn {
    /// Loads every layer; a layer whose edge MLP has `D_l + 10` input
    /// columns takes geometric features, which a version-1 file may not use.
    pub fn load(params: &mut Params, inputs: usize, version: Version) -> Result<Self> {
        let mut layers: Vec<Layer> = Vec::new();
        while params.has(&format!("gnn.layers.{}.self.weight", layers.len())) {
            let l = layers.len();
            params.check_depth(&format!("gnn.layers.{l}"), l + 1, limits::MAX_GNN_LAYERS)?;
            let width = layers.last().map_or(inputs, |layer| layer.node.outputs());
            let own = Linear::load(params, &format!("gnn.layers.{l}.self"), Some(width), true)?;
            let neighbor = Linear::load(
                params,
                &format!("gnn.layers.{l}.neighbor"),
                Some(width),
                false,
            )?;
            if neighbor.outputs() != own.outputs() {
                return Err(Error::Shape {
                    origin: params.file().origin().to_string(),
                    tensor: format!("gnn.layers.{l}.neighbor.weight"),
                    found: vec![neighbor.outputs(), width],
                    expected: format!("[{}, {width}]", own.outputs()),
                });
            }
            let mut side_by_side = Vec::with_capacity(2 * own.weight().len());
            for (own_row, neighbor_row) in own
                .weight()
                .chunks_exact(width)
                .zip(neighbor.weight().chunks_exact(width))
            {
                side_by_side.extend_from_slice(own_row);
                side_by_side.extend_from_slice(neighbor_row);
            }
            let node = Linear::from_parts(side_by_side, own.bias().map(<[f32]>::to_vec), 2 * width);
            let (edge_hidden, edge_geometry) =
                load_edge_hidden(params, l, node.outputs(), version)?;
            let edge_out = Linear::load(
                params,
                &format!("gnn.edges.{l}.2"),
                Some(edge_hidden.outputs()),
                true,
            )?;
            if edge_out.outputs() != 1 {
                return Err(Error::Shape {
                    origin: params.file().origin().to_string(),
                    tensor: format!("gnn.edges.{l}.2.weight"),
                    found: vec![edge_out.outputs(), edge_hidden.outputs()],
                    expected: format!("[1, {}]", edge_hidden.outputs()),
                });
            }
            layers.push(Layer {
                node,
                edge_hidden,
                edge_geometry,
                edge_out,
            });
        }
        if layers.is_empty() {
            return Err(Error::MissingTensor {
                origin: params.file().origin().to_string(),
                tensor: "gnn.layers.0.self.weight".to_string(),
            });
        }
        Ok(Gnn { layers })
    }

    /// Node widths after each layer.
    pub fn widths(&self) -> Vec<usize> {
        self.layers.iter().map(|l| l.node.outputs()).collect()
    }

    /// Per layer: whether its edge MLP takes the geometric features.
    pub fn geometry_layers(&self) -> Vec<bool> {
        self.layers
            .iter()
            .map(|l| l.edge_geometry.is_some())
            .collect()
    }

    /// Whether any layer takes the geometric features.
    pub fn uses_geometry(&self) -> bool {
        self.layers.iter().any(|l| l.edge_geometry.is_some())
    }

    /// Node width at the input of layer `l` (`l` = the number of layers:
    /// the output).
    fn width_before(&self, l: usize) -> usize {
        match l {
            0 => self.layers[0].node.inputs() / 2,
            l => self.layers[l - 1].node.outputs(),
        }
    }

    /// Sizes `scratch` for up to `m` tracklet and `n` detection nodes in
    /// every layer, so that [`Gnn::forward`] on at most that many nodes
    /// does not allocate.
    pub fn reserve(&self, scratch: &mut GnnScratch, m: usize, n: usize) {
        let widest = (0..=self.layers.len())
            .map(|l| self.width_before(l))
            .max()
            .unwrap_or(0);
        let hidden = self
            .layers
            .iter()
            .map(|l| l.edge_hidden.outputs())
            .max()
            .unwrap_or(0);
        let (nodes, pairs) = (m + n, m * n);
        for (buf, len) in [
            (&mut scratch.nodes, nodes * widest),
            (&mut scratch.next, nodes * widest),
            (&mut scratch.gathered, nodes * 2 * widest),
            (&mut scratch.edge_nodes, nodes * hidden),
            (&mut scratch.geometry, pairs * GEOMETRY_WIDTH),
            (&mut scratch.edge_offset, pairs * hidden),
            (&mut scratch.affinity, pairs),
        ] {
            grow(buf, len);
        }
        let g = &mut scratch.graph;
        for (list, len) in [
            (&mut g.tracklets, m),
            (&mut g.detections, n),
            (&mut g.detection_node, n),
            (&mut g.pair, pairs),
            (&mut g.tracklet_runs, m + 1),
            (&mut g.detection_runs, n + 1),
            (&mut g.by_detection, pairs),
        ] {
            list.reserve(len.saturating_sub(list.len()));
        }
        g.edges.reserve(pairs.saturating_sub(g.edges.len()));
    }

    /// Runs all layers on `m` tracklet and `n` detection nodes (row-major
    /// features of width `inputs`). `edges` (`[m, n]`) says which pairs are
    /// joined; `geometry` (`[m, n, 10]`) holds `g_ij` when a layer uses it
    /// (may be empty otherwise); `affinity` (`[m, n]`) receives `A^L`, zero
    /// off the edges. Slices of other lengths are an error naming the
    /// argument.
    pub fn forward(
        &self,
        tracklets: &[f32],
        detections: &[f32],
        edges: &[bool],
        geometry: &[f32],
        scratch: &mut GnnScratch,
        affinity: &mut [f32],
    ) -> Result<()> {
        let inputs = self.width_before(0);
        let (m, n) = (tracklets.len() / inputs, detections.len() / inputs);
        let geometry_len = if self.uses_geometry() {
            m * n * GEOMETRY_WIDTH
        } else {
            geometry.len()
        };
        for (field, len, expected) in [
            ("tracklets", tracklets.len(), m * inputs),
            ("detections", detections.len(), n * inputs),
            ("edges", edges.len(), m * n),
            ("geometry", geometry.len(), geometry_len),
            ("affinity", affinity.len(), m * n),
        ] {
            if len != expected {
                return Err(Error::input(
                    format!("gnn.{field}"),
                    format!(
                        "{len} values, expected {expected} for {m} tracklets and {n} \
                         detections of width {inputs}"
                    ),
                ));
            }
        }
        affinity.fill(0.0);
        self.reserve(scratch, m, n);
        let GnnScratch {
            graph,
            nodes,
            next,
            gathered,
            edge_nodes,
            geometry: edge_geometry,
            edge_offset,
            affinity: edge_affinity,
        } = scratch;
        graph.build(edges, m, n);
        let (count, edge_count) = (graph.nodes(), graph.edges.len());
        if edge_count == 0 {
            return Ok(());
        }
        let rows = graph
            .tracklets
            .iter()
            .map(|&i| &tracklets[i * inputs..(i + 1) * inputs]);
        let rows = rows.chain(
            graph
                .detections
                .iter()
                .map(|&j| &detections[j * inputs..(j + 1) * inputs]),
        );
        for (node, row) in nodes.chunks_exact_mut(inputs).zip(rows) {
            node.copy_from_slice(row);
        }
        if self.uses_geometry() {
            for (row, &p) in edge_geometry
                .chunks_exact_mut(GEOMETRY_WIDTH)
                .zip(&graph.pair)
            {
                row.copy_from_slice(&geometry[p * GEOMETRY_WIDTH..(p + 1) * GEOMETRY_WIDTH]);
            }
        }
        let edge_geometry = &edge_geometry[..edge_count * GEOMETRY_WIDTH];
        let edge_affinity = &mut edge_affinity[..edge_count];
        edge_affinity.fill(1.0);
        for (l, layer) in self.layers.iter().enumerate() {
            let (from, to) = (self.width_before(l), layer.node.outputs());
            let gathered = &mut gathered[..count * 2 * from];
            graph.gather(&nodes[..count * from], from, edge_affinity, gathered);
            let updated = &mut next[..count * to];
            layer.node.forward(gathered, count, updated);
            kernels::relu(updated);
            std::mem::swap(nodes, next);

            let hidden = layer.edge_hidden.outputs();
            let projected = &mut edge_nodes[..count * hidden];
            kernels::linear(
                layer.edge_hidden.weight(),
                None,
                &nodes[..count * to],
                count,
                projected,
            );
            let offset = &mut edge_offset[..edge_count * hidden];
            match &layer.edge_geometry {
                Some(weight) => kernels::linear(
                    weight,
                    layer.edge_hidden.bias(),
                    edge_geometry,
                    edge_count,
                    offset,
                ),
                None => {
                    let bias = layer.edge_hidden.bias().unwrap_or(&[]);
                    for row in offset.chunks_exact_mut(hidden) {
                        row.copy_from_slice(bias);
                    }
                }
            }
            let head = EdgeHead {
                hidden: projected,
                offset,
                weight: layer.edge_out.weight(),
                bias: layer.edge_out.bias().map_or(0.0, |b| b[0]),
            };
            head.affinities(&graph.edges, edge_affinity);
        }
        for (&p, &a) in graph.pair.iter().zip(edge_affinity.iter()) {
            affinity[p] = a;
        }
        Ok(())
    }
}

/// The graph of one frame: the nodes with an edge and the edges between
/// them, listed from both ends. Tracklet nodes come first (`0..p`), then
/// detection nodes (`p..p + q`), each side in input order.
#[derive(Default)]
struct Graph {
    /// The input rows of the tracklet nodes.
    tracklets: Vec<usize>,
    /// The input rows of the detection nodes.
    detections: Vec<usize>,
    /// Detection `j`'s node (for the detections with an edge).
    detection_node: Vec<usize>,
    /// (tracklet node, detection node) of every edge, in row-major order
    /// of the input pairs: a tracklet's edges are a run, by detection.
    edges: Vec<(usize, usize)>,
    /// Each edge's position in the `[m, n]` pairs.
    pair: Vec<usize>,
    /// Where each tracklet node's run of `edges` starts, and its end.
    tracklet_runs: Vec<usize>,
    /// The edges by detection node, each run by tracklet.
    by_detection: Vec<usize>,
    /// Where each detection node's run of `by_detection` starts, and its end.
    detection_runs: Vec<usize>,
}

impl Graph {
    fn build(&mut self, edges: &[bool], m: usize, n: usize) {
        let row = |i: usize| &edges[i * n..(i + 1) * n];
        self.tracklets.clear();
        self.tracklets
            .extend((0..m).filter(|&i| row(i).contains(&true)));
        self.detections.clear();
        self.detections
            .extend((0..n).filter(|&j| (0..m).any(|i| edges[i * n + j])));
        let p = self.tracklets.len();
        self.detection_node.clear();
        self.detection_node.resize(n, 0);
        for (k, &j) in self.detections.iter().enumerate() {
            self.detection_node[j] = p + k;
        }
        self.edges.clear();
        self.pair.clear();
        self.tracklet_runs.clear();
        for (a, &i) in self.tracklets.iter().enumerate() {
            self.tracklet_runs.push(self.edges.len());
            for j in (0..n).filter(|&j| row(i)[j]) {
                self.edges.push((a, self.detection_node[j]));
                self.pair.push(i * n + j);
            }
        }
        self.tracklet_runs.push(self.edges.len());
        // A stable counting sort by detection node keeps each detection's
        // edges in tracklet order.
        let q = self.detections.len();
        self.detection_runs.clear();
        self.detection_runs.resize(q + 1, 0);
        for &(_, b) in &self.edges {
            self.detection_runs[b - p + 1] += 1;
        }
        for k in 0..q {
            self.detection_runs[k + 1] += self.detection_runs[k];
        }
        // Detection nodes' next free slot, kept where their input rows'
        // node numbers were (no longer needed).
        let next = &mut self.detection_node[..q];
        next.copy_from_slice(&self.detection_runs[..q]);
        self.by_detection.clear();
        self.by_detection.resize(self.edges.len(), 0);
        for (e, &(_, b)) in self.edges.iter().enumerate() {
            self.by_detection[next[b - p]] = e;
            next[b - p] += 1;
        }
    }

    fn nodes(&self) -> usize {
        self.tracklets.len() + self.detections.len()
    }

    /// Writes every node's `[h_u ; sum_v A_uv (h_v - h_u)]` (`2 width`
    /// values) into `gathered`, from the node features `h` and the edges'
    /// current affinities; the neighbours are summed in increasing order.
    /// Nodes are split over the pool when it pays, each with its own fixed
    /// order of sums.
    fn gather(&self, h: &[f32], width: usize, affinity: &[f32], gathered: &mut [f32]) {
        let p = self.tracklets.len();
        let work = self.edges.len() * width / self.nodes().max(1);
        parallel::for_each_chunk(gathered, 2 * width, work, |u, row| {
            let own = &h[u * width..(u + 1) * width];
            let (copy, sum) = row.split_at_mut(width);
            copy.copy_from_slice(own);
            sum.fill(0.0);
            let mut add = |v: usize, a: f32| {
                let theirs = &h[v * width..(v + 1) * width];
                for ((s, &t), &o) in sum.iter_mut().zip(theirs).zip(own) {
                    *s += a * (t - o);
                }
            };
            if u < p {
                let run = self.tracklet_runs[u]..self.tracklet_runs[u + 1];
                for (&(_, v), &a) in self.edges[run.clone()].iter().zip(&affinity[run]) {
                    add(v, a);
                }
            } else {
                let runs = &self.detection_runs;
                for &e in &self.by_detection[runs[u - p]..runs[u - p + 1]] {
                    add(self.edges[e].0, affinity[e]);
                }
            }
        });
    }
}

/// The edge MLP of one layer after its first product: `hidden` holds `W h`
/// for every node and `offset` the bias plus the geometry columns applied
/// to `g_ij` for every edge, so that an edge's hidden layer is
/// `ReLU(W h_i - W h_j + offset)`, then `weight` and `bias` to one logit.
struct EdgeHead<'a> {
    hidden: &'a [f32],
    offset: &'a [f32],
    weight: &'a [f32],
    bias: f32,
}

/// Edges per chunk of [`EdgeHead::affinities`]' parallel region.
const EDGES_PER_CHUNK: usize = 64;

impl EdgeHead<'_> {
    /// `sigmoid` of every edge's logit into `affinity`. The logit's sum
    /// runs in eight interleaved partial sums combined in a fixed tree,
    /// the same on every instruction set, so that it vectorises.
    fn affinities(&self, edges: &[(usize, usize)], affinity: &mut [f32]) {
        let width = self.weight.len();
        parallel::for_each_chunk(
            affinity,
            EDGES_PER_CHUNK,
            EDGES_PER_CHUNK * width,
            |c, chunk| {
                let first = c * EDGES_PER_CHUNK;
                activation::vectorized(
                    #[inline(always)]
                    || {
                        for (k, a) in chunk.iter_mut().enumerate() {
                            let e = first + k;
                            let (i, j) = edges[e];
                            *a = self.logit(
                                &self.hidden[i * width..(i + 1) * width],
                                &self.hidden[j * width..(j + 1) * width],
                                &self.offset[e * width..(e + 1) * width],
                            );
                        }
                    },
                );
                activation::sigmoid_in_place(chunk);
            },
        );
    }

    #[inline(always)]
    fn logit(&self, tracklet: &[f32], detection: &[f32], offset: &[f32]) -> f32 {
        const LANES: usize = 8;
        let mut partial = [0.0f32; LANES];
        let terms = tracklet
            .chunks(LANES)
            .zip(detection.chunks(LANES))
            .zip(offset.chunks(LANES))
            .zip(self.weight.chunks(LANES));
        for (((t, d), o), w) in terms {
            for lane in 0..t.len() {
                let pre = t[lane] - d[lane] + o[lane];
                partial[lane] += w[lane] * pre.max(0.0);
            }
        }
        let [a, b, c, d, e, f, g, h] = partial;
        self.bias + (((a + b) + (c + d)) + ((e + f) + (g + h)))
    }
}

/// `gnn.edges.{l}.0` of a layer whose nodes are `width` wide: either plain
/// (`[hidden, width]`) or, in version 2, with the geometry columns appended
/// (`[hidden, width + 10]`), which are split off.
fn load_edge_hidden(
    params: &mut Params,
    l: usize,
    width: usize,
    version: Version,
) -> Result<(Linear, Option<Vec<f32>>)> {
    let prefix = format!("gnn.edges.{l}.0");
    let name = format!("{prefix}.weight");
    let columns = params.file().shape(&name)?.get(1).copied().unwrap_or(0);
    if columns != width + GEOMETRY_WIDTH {
        return Linear::load(params, &prefix, Some(width), true).map(|linear| (linear, None));
    }
    if version < Version::V2 {
        return Err(Error::Shape {
            origin: params.file().origin().to_string(),
            tensor: name,
            found: params.file().shape(&format!("{prefix}.weight"))?.to_vec(),
            expected: format!(
                "[_, {width}] in a version-1 file ({} columns are version 2's geometric edge features)",
                width + GEOMETRY_WIDTH
            ),
        });
    }
    let full = Linear::load(params, &prefix, Some(width + GEOMETRY_WIDTH), true)?;
    let mut node = Vec::with_capacity(full.outputs() * width);
    let mut geometry = Vec::with_capacity(full.outputs() * GEOMETRY_WIDTH);
    for row in full.weight().chunks_exact(width + GEOMETRY_WIDTH) {
        node.extend_from_slice(&row[..width]);
        geometry.extend_from_slice(&row[width..]);
    }
    let bias = full.bias().map(<[f32]>::to_vec);
    Ok((Linear::from_parts(node, bias, width), Some(geometry)))
}

/// `g_ij` of MODEL.md section 5 for every tracklet `i` and detection `j`
/// into `out` (`[m, n, 10]`), from the raw f32 boxes with wrapped thetas.
/// Only rows `T_i - 1` and `T_i - 2` (when `T_i >= 2`) of a history are read.
pub fn pair_geometry(
    trk_box3d: &[f32],
    trk_len: &[usize],
    history: usize,
    det_box3d: &[f32],
    out: &mut [f32],
) {
    let n = det_box3d.len() / BOX3D;
    for (i, &t) in trk_len.iter().enumerate() {
        let row = |r: usize| &trk_box3d[(i * history + r) * BOX3D..][..BOX3D];
        let last = row(t - 1);
        // Constant-velocity prediction; without a previous box, the last one.
        let (px, pz) = if t >= 2 {
            let prev = row(t - 2);
            (2.0 * last[0] - prev[0], 2.0 * last[2] - prev[2])
        } else {
            (last[0], last[2])
        };
        let last_theta = wrap_theta(last[BOX3D_THETA]);
        for (j, d) in det_box3d.chunks_exact(BOX3D).enumerate() {
            let (dx, dz) = (d[0] - last[0], d[2] - last[2]);
            let (qx, qz) = (d[0] - px, d[2] - pz);
            let dtheta = wrap_theta(d[BOX3D_THETA]) - last_theta;
            let g = &mut out[(i * n + j) * GEOMETRY_WIDTH..][..GEOMETRY_WIDTH];
            g.copy_from_slice(&[
                dx / 2.0,
                dz / 2.0,
                (dx * dx + dz * dz).sqrt() / 2.0,
                qx / 2.0,
                qz / 2.0,
                (qx * qx + qz * qz).sqrt() / 2.0,
                d[3] - last[3],
                d[4] - last[4],
                d[5] - last[5],
                1.0 - (2.0 * dtheta).cos(),
            ]);
        }
    }
}
