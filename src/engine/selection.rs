//! AutoSelect detection selection (MODEL.md section 4): a frame-level head
//! that regresses one score threshold tau per frame, an instance-level head
//! that gives each detection a probability lambda of being a true positive
//! (on `max(f_j, tracklets)` or on `[f_j ; max tracklets]`), or the manual
//! score threshold of the baseline.

use crate::config::Config;
use crate::engine::activation;
use crate::engine::kernels;
use crate::engine::layers::{grow, Mlp, MlpScratch, Params};
use crate::error::{Error, Result};

/// Which detection selector the weights carry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SelectionKind {
    Frame,
    Instance,
    None,
}

impl SelectionKind {
    /// The metadata spelling.
    pub fn name(self) -> &'static str {
        match self {
            SelectionKind::Frame => "frame",
            SelectionKind::Instance => "instance",
            SelectionKind::None => "none",
        }
    }
}

/// Depth of both selection heads (`.0`, `.2`, `.4`).
const HEAD_DEPTH: usize = 3;

pub enum Selection {
    Frame(Mlp),
    /// `concat` is the variant whose input is `[f_j ; max_i f_i]` (width 2D).
    Instance {
        head: Mlp,
        concat: bool,
    },
    None,
}

/// Buffers of one frame's selection.
#[derive(Default)]
struct SelectionScratch {
    context: Vec<f32>,
    inputs: Vec<f32>,
    mlp: MlpScratch,
}

/// What selection decided for the detections of a frame (and the buffers
/// it used to decide, kept for the next frame).
#[derive(Default)]
pub struct Decision {
    /// The frame-level threshold (frame selection only).
    pub tau: Option<f32>,
    /// Per detection probability (instance selection only, else empty).
    pub lambda: Vec<f32>,
    pub keep: Vec<bool>,
    scratch: SelectionScratch,
}

impl Selection {
    pub fn load(params: &mut Params, kind: SelectionKind, width: usize) -> Result<Self> {
        let head_error = |params: &Params, name: &str, expected: String| -> Result<Error> {
            Ok(Error::Shape {
                origin: params.file().origin().to_string(),
                tensor: name.to_string(),
                found: params.file().shape(name)?.to_vec(),
                expected,
            })
        };
        let selection = match kind {
            SelectionKind::Frame => {
                Selection::Frame(Mlp::load(params, "select.frame", width, HEAD_DEPTH)?)
            }
            SelectionKind::Instance => {
                let first = "select.instance.0.weight";
                let inputs = params.file().shape(first)?.get(1).copied().unwrap_or(0);
                if inputs != width && inputs != 2 * width {
                    return Err(head_error(
                        params,
                        first,
                        format!("[_, {width}] or [_, {}]", 2 * width),
                    )?);
                }
                Selection::Instance {
                    head: Mlp::load(params, "select.instance", inputs, HEAD_DEPTH)?,
                    concat: inputs == 2 * width,
                }
            }
            SelectionKind::None => Selection::None,
        };
        if let Selection::Frame(head) | Selection::Instance { head, .. } = &selection {
            if head.outputs() != 1 {
                let prefix = if matches!(selection, Selection::Frame(_)) {
                    "frame"
                } else {
                    "instance"
                };
                return Err(head_error(
                    params,
                    &format!("select.{prefix}.4.weight"),
                    "[1, _]".to_string(),
                )?);
            }
        }
        Ok(selection)
    }

    pub fn kind(&self) -> SelectionKind {
        match self {
            Selection::Frame(_) => SelectionKind::Frame,
            Selection::Instance { .. } => SelectionKind::Instance,
            Selection::None => SelectionKind::None,
        }
    }

    /// Decides which of the N detections to keep. `tracklets` (`[M, D]`) and
    /// `detections` (`[N, D]`) are the fused raw features; `scores` the raw
    /// detector scores.
    pub fn decide(
        &self,
        tracklets: &[f32],
        detections: &[f32],
        scores: &[f32],
        width: usize,
        config: &Config,
        decision: &mut Decision,
    ) {
        let scratch = &mut decision.scratch;
        let n = scores.len();
        decision.tau = None;
        decision.lambda.clear();
        decision.keep.clear();
        match self {
            Selection::Frame(head) => {
                let g = grow(&mut scratch.context, width);
                if tracklets.is_empty() && detections.is_empty() {
                    g.fill(0.0);
                } else {
                    g.fill(f32::NEG_INFINITY);
                    for row in tracklets
                        .chunks_exact(width)
                        .chain(detections.chunks_exact(width))
                    {
                        kernels::max_into(g, row);
                    }
                }
                let mut tau = [0.0];
                head.forward(g, 1, &mut scratch.mlp, &mut tau);
                decision.tau = Some(tau[0]);
                decision.keep.extend(scores.iter().map(|&s| s >= tau[0]));
            }
            Selection::Instance { head, concat } => {
                let context = grow(&mut scratch.context, width);
                // With no tracklets the max over them is the empty max: the
                // elementwise variant then reduces to f_j, the concatenated
                // one gets zeros, as the contract says.
                let empty = if *concat { 0.0 } else { f32::NEG_INFINITY };
                context.fill(if tracklets.is_empty() {
                    empty
                } else {
                    f32::NEG_INFINITY
                });
                for row in tracklets.chunks_exact(width) {
                    kernels::max_into(context, row);
                }
                let input_width = head.inputs();
                let inputs = grow(&mut scratch.inputs, n * input_width);
                for (input, f) in inputs
                    .chunks_exact_mut(input_width)
                    .zip(detections.chunks_exact(width))
                {
                    input[..width].copy_from_slice(f);
                    if *concat {
                        input[width..].copy_from_slice(context);
                    } else {
                        kernels::max_into(input, context);
                    }
                }
                decision.lambda.resize(n, 0.0);
                head.forward(inputs, n, &mut scratch.mlp, &mut decision.lambda);
                activation::sigmoid_in_place(&mut decision.lambda);
                let threshold = config.lambda_threshold;
                decision
                    .keep
                    .extend(decision.lambda.iter().map(|&l| l > threshold));
            }
            Selection::None => match config.score_threshold {
                Some(threshold) => decision.keep.extend(scores.iter().map(|&s| s >= threshold)),
                None => decision.keep.resize(n, true),
            },
        }
    }
}
