//! The reusable buffers of [`Model::forward`] and the outputs of the latest
//! frame. A workspace belongs to the model that made it and is sized from
//! that model's layer widths and the frame shapes (history, points, crop
//! size) when it is made, so no frame of those shapes allocates for the
//! per-object networks; buffers that scale with the object counts grow to
//! the largest frame seen and are then reused.

use std::sync::Mutex;
use std::time::Duration;

use super::Model;
use crate::config::Config;
use crate::engine::gnn::{GnnScratch, GEOMETRY_WIDTH};
use crate::engine::kernels;
use crate::engine::layers::lstm::LstmScratch;
use crate::engine::layers::pointnet::PointNetScratch;
use crate::engine::layers::resnet::ResNetScratch;
use crate::engine::layers::MlpScratch;
use crate::engine::matching;
use crate::engine::selection::Decision;

/// Wall-clock durations of the stages of one frame (outputs for profiling;
/// never compared by tests).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Per-object features (the branches' networks).
    pub features: Duration,
    /// AutoSelect.
    pub selection: Duration,
    /// Gate, GNN and matching.
    pub association: Duration,
}

/// Per-object buffers, one set per worker thread.
#[derive(Default)]
pub(super) struct ObjectScratch {
    pub(super) pointnet: PointNetScratch,
}

/// Buffers of the image branch, which runs batched over a side's crops
/// (they grow with the crop count, as the other per-frame buffers do).
#[derive(Default)]
pub(super) struct ImageScratch {
    pub(super) normalized: Vec<f32>,
    pub(super) resnet: ResNetScratch,
    pub(super) pooled: Vec<f32>,
    pub(super) features: Vec<f32>,
}

/// Buffers of the motion branches, which run batched over all objects.
#[derive(Default)]
pub(super) struct MotionScratch {
    pub(super) normalized: Vec<f32>,
    pub(super) lstm: LstmScratch,
    pub(super) mlp: MlpScratch,
    pub(super) features: Vec<f32>,
}

/// Reusable buffers and the outputs of the latest frame.
/// Made by [`Model::workspace`] and used only with that model.
#[derive(Default)]
pub struct Workspace {
    pub(super) objects: Vec<Mutex<ObjectScratch>>,
    pub(super) motion: MotionScratch,
    pub(super) images: ImageScratch,
    pub(super) gnn: GnnScratch,
    pub(super) scores: Vec<f32>,
    /// Indices of the detections that are graph nodes.
    pub(super) graph: Vec<usize>,
    pub(super) graph_features: Vec<f32>,
    pub(super) graph_edges: Vec<bool>,
    pub(super) graph_geometry: Vec<f32>,
    pub(super) graph_affinity: Vec<f32>,
    /// `g_ij` of every pair `[M, N, 10]`, when the GNN uses it.
    pub(super) geometry: Vec<f32>,
    pub(super) has_geometry: bool,
    pub(super) cost: Vec<f64>,
    pub(super) tracklets: usize,
    pub(super) detections: usize,
    pub(super) trk_features: Vec<f32>,
    pub(super) det_features: Vec<f32>,
    pub(super) decision: Decision,
    pub(super) edges: Vec<bool>,
    pub(super) affinity: Vec<f32>,
    pub(super) matches: Vec<(usize, usize)>,
    pub(super) assignment: matching::AssignmentWorkspace,
    pub(super) assigned: Vec<(usize, usize)>,
    pub(super) width: usize,
    pub(super) times: StageTimes,
    /// The shapes every scratch slot is sized for.
    pub(super) sized_for: Option<ObjectShape>,
    /// The pool size whose threads have taken faer's packing buffer.
    pub(super) prepared_threads: usize,
    /// The [`Model::id`] of the model that made it: buffers sized for one
    /// model would silently regrow under another.
    pub(super) model: u64,
}

impl Workspace {
    /// M of the latest frame.
    pub fn tracklets(&self) -> usize {
        self.tracklets
    }

    /// N of the latest frame.
    pub fn detections(&self) -> usize {
        self.detections
    }

    /// Fused tracklet features `[M, D]`.
    pub fn trk_features(&self) -> &[f32] {
        &self.trk_features[..self.tracklets * self.width]
    }

    /// Fused detection features `[N, D]`.
    pub fn det_features(&self) -> &[f32] {
        &self.det_features[..self.detections * self.width]
    }

    /// tau (frame-level selection only).
    pub fn tau(&self) -> Option<f32> {
        self.decision.tau
    }

    /// lambda per detection (instance-level selection only, else empty).
    pub fn lambda(&self) -> &[f32] {
        &self.decision.lambda
    }

    pub fn keep(&self) -> &[bool] {
        &self.decision.keep
    }

    /// Which tracklet/detection pairs are GNN edges, `[M, N]`.
    pub fn edges(&self) -> &[bool] {
        &self.edges[..self.tracklets * self.detections]
    }

    /// The geometric edge features `g_ij` of every pair, `[M, N, 10]`, when
    /// the model's GNN uses them (version 2), else `None`.
    pub fn geometry(&self) -> Option<&[f32]> {
        self.has_geometry
            .then(|| &self.geometry[..self.tracklets * self.detections * GEOMETRY_WIDTH])
    }

