//! One frame through the model: motion features batched over all objects,
//! appearance features per object (rayon over tracklets and detections
//! when there is network work to split), AutoSelect, the GNN over
//! tracklets and the graph's detections (the kept ones, or all of them
//! with births gating), then matching and its acceptance rule. All buffers live in a reusable
//! [`Workspace`], so repeated frames of the same size do not allocate. The
//! workspace also records how long each stage of the latest frame took.

use std::time::Instant;

use super::workspace::{with_scratch, ObjectScratch, ObjectShape};
use super::{Branch, Model, NetworkInputs, StageTimes, Workspace, BOX3D};
use crate::config::{Config, SelectionGates};
use crate::engine::gnn::{self, GEOMETRY_WIDTH};
use crate::engine::layers::grow;
use crate::engine::layers::pointnet::POINT_WIDTH;
use crate::engine::layers::resnet::IMAGE_CHANNELS;
use crate::engine::matching;
use crate::engine::parallel;
use crate::error::{Error, Result};

/// Copies the rows of `block` (`width` values each) into the columns
/// `start..start + width` of the rows of `rows`.
fn scatter_columns(block: &[f32], width: usize, rows: &mut [f32], start: usize) {
    let row_len = rows.len() / (block.len() / width).max(1);
    for (source, row) in block
        .chunks_exact(width)
        .zip(rows.chunks_exact_mut(row_len))
    {
        row[start..start + width].copy_from_slice(source);
    }
}

impl Model {
    /// Computes every output of the contract for one frame into `ws` (made
    /// by [`Model::workspace`] of this model), with the thresholds of
    /// `config` (usually [`Model::config`]).
    pub fn forward(
        &self,
        inputs: &NetworkInputs,
        config: &Config,
        ws: &mut Workspace,
    ) -> Result<()> {
        if ws.model != self.id {
            return Err(Error::input(
                "workspace",
                "belongs to another model (make one with Model::workspace)",
            ));
        }
        self.check_inputs(inputs)?;
        // Only the appearance networks have regions big enough to split; a
        // motion-only frame runs inline and would pay for waking a helper.
        if self.appearance3d.is_some() || self.appearance2d.is_some() {
            parallel::with_workers_awake(|| self.forward_checked(inputs, config, ws))
        } else {
            self.forward_checked(inputs, config, ws)
        }
    }

    /// [`Model::forward`] on inputs and a workspace it has checked.
    fn forward_checked(
        &self,
        inputs: &NetworkInputs,
        config: &Config,
        ws: &mut Workspace,
    ) -> Result<()> {
        let start = Instant::now();
        let (m, n, d) = (inputs.tracklets(), inputs.detections(), self.width);
        ws.tracklets = m;
        ws.detections = n;
        ws.width = d;
        grow(&mut ws.trk_features, m * d);
        grow(&mut ws.det_features, n * d);
        let shape = ObjectShape {
            points: inputs.num_points,
            crop_size: inputs.crop_size,
        };
        self.size_object_scratch(ws, shape, rayon::current_num_threads());
        self.prepare_threads(ws);
        self.motion_features(inputs, ws);
        self.image_features(inputs, ws);
        // A point network is far above the inline threshold for one object;
        // motion and images are done and cached tracklet features are copies.
        let network = parallel::INLINE_WORK;
        let points = self.appearance3d.is_some();
        let trk_work = if points && inputs.trk_appearance3d.is_none() {
            network
        } else {
            0
        };
        let det_work = if points { network } else { 0 };
        let slots = &ws.objects;
        parallel::for_each_chunk(&mut ws.trk_features[..m * d], d, trk_work, |i, row| {
            with_scratch(slots, |s| self.tracklet_features(inputs, i, s, row))
        });
        parallel::for_each_chunk(&mut ws.det_features[..n * d], d, det_work, |j, row| {
            with_scratch(slots, |s| self.detection_features(inputs, j, s, row))
        });

        let features_done = Instant::now();
        ws.scores.clear();
        ws.scores
            .extend(inputs.det_box3d.chunks_exact(BOX3D).map(|b| b[7]));
        self.selection.decide(
            &ws.trk_features[..m * d],
            &ws.det_features[..n * d],
            &ws.scores,
            d,
            config,
            &mut ws.decision,
        );
        let selection_done = Instant::now();
        let associated = self.associate(inputs, config, ws);
        ws.times = StageTimes {
            features: features_done - start,
            selection: selection_done - features_done,
            association: selection_done.elapsed(),
        };
        associated
    }

