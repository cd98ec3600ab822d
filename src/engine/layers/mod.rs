//! Network layers with their weights: each is built once from a weights file
//! (shapes checked, BatchNorm folded) and then run on caller-provided
//! buffers. Loading and running are separate: a built layer is immutable.
//!
//! - [`Linear`] and [`Mlp`]: PyTorch `nn.Linear` stacks with ReLU between.
//! - [`lstm::Lstm`]: stacked `nn.LSTM`, gate order i, f, g, o.
//! - [`pointnet::PointNet`]: shared per-point MLP, max pool, head.
//! - [`resnet::ResNet`]: torchvision BasicBlock ResNets of any depth/width,
//!   each convolution (BatchNorm folded, Winograd or im2col) from `conv`.

mod conv;
pub mod lstm;
pub mod pointnet;
pub mod resnet;

use std::collections::BTreeSet;

use crate::engine::kernels;
use crate::engine::weights::{F32Tensor, TensorFile};
use crate::error::{Error, Result};
use crate::limits;

/// BatchNorm epsilon of the contract (PyTorch's default).
pub const BATCH_NORM_EPS: f32 = 1e-5;

/// Reads a weights file tensor by tensor, checking shapes and remembering
/// what was used so that leftovers can be reported as unexpected.
pub struct Params<'f> {
    file: &'f TensorFile,
    used: BTreeSet<String>,
}

impl<'f> Params<'f> {
    pub fn new(file: &'f TensorFile) -> Self {
        Params {
            file,
            used: BTreeSet::new(),
        }
    }

    pub fn file(&self) -> &'f TensorFile {
        self.file
    }

    pub fn has(&self, name: &str) -> bool {
        self.file.contains(name)
    }

    /// Whether any tensor name starts with `prefix`.
    pub fn has_prefix(&self, prefix: &str) -> bool {
        self.file.names().any(|n| n.starts_with(prefix))
    }

    /// A finite f32 tensor whose shape must match `expected`, where `None`
    /// leaves a dimension free.
    pub fn tensor(&mut self, name: &str, expected: &[Option<usize>]) -> Result<F32Tensor> {
        let tensor = self.file.finite_f32(name)?;
        let fits = tensor.shape().len() == expected.len()
            && tensor
                .shape()
                .iter()
                .zip(expected)
                .all(|(&d, e)| e.is_none_or(|e| e == d));
        if !fits {
            return Err(self.shape_error(name, tensor.shape(), expected));
        }
        // Dimensions the caller leaves free are layer widths read from the
        // file; fixed ones derive from widths already bounded.
        for (&d, e) in tensor.shape().iter().zip(expected) {
            let checked = match e {
                None => limits::check_size(d, limits::MAX_WIDTH),
                Some(_) => limits::check_size(d, usize::MAX),
            };
            if let Err(problem) = checked {
                return Err(self.width_error(name, tensor.shape(), problem));
            }
        }
        self.used.insert(name.to_string());
        Ok(tensor)
    }

    /// A layer width (or depth) outside `1..=limit`, naming the tensor.
    pub fn width_error(&self, name: &str, found: &[usize], problem: String) -> Error {
        Error::Shape {
            origin: self.file.origin().to_string(),
            tensor: name.to_string(),
            found: found.to_vec(),
            expected: format!("every width in 1..={} ({problem})", limits::MAX_WIDTH),
        }
    }

    /// Fails when a stack of layers named `name` grows past `limit` layers.
    pub fn check_depth(&self, name: &str, depth: usize, limit: usize) -> Result<()> {
        if depth > limit {
            return Err(Error::UnexpectedTensor {
                origin: self.file.origin().to_string(),
                tensor: format!("{name} (more than {limit} layers, the engine's limit)"),
            });
        }
        Ok(())
    }

    fn shape_error(&self, name: &str, found: &[usize], expected: &[Option<usize>]) -> Error {
        let dims: Vec<String> = expected
            .iter()
            .map(|d| d.map_or_else(|| "_".to_string(), |d| d.to_string()))
            .collect();
        Error::Shape {
            origin: self.file.origin().to_string(),
            tensor: name.to_string(),
            found: found.to_vec(),
            expected: format!("[{}]", dims.join(", ")),
        }
    }

    /// A BatchNorm layer's eval-mode affine map `y = x * scale + shift`.
    pub fn batch_norm(&mut self, prefix: &str, channels: usize) -> Result<(Vec<f32>, Vec<f32>)> {
        let c = [Some(channels)];
        let gamma = self.tensor(&format!("{prefix}.weight"), &c)?;
        let beta = self.tensor(&format!("{prefix}.bias"), &c)?;
        let mean = self.tensor(&format!("{prefix}.running_mean"), &c)?;
        let var_name = format!("{prefix}.running_var");
        let var = self.tensor(&var_name, &c)?;
        if let Some(index) = var.iter().position(|&v| v + BATCH_NORM_EPS <= 0.0) {
            return Err(Error::NonFinite {
                origin: self.file.origin().to_string(),
                tensor: var_name,
                index,
            });
        }
        let scale: Vec<f32> = gamma
            .iter()
            .zip(var.iter())
            .map(|(g, v)| g / (v + BATCH_NORM_EPS).sqrt())
            .collect();
        let shift = beta
            .iter()
            .zip(mean.iter())
            .zip(&scale)
            .map(|((b, m), s)| b - m * s)
            .collect();
        // `num_batches_tracked` is an int64 counter PyTorch keeps for
        // momentum; eval mode never reads it.
        self.used.insert(format!("{prefix}.num_batches_tracked"));
        Ok((scale, shift))
    }

    /// Fails on the first tensor nobody asked for (besides ignorable
    /// `num_batches_tracked` counters).
    pub fn finish(self) -> Result<()> {
        match self
            .file
            .names()
            .find(|n| !self.used.contains(*n) && !n.ends_with(".num_batches_tracked"))
        {
            Some(name) => Err(Error::UnexpectedTensor {
                origin: self.file.origin().to_string(),
                tensor: name.to_string(),
            }),
            None => Ok(()),
        }
    }
}