    /// `A^L`, `[M, N]`: zero for detections outside the graph and non-edges.
    pub fn affinity(&self) -> &[f32] {
        &self.affinity[..self.tracklets * self.detections]
    }

    /// Accepted `(tracklet, detection)` pairs, sorted by tracklet; detection
    /// indices count all N detections.
    pub fn matches(&self) -> &[(usize, usize)] {
        &self.matches
    }

    /// How long each stage of the latest frame took.
    pub fn times(&self) -> StageTimes {
        self.times
    }
}

/// Runs `work` with the calling worker's scratch. Each worker holds its slot
/// only while computing one object and spawns no rayon work meanwhile, so the
/// locks are uncontended; the lock makes sharing safe should a caller's pool
/// be larger than the slot count.
pub(super) fn with_scratch<R>(
    slots: &[Mutex<ObjectScratch>],
    work: impl FnOnce(&mut ObjectScratch) -> R,
) -> R {
    let slot = rayon::current_thread_index().unwrap_or(0) % slots.len();
    let mut guard = slots[slot]
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    work(&mut guard)
}

/// The frame shapes a workspace's per-object buffers are sized for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct ObjectShape {
    pub(super) points: usize,
    pub(super) crop_size: usize,
}

impl Model {
    /// A workspace for this model's frames at the shapes of its own
    /// [`Model::config`]; it is refused by any other model.
    pub fn workspace(&self) -> Workspace {
        self.workspace_for(self.config())
    }

    /// A workspace for frames of `config`'s shapes (`num_points`,
    /// `crop_size`), e.g. a tracker's config with overrides; frames of other
    /// shapes still run, resizing the buffers once.
    pub fn workspace_for(&self, config: &Config) -> Workspace {
        let mut ws = Workspace {
            model: self.id,
            ..Workspace::default()
        };
        let shape = ObjectShape {
            points: config.num_points,
            crop_size: config.crop_size,
        };
        // Inside a pool, its size; outside, one slot for now: asking for
        // the global pool's size would start that pool, which an embedder
        // running on a pool of its own never asked for.
        let threads = rayon::current_thread_index().map_or(1, |_| rayon::current_num_threads());
        self.size_object_scratch(&mut ws, shape, threads);
        ws
    }

    /// Sizes one scratch slot per thread (`threads`, the size of the pool
    /// the objects run on) for objects of `shape`, from the layers' widths
    /// alone (no network runs), unless they already are; which worker
    /// computes which object then never makes a buffer grow.
    pub(super) fn size_object_scratch(
        &self,
        ws: &mut Workspace,
        shape: ObjectShape,
        threads: usize,
    ) {
        let threads = threads.max(1);
        if ws.sized_for == Some(shape) && ws.objects.len() >= threads {
            return;
        }
        if ws.objects.len() < threads {
            ws.objects.resize_with(threads, Default::default);
        }
        for slot in &mut ws.objects {
            let s = slot
                .get_mut()
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            if let Some(net) = &self.appearance3d {
                net.reserve(&mut s.pointnet);
            }
        }
        ws.sized_for = Some(shape);
    }

    /// Makes every thread of the current pool take faer's thread-local
    /// packing buffer (sized by faer from the cache, on a thread's first
    /// product above its small-matrix threshold) before the first frame's
    /// networks run, so that allocation is not left to whichever frame a
    /// thread first works on.
    pub(super) fn prepare_threads(&self, ws: &mut Workspace) {
        let threads = rayon::current_num_threads();
        if ws.prepared_threads != threads
            && (self.appearance3d.is_some() || self.appearance2d.is_some())
        {
            rayon::broadcast(|_| kernels::prepare_thread());
        }
        ws.prepared_threads = threads;
    }
}

#[cfg(test)]
mod tests {
    use crate::engine::model::Model;
    use crate::engine::synthetic::{model_bytes, Spec, SyntheticFrame};

    /// Values allocated by every per-object scratch slot.
    fn object_capacity(ws: &mut super::Workspace) -> Vec<usize> {
        ws.objects
            .iter_mut()
            .map(|slot| {
                let s = slot.get_mut().unwrap();
                s.pointnet.capacity()
            })
            .collect()
    }

    #[test]
    fn object_buffers_are_sized_when_the_workspace_is_made() {
        let model = Model::from_bytes(model_bytes(&Spec::narrow(), 7), "narrow").unwrap();
        let mut config = model.config().clone();
        config.num_points = 64;
        config.crop_size = 40;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| {
            let mut ws = model.workspace_for(&config);
            let sized = object_capacity(&mut ws);
            assert_eq!(sized.len(), 2);
            assert!(sized.iter().all(|&c| c > 0), "{sized:?}");
            // Enough objects that both slots compute crops and clouds.
            let frame = SyntheticFrame::random(3, 6, 6, config.history, 64, 40);
            model.forward(&frame.inputs(), &config, &mut ws).unwrap();
            assert_eq!(object_capacity(&mut ws), sized);
        });
    }
}
