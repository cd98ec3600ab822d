//! The model of the contract (MODEL.md), loaded and validated into an
//! immutable plan: which feature branches are present, their layers, the
//! selection head, the GNN, normalisation buffers and the tracker defaults
//! from the metadata. Running it ([`Model::forward`]) lives in `forward.rs`,
//! its inputs and their checks in `inputs.rs`, its buffers in `workspace.rs`.

mod forward;
mod inputs;
mod workspace;

use std::collections::BTreeMap;
use std::path::Path;

use crate::config::{Config, ConfigError, ReportScore};
use crate::engine::gnn::Gnn;
use crate::engine::layers::lstm::Lstm;
use crate::engine::layers::pointnet::PointNet;
use crate::engine::layers::resnet::ResNet;
use crate::engine::layers::{Linear, Mlp, Params};
use crate::engine::selection::{Selection, SelectionKind};
use crate::engine::weights::TensorFile;
use crate::error::{Error, Result};

pub use crate::engine::contract::{wrap_theta, Version, BOX2D, BOX3D, BOX3D_THETA};
pub use inputs::NetworkInputs;
pub use workspace::{StageTimes, Workspace};

/// [`Config::validate`] plus the rule that depends on the model's
/// selection: `report_score = lambda` needs instance selection's lambda.
pub fn validate_for(
    config: &Config,
    selection: SelectionKind,
) -> std::result::Result<(), ConfigError> {
    config.validate()?;
    if config.report_score == ReportScore::Lambda && selection != SelectionKind::Instance {
        return Err(ConfigError {
            key: "report_score",
            problem: format!(
                "`lambda` needs instance selection, the model's is {}",
                selection.name()
            ),
        });
    }
    Ok(())
}
/// Ids of loaded models, so a workspace knows the model it belongs to.
static NEXT_MODEL_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// The feature branches in their fixed fusion order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Branch {
    Motion3d,
    Appearance3d,
    Motion2d,
    Appearance2d,
}

impl Branch {
    pub const ALL: [Branch; 4] = [
        Branch::Motion3d,
        Branch::Appearance3d,
        Branch::Motion2d,
        Branch::Appearance2d,
    ];

    /// The tensor prefix and case-file name of the branch.
    pub fn name(self) -> &'static str {
        match self {
            Branch::Motion3d => "motion3d",
            Branch::Appearance3d => "appearance3d",
            Branch::Motion2d => "motion2d",
            Branch::Appearance2d => "appearance2d",
        }
    }

    /// Appearance of a tracklet is that of its latest detection, so it may
    /// be cached; motion features depend on the whole history.
    pub fn is_appearance(self) -> bool {
        matches!(self, Branch::Appearance3d | Branch::Appearance2d)
    }
}

/// Box normalisation `(b - mean) / std`, stored as `b * scale + offset`
/// would change rounding; the contract's form is kept.
pub struct Normalizer {
    mean: Vec<f32>,
    std: Vec<f32>,
    /// The column holding an orientation, wrapped into `[-pi, pi]` before
    /// normalising (MODEL.md section 2).
    angle: Option<usize>,
}

impl Normalizer {
    fn load(params: &mut Params, prefix: &str, width: usize, angle: Option<usize>) -> Result<Self> {
        let mean = params
            .tensor(&format!("{prefix}.mean"), &[Some(width)])?
            .to_vec();
        let std_name = format!("{prefix}.std");
        let std = params.tensor(&std_name, &[Some(width)])?.to_vec();
        if let Some(index) = std.iter().position(|&s| s == 0.0) {
            return Err(Error::NonFinite {
                origin: params.file().origin().to_string(),
                tensor: std_name,
                index,
            });
        }
        Ok(Normalizer { mean, std, angle })
    }

    /// Normalises consecutive rows of `mean.len()` values.
    pub fn apply(&self, raw: &[f32], out: &mut [f32]) {
        let width = self.mean.len();
        for (o, r) in out.chunks_exact_mut(width).zip(raw.chunks_exact(width)) {
            for k in 0..width {
                let value = if Some(k) == self.angle {
                    wrap_theta(r[k])
                } else {
                    r[k]
                };
                o[k] = (value - self.mean[k]) / self.std[k];
            }
        }
    }

    /// Normalises a CHW image, one (mean, std) pair per channel plane.
    pub fn apply_planes(&self, raw: &[f32], out: &mut [f32]) {
        let plane = raw.len() / self.mean.len().max(1);
        for (k, (o, r)) in out
            .chunks_exact_mut(plane)
            .zip(raw.chunks_exact(plane))
            .enumerate()
        {
            for (o, &r) in o.iter_mut().zip(r) {
                *o = (r - self.mean[k]) / self.std[k];
            }
        }
    }
}

