//! GNN association (MODEL.md section 5): node updates with affinity-weighted
//! neighbour aggregation between tracklets and the graph's detections, and
//! the edge-regression MLP that turns node differences (and, in version 2,
//! the pair's geometric features `g_ij`) into affinities, layer after layer.
//! Widths may change between layers. The geometric features themselves are
//! computed once per frame by [`pair_geometry`].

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
    /// `gnn.layers.{l}.self`, with bias.
    own: Linear,
    /// `gnn.layers.{l}.neighbor`, without bias.
    neighbor: Linear,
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
    trk: Vec<f32>,
    det: Vec<f32>,
    trk_next: Vec<f32>,
    det_next: Vec<f32>,
    trk_neighbor: Vec<f32>,
    det_neighbor: Vec<f32>,
    trk_edge: Vec<f32>,
    det_edge: Vec<f32>,
}

impl Gnn {
    /// Loads every layer; a layer whose edge MLP has `D_l + 10` input
    /// columns takes geometric features, which a version-1 file may not use.
    pub fn load(params: &mut Params, inputs: usize, version: Version) -> Result<Self> {
        let mut layers: Vec<Layer> = Vec::new();
        while params.has(&format!("gnn.layers.{}.self.weight", layers.len())) {
            let l = layers.len();
            params.check_depth(&format!("gnn.layers.{l}"), l + 1, limits::MAX_GNN_LAYERS)?;
            let width = layers.last().map_or(inputs, |layer| layer.own.outputs());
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
            let (edge_hidden, edge_geometry) = load_edge_hidden(params, l, own.outputs(), version)?;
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
                own,
                neighbor,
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
        self.layers.iter().map(|l| l.own.outputs()).collect()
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

    /// Sizes `scratch` for up to `m` tracklet and `n` detection nodes in
    /// every layer, so that [`Gnn::forward`] on at most that many nodes
    /// does not allocate.
    pub fn reserve(&self, scratch: &mut GnnScratch, m: usize, n: usize) {
        let widest = self
            .layers
            .iter()
            .map(|l| l.own.inputs().max(l.own.outputs()))
            .max()
            .unwrap_or(0);
        let hidden = self
            .layers
            .iter()
            .map(|l| l.edge_hidden.outputs())
            .max()
            .unwrap_or(0);
        for (buf, rows, width) in [
            (&mut scratch.trk, m, widest),
            (&mut scratch.det, n, widest),
            (&mut scratch.trk_next, m, widest),
            (&mut scratch.det_next, n, widest),
            (&mut scratch.trk_neighbor, m, widest),
            (&mut scratch.det_neighbor, n, widest),
            (&mut scratch.trk_edge, m, hidden),
            (&mut scratch.det_edge, n, hidden),
        ] {
            grow(buf, rows * width);
        }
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
        let inputs = self.layers[0].own.inputs();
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
        for (a, &e) in affinity.iter_mut().zip(edges) {
            *a = if e { 1.0 } else { 0.0 };
        }
        if m == 0 && n == 0 {
            return Ok(());
        }
        let GnnScratch {
            trk,
            det,
            trk_next,
            det_next,
            trk_neighbor,
            det_neighbor,
            trk_edge,
            det_edge,
        } = scratch;
        grow(trk, m * inputs).copy_from_slice(tracklets);
        grow(det, n * inputs).copy_from_slice(detections);
        for layer in &self.layers {
            let (from, to) = (layer.own.inputs(), layer.own.outputs());
            let trk_new = grow(trk_next, m * to);
            let det_new = grow(det_next, n * to);
            let trk_proj = grow(trk_neighbor, m * to);
            let det_proj = grow(det_neighbor, n * to);
            layer.own.forward(&trk[..m * from], m, trk_new);
            layer.own.forward(&det[..n * from], n, det_new);
            layer.neighbor.forward(&trk[..m * from], m, trk_proj);
            layer.neighbor.forward(&det[..n * from], n, det_proj);
            let weights = &*affinity;
            aggregate(trk_new, trk_proj, det_proj, to, |i, j| {
                edges[i * n + j].then(|| weights[i * n + j])
            });
            aggregate(det_new, det_proj, trk_proj, to, |j, i| {
                edges[i * n + j].then(|| weights[i * n + j])
            });
            std::mem::swap(trk, trk_next);
            std::mem::swap(det, det_next);
            if m > 0 && n > 0 {
                let hidden = layer.edge_hidden.outputs();
                let trk_q = grow(trk_edge, m * hidden);
                let det_q = grow(det_edge, n * hidden);
                // edge(h_i - h_j) starts with W h_i - W h_j + b (linearity).
                kernels::linear(layer.edge_hidden.weight(), None, &trk[..m * to], m, trk_q);
                kernels::linear(layer.edge_hidden.weight(), None, &det[..n * to], n, det_q);
                let (trk_q, det_q) = (&*trk_q, &*det_q);
                let bias = layer.edge_hidden.bias().unwrap_or(&[]);
                let out_weight = layer.edge_out.weight();
                let out_bias = layer.edge_out.bias().map_or(0.0, |b| b[0]);
                let geo_weight = layer.edge_geometry.as_deref();
                parallel::for_each_chunk(affinity, n, n * hidden, |i, row| {
                    let qi = &trk_q[i * hidden..(i + 1) * hidden];
                    for (j, a) in row.iter_mut().enumerate() {
                        if !edges[i * n + j] {
                            *a = 0.0;
                            continue;
                        }
                        let qj = &det_q[j * hidden..(j + 1) * hidden];
                        let g = geo_weight.map(|w| {
                            let start = (i * n + j) * GEOMETRY_WIDTH;
                            (w, &geometry[start..start + GEOMETRY_WIDTH])
                        });
                        let mut logit = out_bias;
                        for k in 0..hidden {
                            let mut pre = qi[k] - qj[k] + bias[k];
                            if let Some((w, g)) = g {
                                let w = &w[k * GEOMETRY_WIDTH..(k + 1) * GEOMETRY_WIDTH];
                                pre += w.iter().zip(g).map(|(w, g)| w * g).sum::<f32>();
                            }
                            logit += out_weight[k] * pre.max(0.0);
                        }
                        *a = activation::sigmoid(logit);
                    }
                });
            }
        }
        Ok(())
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

/// `node_u = ReLU(node_u + sum_v A_uv * (proj_other_v - proj_own_u))` over
/// the neighbours `v` of each node `u`, in increasing `v`; `weight(u, v)`
/// gives `A_uv` on edges and `None` off them. Nodes update in parallel
/// (when worth it), each with its own fixed order of sums.
fn aggregate(
    nodes: &mut [f32],
    own: &[f32],
    other: &[f32],
    width: usize,
    weight: impl Fn(usize, usize) -> Option<f32> + Sync,
) {
    let others = other.len() / width;
    parallel::for_each_chunk(nodes, width, others * width, |u, node| {
        let mine = &own[u * width..(u + 1) * width];
        for v in 0..others {
            if let Some(a) = weight(u, v) {
                let theirs = &other[v * width..(v + 1) * width];
                for k in 0..width {
                    node[k] += a * (theirs[k] - mine[k]);
                }
            }
        }
        kernels::relu(node);
    });
}