    fn associate(&self, inputs: &NetworkInputs, config: &Config, ws: &mut Workspace) -> Result<()> {
        let (m, n, d) = (ws.tracklets, ws.detections, self.width);
        // Buffers sized for all N detections in the graph, so that how
        // many are kept never makes one grow: a frame allocates nothing
        // once a frame with at least as many tracklets and detections has run.
        let births = config.selection_gates == SelectionGates::Births;
        ws.graph.clear();
        ws.graph.reserve(n);
        ws.graph
            .extend((0..n).filter(|&j| births || ws.decision.keep[j]));
        let nodes = ws.graph.len();
        grow(&mut ws.graph_features, n * d);
        grow(&mut ws.graph_affinity, m * n);
        self.gnn.reserve(&mut ws.gnn, m, n);
        let graph_features = &mut ws.graph_features[..nodes * d];
        for (row, &j) in graph_features.chunks_exact_mut(d).zip(&ws.graph) {
            row.copy_from_slice(&ws.det_features[j * d..(j + 1) * d]);
        }
        ws.edges.clear();
        ws.edges.resize(m * n, false);
        for i in 0..m {
            let last =
                &inputs.trk_box3d[(i * inputs.history + inputs.trk_len[i] - 1) * BOX3D..][..BOX3D];
            for &j in &ws.graph {
                let det = &inputs.det_box3d[j * BOX3D..(j + 1) * BOX3D];
                let (dx, dz) = (last[0] - det[0], last[2] - det[2]);
                ws.edges[i * n + j] = config
                    .edge_gate_m
                    .is_none_or(|gate| (dx * dx + dz * dz).sqrt() <= gate);
            }
        }
        ws.graph_edges.clear();
        ws.graph_edges.reserve(m * n);
        for i in 0..m {
            let row = &ws.edges[i * n..(i + 1) * n];
            ws.graph_edges.extend(ws.graph.iter().map(|&j| row[j]));
        }
        ws.has_geometry = self.gnn.uses_geometry();
        let graph_geometry = if ws.has_geometry {
            let all = grow(&mut ws.geometry, m * n * GEOMETRY_WIDTH);
            gnn::pair_geometry(
                inputs.trk_box3d,
                inputs.trk_len,
                inputs.history,
                inputs.det_box3d,
                all,
            );
            let graph = grow(&mut ws.graph_geometry, m * n * GEOMETRY_WIDTH);
            let mut k = 0;
            for i in 0..m {
                for &j in &ws.graph {
                    let from = (i * n + j) * GEOMETRY_WIDTH;
                    graph[k..k + GEOMETRY_WIDTH].copy_from_slice(&all[from..from + GEOMETRY_WIDTH]);
                    k += GEOMETRY_WIDTH;
                }
            }
            &graph[..k]
        } else {
            &[][..]
        };
        let graph_affinity = &mut ws.graph_affinity[..m * nodes];
        self.gnn.forward(
            &ws.trk_features[..m * d],
            &ws.graph_features[..nodes * d],
            &ws.graph_edges,
            graph_geometry,
            &mut ws.gnn,
            graph_affinity,
        )?;
        ws.affinity.clear();
        ws.affinity.resize(m * n, 0.0);
        for i in 0..m {
            for (k, &j) in ws.graph.iter().enumerate() {
                ws.affinity[i * n + j] = graph_affinity[i * nodes + k];
            }
        }

        ws.cost.clear();
        ws.cost.extend(ws.affinity.iter().map(|&a| f64::from(a)));
        matching::linear_sum_assignment_into(
            &ws.cost,
            m,
            n,
            true,
            &mut ws.assignment,
            &mut ws.assigned,
        )
        .map_err(|e| Error::Input {
            field: "affinity".to_string(),
            problem: e.to_string(),
        })?;
        ws.matches.clear();
        ws.matches
            .extend(ws.assigned.iter().copied().filter(|&(i, j)| {
                ws.edges[i * n + j] && ws.affinity[i * n + j] >= config.affinity_threshold
            }));
        Ok(())
    }

    /// The motion features of every object, written into the branches'
    /// columns: per branch one batched LSTM over all tracklets (packed by
    /// length) and one MLP product over all detections. The products are
    /// small, so they run on the calling thread.
    fn motion_features(&self, inputs: &NetworkInputs, ws: &mut Workspace) {
        let (m, n, d, h) = (ws.tracklets, ws.detections, self.width, inputs.history);
        for &(branch, start, width) in &self.layout {
            let (motion, trk_boxes, det_boxes) = match branch {
                Branch::Motion3d => (&self.motion3d, inputs.trk_box3d, inputs.det_box3d),
                Branch::Motion2d => (
                    &self.motion2d,
                    inputs.trk_box2d.unwrap_or_default(),
                    inputs.det_box2d.unwrap_or_default(),
                ),
                _ => continue,
            };
            let Some(motion) = motion else { continue };
            let w = motion.inputs;
            let s = &mut ws.motion;
            let features = grow(&mut s.features, m.max(n) * width);
            if m > 0 {
                let normalized = grow(&mut s.normalized, m * h * w);
                for (i, &len) in inputs.trk_len.iter().enumerate() {
                    let used = i * h * w..(i * h + len) * w;
                    motion
                        .norm
                        .apply(&trk_boxes[used.clone()], &mut normalized[used]);
                }
                let features = &mut features[..m * width];
                motion
                    .lstm
                    .forward(normalized, inputs.trk_len, h, &mut s.lstm, features);
                scatter_columns(features, width, &mut ws.trk_features[..m * d], start);
            }
            if n > 0 {
                let normalized = grow(&mut s.normalized, n * w);
                motion.norm.apply(&det_boxes[..n * w], normalized);
                let features = &mut features[..n * width];
                motion.mlp.forward(normalized, n, &mut s.mlp, features);
                scatter_columns(features, width, &mut ws.det_features[..n * d], start);
            }
        }
    }