/// A motion branch: LSTM over a tracklet's boxes, MLP on a detection's box.
pub struct MotionBranch {
    pub(crate) norm: Normalizer,
    pub(crate) lstm: Lstm,
    pub(crate) mlp: Mlp,
    pub(crate) inputs: usize,
}

pub struct ImageBranch {
    pub(crate) norm: Normalizer,
    pub(crate) backbone: ResNet,
    pub(crate) fc: Linear,
}

/// A validated model, immutable and shareable across threads.
pub struct Model {
    pub(crate) version: Version,
    pub(crate) class: String,
    pub(crate) config: Config,
    pub(crate) motion3d: Option<MotionBranch>,
    pub(crate) appearance3d: Option<PointNet>,
    pub(crate) motion2d: Option<MotionBranch>,
    pub(crate) appearance2d: Option<ImageBranch>,
    pub(crate) selection: Selection,
    pub(crate) gnn: Gnn,
    /// `(branch, first column, width)` in fusion order.
    pub(crate) layout: Vec<(Branch, usize, usize)>,
    pub(crate) width: usize,
    /// Tells this model's workspaces from other models' (see
    /// [`Model::workspace`]).
    pub(crate) id: u64,
}

impl Model {
    /// Reads (copies) and validates a weights file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        Self::from_file(&TensorFile::open(path.as_ref())?)
    }

    /// Validates a weights file held in memory; `origin` names it in errors.
    pub fn from_bytes(bytes: Vec<u8>, origin: &str) -> Result<Self> {
        Self::from_file(&TensorFile::from_bytes(bytes, origin)?)
    }

    /// Builds the plan from a parsed file: every tensor must be used, every
    /// shape must chain and the metadata must name a known format.
    pub fn from_file(file: &TensorFile) -> Result<Self> {
        let metadata = Metadata {
            map: file.metadata(),
            origin: file.origin(),
        };
        metadata.expect("format", "autoselect-mot")?;
        let version = match metadata.required("version")? {
            "1" => Version::V1,
            "2" => Version::V2,
            other => {
                return Err(
                    metadata.error("version", format!("expected `1` or `2`, found `{other}`"))
                )
            }
        };
        let class = metadata.required("class")?.to_string();
        let kind = match metadata.required("selection")? {
            "frame" => SelectionKind::Frame,
            "instance" => SelectionKind::Instance,
            "none" => SelectionKind::None,
            other => {
                return Err(metadata.error(
                    "selection",
                    format!("`{other}` is not frame, instance or none"),
                ))
            }
        };
        // Config::from_metadata refuses version-2 keys in a version-1 file.
        let config = Config::from_metadata(file.metadata())
            .and_then(|config| validate_for(&config, kind).map(|()| config))
            .map_err(|e| Error::Metadata {
                origin: file.origin().to_string(),
                key: e.key.to_string(),
                problem: e.problem,
            })?;

        let mut params = Params::new(file);
        let motion = |params: &mut Params,
                      branch: Branch,
                      norm: &str,
                      inputs: usize,
                      angle: Option<usize>|
         -> Result<Option<MotionBranch>> {
            let prefix = branch.name();
            if !params.has_prefix(&format!("{prefix}.")) {
                return Ok(None);
            }
            let lstm = Lstm::load(params, &format!("{prefix}.lstm"), inputs)?;
            let mlp = Mlp::load(params, &format!("{prefix}.mlp"), inputs, 2)?;
            if mlp.outputs() != lstm.hidden() {
                return Err(Error::Shape {
                    origin: params.file().origin().to_string(),
                    tensor: format!("{prefix}.mlp.2.weight"),
                    found: params
                        .file()
                        .shape(&format!("{prefix}.mlp.2.weight"))?
                        .to_vec(),
                    expected: format!("[{}, _] (the LSTM hidden width)", lstm.hidden()),
                });
            }
            Ok(Some(MotionBranch {
                norm: Normalizer::load(params, norm, inputs, angle)?,
                lstm,
                mlp,
                inputs,
            }))
        };
        let motion3d = motion(
            &mut params,
            Branch::Motion3d,
            "norm.box3d",
            BOX3D,
            Some(BOX3D_THETA),
        )?;
        let motion2d = motion(&mut params, Branch::Motion2d, "norm.box2d", BOX2D, None)?;
        let appearance3d = if params.has_prefix("appearance3d.") {
            Some(PointNet::load(&mut params, "appearance3d")?)
        } else {
            None
        };
        let appearance2d = if params.has_prefix("appearance2d.") {
            let backbone = ResNet::load(&mut params, "appearance2d.backbone", config.crop_size)?;
            let fc = Linear::load(
                &mut params,
                "appearance2d.fc",
                Some(backbone.outputs()),
                true,
            )?;
            Some(ImageBranch {
                norm: Normalizer::load(&mut params, "norm.image", 3, None)?,
                backbone,
                fc,
            })
        } else {
            None
        };

        let widths = [
            motion3d.as_ref().map(|b| b.lstm.hidden()),
            appearance3d.as_ref().map(PointNet::outputs),
            motion2d.as_ref().map(|b| b.lstm.hidden()),
            appearance2d.as_ref().map(|b| b.fc.outputs()),
        ];
        let mut layout = Vec::new();
        let mut width = 0;
        for (branch, w) in Branch::ALL.into_iter().zip(widths) {
            if let Some(w) = w {
                layout.push((branch, width, w));
                width += w;
            }
        }
        if layout.is_empty() {
            return Err(Error::MissingTensor {
                origin: file.origin().to_string(),
                tensor:
                    "motion3d.*, appearance3d.*, motion2d.* or appearance2d.* (no feature branch)"
                        .to_string(),
            });
        }
        let selection = Selection::load(&mut params, kind, width)?;
        let gnn = Gnn::load(&mut params, width, version)?;
        // Normalisation buffers of absent branches are allowed and unused.
        for prefix in ["norm.box3d", "norm.box2d", "norm.image"] {
            for part in ["mean", "std"] {
                let name = format!("{prefix}.{part}");
                if params.has(&name) {
                    params.tensor(&name, &[None])?;
                }
            }
        }
        params.finish()?;
        Ok(Model {
            version,
            class,
            config,
            motion3d,
            appearance3d,
            motion2d,
            appearance2d,
            selection,
            gnn,
            layout,
            width,
            id: NEXT_MODEL_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
        })
    }

    /// The contract version the file declares.
    pub fn version(&self) -> Version {
        self.version
    }

    /// The object class the model tracks (`Car`, ...).
    pub fn class(&self) -> &str {
        &self.class
    }

    /// [`validate_for`] this model's selection: the check every run-time
    /// config of a tracker on this model passes.
    pub fn validate_config(&self, config: &Config) -> std::result::Result<(), ConfigError> {
        validate_for(config, self.selection_kind())
    }

    /// Tracker defaults from the metadata.
    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn selection_kind(&self) -> SelectionKind {
        self.selection.kind()
    }

    /// D, the width of the fused feature.
    pub fn feature_width(&self) -> usize {
        self.width
    }

    /// Present branches with their first column and width in the fused feature.
    pub fn branches(&self) -> &[(Branch, usize, usize)] {
        &self.layout
    }

    pub fn has_branch(&self, branch: Branch) -> bool {
        self.layout.iter().any(|&(b, _, _)| b == branch)
    }

    /// Block counts per ResNet stage, when the image branch is present.
    pub fn resnet_layout(&self) -> Option<Vec<usize>> {
        self.appearance2d.as_ref().map(|b| b.backbone.layout())
    }

    /// Widths of the node features after each GNN layer.
    pub fn gnn_widths(&self) -> Vec<usize> {
        self.gnn.widths()
    }

    /// Per GNN layer: whether its edge MLP takes the geometric features
    /// `g_ij` (version 2).
    pub fn gnn_geometry_layers(&self) -> Vec<bool> {
        self.gnn.geometry_layers()
    }
}

/// The `__metadata__` map of a weights file, read with errors naming keys.
struct Metadata<'a> {
    map: &'a BTreeMap<String, String>,
    origin: &'a str,
}

impl Metadata<'_> {
    fn error(&self, key: &str, problem: impl Into<String>) -> Error {
        Error::Metadata {
            origin: self.origin.to_string(),
            key: key.to_string(),
            problem: problem.into(),
        }
    }

    fn required(&self, key: &str) -> Result<&str> {
        self.map
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| self.error(key, "required key is missing"))
    }

    fn expect(&self, key: &str, value: &str) -> Result<()> {
        match self.required(key)? {
            v if v == value => Ok(()),
            other => Err(self.error(key, format!("expected `{value}`, found `{other}`"))),
        }
    }
}