/// Grows `buf` to at least `len` values (allocating only the first time a
/// size is seen) and returns the first `len`.
pub fn grow(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    &mut buf[..len]
}

/// `nn.Linear`: weight `[out, in]`, optional bias `[out]`.
pub struct Linear {
    weight: F32Tensor,
    bias: Option<Vec<f32>>,
    inputs: usize,
    outputs: usize,
}

impl Linear {
    /// Loads `{prefix}.weight` (and `{prefix}.bias` when `bias`), checking
    /// the input width when it is known.
    pub fn load(
        params: &mut Params,
        prefix: &str,
        inputs: Option<usize>,
        bias: bool,
    ) -> Result<Self> {
        let weight = params.tensor(&format!("{prefix}.weight"), &[None, inputs])?;
        let (outputs, inputs) = (weight.shape()[0], weight.shape()[1]);
        let bias = if bias {
            Some(
                params
                    .tensor(&format!("{prefix}.bias"), &[Some(outputs)])?
                    .to_vec(),
            )
        } else {
            None
        };
        Ok(Linear {
            weight,
            bias,
            inputs,
            outputs,
        })
    }

    /// Loads a Linear followed by a BatchNorm1d and folds the two into one.
    pub fn load_folded(
        params: &mut Params,
        linear: &str,
        norm: &str,
        inputs: Option<usize>,
    ) -> Result<Self> {
        let plain = Linear::load(params, linear, inputs, true)?;
        let (scale, shift) = params.batch_norm(norm, plain.outputs)?;
        Ok(plain.fold(&scale, &shift))
    }

    /// A layer from values computed at load time; `weight` is `[out, inputs]`.
    pub fn from_parts(weight: Vec<f32>, bias: Option<Vec<f32>>, inputs: usize) -> Self {
        let outputs = weight.len() / inputs.max(1);
        Linear {
            weight: F32Tensor::owned(weight, vec![outputs, inputs]),
            bias,
            inputs,
            outputs,
        }
    }

    /// `y = (W x + b) * scale + shift`, per output.
    pub fn fold(self, scale: &[f32], shift: &[f32]) -> Self {
        let mut weight = self.weight.to_vec();
        for (row, s) in weight.chunks_exact_mut(self.inputs).zip(scale) {
            row.iter_mut().for_each(|w| *w *= s);
        }
        let bias = (0..self.outputs)
            .map(|o| self.bias.as_ref().map_or(0.0, |b| b[o]) * scale[o] + shift[o])
            .collect();
        Linear::from_parts(weight, Some(bias), self.inputs)
    }

    pub fn inputs(&self) -> usize {
        self.inputs
    }

    pub fn outputs(&self) -> usize {
        self.outputs
    }

    pub fn weight(&self) -> &[f32] {
        &self.weight
    }

    pub fn bias(&self) -> Option<&[f32]> {
        self.bias.as_deref()
    }

    /// `y[rows, out] = x[rows, in] W^T + b`, row-major.
    pub fn forward(&self, x: &[f32], rows: usize, y: &mut [f32]) {
        kernels::linear(&self.weight, self.bias.as_deref(), x, rows, y);
    }
}

/// Linear layers at `{prefix}.0`, `{prefix}.2`, ... with ReLU between them
/// (the indices of an `nn.Sequential` that interleaves `nn.ReLU`).
pub struct Mlp {
    layers: Vec<Linear>,
}

/// Ping-pong buffers for the hidden activations of an [`Mlp`].
#[derive(Default)]
pub struct MlpScratch {
    a: Vec<f32>,
    b: Vec<f32>,
}