    /// The image features of every uncached tracklet crop and every
    /// detection crop, written into the branch's columns: per side one
    /// ResNet pass over all its crops (which splits each layer over the
    /// pool itself) and one product of the head.
    fn image_features(&self, inputs: &NetworkInputs, ws: &mut Workspace) {
        let Some(branch) = &self.appearance2d else {
            return;
        };
        let Some(&(_, start, width)) = self
            .layout
            .iter()
            .find(|&&(b, _, _)| b == Branch::Appearance2d)
        else {
            return;
        };
        let (m, n, d, size) = (ws.tracklets, ws.detections, self.width, inputs.crop_size);
        let trk_crops = inputs
            .trk_crop
            .filter(|_| inputs.trk_appearance2d.is_none());
        let stride = IMAGE_CHANNELS * size * size;
        let s = &mut ws.images;
        for (crops, count, features) in [
            (trk_crops, m, &mut ws.trk_features[..m * d]),
            (inputs.det_crop, n, &mut ws.det_features[..n * d]),
        ] {
            let Some(crops) = crops else { continue };
            if count == 0 {
                continue;
            }
            // Normalised one batch at a time (the batches the backbone
            // runs anyway), so the copy never holds more than a batch.
            let (batch, outputs) = (branch.backbone.batch_limit(size), branch.backbone.outputs());
            let pooled = grow(&mut s.pooled, count * outputs);
            for (raw, pooled) in crops[..count * stride]
                .chunks(batch * stride)
                .zip(pooled.chunks_mut(batch * outputs))
            {
                let crops_in_batch = raw.len() / stride;
                let normalized = grow(&mut s.normalized, raw.len());
                for (raw, out) in raw
                    .chunks_exact(stride)
                    .zip(normalized.chunks_exact_mut(stride))
                {
                    branch.norm.apply_planes(raw, out);
                }
                branch
                    .backbone
                    .forward(normalized, crops_in_batch, size, &mut s.resnet, pooled);
            }
            let head = grow(&mut s.features, count * width);
            branch.fc.forward(pooled, count, head);
            scatter_columns(head, width, features, start);
        }
    }

    fn tracklet_features(
        &self,
        inputs: &NetworkInputs,
        i: usize,
        s: &mut ObjectScratch,
        row: &mut [f32],
    ) {
        for &(branch, start, width) in &self.layout {
            let out = &mut row[start..start + width];
            let cached = match branch {
                Branch::Appearance3d => inputs.trk_appearance3d,
                Branch::Appearance2d => inputs.trk_appearance2d,
                _ => None,
            };
            match branch {
                _ if cached.is_some() => {
                    let features = cached.unwrap_or_default();
                    out.copy_from_slice(&features[i * width..(i + 1) * width]);
                }
                // See `motion_features` and `image_features`.
                Branch::Motion3d | Branch::Motion2d | Branch::Appearance2d => {}
                Branch::Appearance3d => {
                    self.appearance3d(inputs.trk_points, inputs.num_points, i, s, out)
                }
            }
        }
    }

    fn detection_features(
        &self,
        inputs: &NetworkInputs,
        j: usize,
        s: &mut ObjectScratch,
        row: &mut [f32],
    ) {
        for &(branch, start, width) in &self.layout {
            let out = &mut row[start..start + width];
            match branch {
                // See `motion_features` and `image_features`.
                Branch::Motion3d | Branch::Motion2d | Branch::Appearance2d => {}
                Branch::Appearance3d => {
                    self.appearance3d(inputs.det_points, inputs.num_points, j, s, out)
                }
            }
        }
    }

    fn appearance3d(
        &self,
        points: Option<&[f32]>,
        p: usize,
        k: usize,
        s: &mut ObjectScratch,
        out: &mut [f32],
    ) {
        if let (Some(net), Some(points)) = (&self.appearance3d, points) {
            let stride = p * POINT_WIDTH;
            net.forward(&points[k * stride..(k + 1) * stride], &mut s.pointnet, out);
        }
    }
}