impl Mlp {
    pub fn load(params: &mut Params, prefix: &str, inputs: usize, depth: usize) -> Result<Self> {
        let mut layers: Vec<Linear> = Vec::with_capacity(depth);
        for k in 0..depth {
            let width = layers.last().map_or(inputs, Linear::outputs);
            layers.push(Linear::load(
                params,
                &format!("{prefix}.{}", 2 * k),
                Some(width),
                true,
            )?);
        }
        Ok(Mlp { layers })
    }

    pub fn inputs(&self) -> usize {
        self.layers[0].inputs()
    }

    pub fn outputs(&self) -> usize {
        self.layers.last().map_or(0, Linear::outputs)
    }

    /// Runs the stack on `rows` row-major inputs; no ReLU after the last layer.
    pub fn forward(&self, x: &[f32], rows: usize, scratch: &mut MlpScratch, y: &mut [f32]) {
        let last = self.layers.len() - 1;
        let mut input: &[f32] = x;
        let (mut current, mut spare) = (&mut scratch.a, &mut scratch.b);
        for (k, layer) in self.layers.iter().enumerate() {
            if k == last {
                layer.forward(input, rows, y);
                return;
            }
            let out = grow(current, rows * layer.outputs());
            layer.forward(input, rows, out);
            kernels::relu(out);
            std::mem::swap(&mut current, &mut spare);
            input = &spare[..rows * layer.outputs()];
        }
    }
}

#[cfg(test)]
pub(crate) mod test_support {
    //! Builds small weights files in memory for layer tests.

    use safetensors::tensor::TensorView;
    use safetensors::Dtype;

    use crate::engine::weights::TensorFile;

    /// The tensors of a BatchNorm `prefix` over `c` channels that is the
    /// identity once folded.
    pub fn identity_batch_norm(prefix: &str, c: usize) -> Vec<(String, Vec<usize>, Vec<f32>)> {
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

    pub fn file(tensors: &[(&str, Vec<usize>, Vec<f32>)]) -> TensorFile {
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
            .iter()
            .map(|(n, s, v)| {
                (
                    n.to_string(),
                    v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                    s.clone(),
                )
            })
            .collect();
        let views: Vec<(String, TensorView)> = bytes
            .iter()
            .map(|(n, b, s)| {
                (
                    n.clone(),
                    TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
                )
            })
            .collect();
        let raw = safetensors::serialize(views, None).unwrap();
        TensorFile::from_bytes(raw, "test").unwrap()
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::file;
    use super::*;

    #[test]
    fn mlp_applies_relu_between_layers_only() {
        let f = file(&[
            ("m.0.weight", vec![2, 1], vec![1.0, -1.0]),
            ("m.0.bias", vec![2], vec![0.0, 0.0]),
            ("m.2.weight", vec![1, 2], vec![1.0, 1.0]),
            ("m.2.bias", vec![1], vec![-5.0]),
        ]);
        let mut params = Params::new(&f);
        let mlp = Mlp::load(&mut params, "m", 1, 2).unwrap();
        params.finish().unwrap();
        let mut y = [0.0; 2];
        mlp.forward(&[3.0, -2.0], 2, &mut MlpScratch::default(), &mut y);
        // x=3: hidden relu([3, -3]) = [3, 0] -> 3 - 5; x=-2: [0, 2] -> 2 - 5.
        assert_eq!(y, [-2.0, -3.0]);
    }

    #[test]
    fn batch_norm_folds_into_linear() {
        // y = (2x + 1 - mean 3) / sqrt(var 4 - eps + eps) * gamma 0.5 + beta 1
        let f = file(&[
            ("l.weight", vec![1, 1], vec![2.0]),
            ("l.bias", vec![1], vec![1.0]),
            ("n.weight", vec![1], vec![0.5]),
            ("n.bias", vec![1], vec![1.0]),
            ("n.running_mean", vec![1], vec![3.0]),
            ("n.running_var", vec![1], vec![4.0 - BATCH_NORM_EPS]),
        ]);
        let mut params = Params::new(&f);
        let folded = Linear::load_folded(&mut params, "l", "n", Some(1)).unwrap();
        params.finish().unwrap();
        let mut y = [0.0];
        folded.forward(&[5.0], 1, &mut y);
        assert!((y[0] - 3.0).abs() < 1e-6, "{}", y[0]);
    }

    #[test]
    fn shape_and_leftover_errors_name_the_tensor() {
        let f = file(&[
            ("l.weight", vec![2, 3], vec![0.0; 6]),
            ("l.bias", vec![3], vec![0.0; 3]),
            ("extra", vec![1], vec![0.0]),
        ]);
        let mut params = Params::new(&f);
        let err = Linear::load(&mut params, "l", Some(3), true).err().unwrap();
        assert!(err.to_string().contains("`l.bias`"), "{err}");
        let mut params = Params::new(&f);
        Linear::load(&mut params, "l", Some(3), false).unwrap();
        let err = params.finish().unwrap_err();
        assert!(
            err.to_string().contains("unexpected tensor `extra`"),
            "{err}"
        );
    }
}
