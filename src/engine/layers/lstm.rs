//! Stacked `nn.LSTM` (batch of one sequence, zero initial state) returning
//! the top layer's last hidden state: the motion feature of a tracklet.

use super::{grow, Params};
use crate::engine::activation;
use crate::engine::kernels;
use crate::engine::weights::F32Tensor;
use crate::error::{Error, Result};
use crate::limits;

/// Floats the buffers of one batch of sequences may hold (32 MB): every
/// tracklet of a shipped model in one batch, about 20 sequences at the
/// widest and longest limits.
const BATCH_FLOATS: usize = 1 << 23;

struct Layer {
    /// `weight_ih_l{k}`, `[4H, in]`.
    input_weight: F32Tensor,
    /// `weight_hh_l{k}` transposed, `[H, 4H]`, for the few-row product of
    /// each step.
    hidden_weight_t: Vec<f32>,
    /// `bias_ih_l{k} + bias_hh_l{k}`, summed once at load time.
    bias: Vec<f32>,
    inputs: usize,
}

/// An LSTM with PyTorch's gate order i, f, g, o.
pub struct Lstm {
    layers: Vec<Layer>,
    hidden: usize,
}

/// One batch of [`Lstm::forward`]'s sequences: `[B, history, in]` rows
/// and each sequence's length.
struct Sequences<'a> {
    x: &'a [f32],
    lengths: &'a [usize],
    history: usize,
}

/// Buffers for one batch of sequences, sized by the largest batch seen.
#[derive(Default)]
pub struct LstmScratch {
    /// Sequence indices by decreasing length (ties by index).
    order: Vec<usize>,
    /// How many sequences are still running at each step.
    active: Vec<usize>,
    /// The inputs of every step, packed step-major in `order`.
    packed: Vec<f32>,
    gates: Vec<f32>,
    below: Vec<f32>,
    above: Vec<f32>,
    cell: Vec<f32>,
}
impl Lstm {
    /// Loads `{prefix}.weight_ih_l0`, ... for as many layers as the file
    /// has; the hidden width comes from the shapes.
    pub fn load(params: &mut Params, prefix: &str, inputs: usize) -> Result<Self> {
        let first = format!("{prefix}.weight_hh_l0");
        let hidden = *params
            .file()
            .shape(&first)?
            .get(1)
            .ok_or_else(|| Error::Shape {
                origin: params.file().origin().to_string(),
                tensor: first.clone(),
                found: params
                    .file()
                    .shape(&first)
                    .map(<[usize]>::to_vec)
                    .unwrap_or_default(),
                expected: "[4H, H]".to_string(),
            })?;
        if let Err(problem) = limits::check_size(hidden, limits::MAX_WIDTH) {
            let found = params.file().shape(&first)?.to_vec();
            return Err(params.width_error(&first, &found, problem));
        }
        let gates = Some(4 * hidden);
        let mut layers = Vec::new();
        while params.has(&format!("{prefix}.weight_ih_l{}", layers.len())) {
            let k = layers.len();
            params.check_depth(
                &format!("{prefix}.weight_ih_l{k}"),
                k + 1,
                limits::MAX_LSTM_LAYERS,
            )?;
            let width = if k == 0 { inputs } else { hidden };
            let input_weight =
                params.tensor(&format!("{prefix}.weight_ih_l{k}"), &[gates, Some(width)])?;
            let hidden_weight =
                params.tensor(&format!("{prefix}.weight_hh_l{k}"), &[gates, Some(hidden)])?;
            let bias_ih = params.tensor(&format!("{prefix}.bias_ih_l{k}"), &[gates])?;
            let bias_hh = params.tensor(&format!("{prefix}.bias_hh_l{k}"), &[gates])?;
            let bias = bias_ih
                .iter()
                .zip(bias_hh.iter())
                .map(|(a, b)| a + b)
                .collect();
            layers.push(Layer {
                input_weight,
                hidden_weight_t: kernels::transposed(&hidden_weight, 4 * hidden),
                bias,
                inputs: width,
            });
        }
        if layers.is_empty() {
            return Err(Error::MissingTensor {
                origin: params.file().origin().to_string(),
                tensor: format!("{prefix}.weight_ih_l0"),
            });
        }
        Ok(Lstm { layers, hidden })
    }

    pub fn hidden(&self) -> usize {
        self.hidden
    }

    /// Runs sequences packed-sequence style: `x` holds `lengths.len()`
    /// sequences of `history` rows of `inputs` values (row-major
    /// `[B, history, in]`; rows at or past a sequence's length are never
    /// read), each length in `1..=history`. Writes each sequence's
    /// top-layer final hidden state into its row of `out` (`[B, H]`).
    ///
    /// The sequences run in consecutive batches of [`Lstm::batch_limit`],
    /// so the buffers, which keep every step of a batch, stay within 32 MB
    /// however many tracklets there are. Within a batch they are sorted by
    /// decreasing length, so that at step `t` the `B_t` still running are
    /// the first `B_t` rows: one product per step and layer for the whole
    /// batch. Each sequence's arithmetic is the same whatever the order
    /// and the batch, so its bits do not depend on the others'.
    pub fn forward(
        &self,
        x: &[f32],
        lengths: &[usize],
        history: usize,
        scratch: &mut LstmScratch,
        out: &mut [f32],
    ) {
        let batch = self.batch_limit(history);
        let (inputs, h) = (self.layers[0].inputs, self.hidden);
        for ((lengths, x), out) in lengths
            .chunks(batch)
            .zip(x.chunks(batch * history * inputs))
            .zip(out.chunks_mut(batch * h))
        {
            let sequences = Sequences {
                x,
                lengths,
                history,
            };
            self.forward_batch(sequences, scratch, out);
        }
    }

    /// Sequences per batch: as many as keep the batch's buffers (the
    /// packed inputs, the gates and two layers' hidden states of every
    /// step) within 32 MB, at least one. It depends on the shapes only, so
    /// which sequences share a batch never depends on the thread count.
    pub fn batch_limit(&self, history: usize) -> usize {
        let per_step = self.layers[0].inputs + 6 * self.hidden;
        (BATCH_FLOATS / (history * per_step + self.hidden).max(1)).max(1)
    }

    fn forward_batch(&self, sequences: Sequences<'_>, scratch: &mut LstmScratch, out: &mut [f32]) {
        let Sequences {
            x,
            lengths,
            history,
        } = sequences;
        let (h, batch) = (self.hidden, lengths.len());
        if batch == 0 {
            return;
        }
        let LstmScratch {
            order,
            active,
            packed,
            gates,
            below,
            above,
            cell,
        } = scratch;
        order.clear();
        order.extend(0..batch);
        // Keys are unique, so the unstable (allocation-free) sort is deterministic.
        order.sort_unstable_by_key(|&i| (std::cmp::Reverse(lengths[i]), i));
        let steps = lengths[order[0]];
        active.clear();
        active.extend((0..steps).map(|t| order.partition_point(|&i| lengths[i] > t)));
        let rows: usize = active.iter().sum();

        // Sized for every sequence at full length, so that longer sequences
        // in a batch of the same size never make a buffer grow.
        let capacity = batch * history;
        let inputs = self.layers[0].inputs;
        let packed = &mut grow(packed, capacity * inputs)[..rows * inputs];
        let mut packed_rows = packed.chunks_exact_mut(inputs);
        for (t, &running) in active.iter().enumerate() {
            for &i in &order[..running] {
                let row = &x[(i * history + t) * inputs..][..inputs];
                packed_rows
                    .next()
                    .expect("packed sized by the active counts")
                    .copy_from_slice(row);
            }
        }
        let gates = &mut grow(gates, capacity * 4 * h)[..rows * 4 * h];
        let cell = grow(cell, batch * h);
        grow(below, capacity * h);
        grow(above, capacity * h);
        for (k, layer) in self.layers.iter().enumerate() {
            let input: &[f32] = if k == 0 { packed } else { &below[..rows * h] };
            debug_assert_eq!(input.len(), rows * layer.inputs);
            // Input contributions of all steps of all sequences in one product.
            kernels::linear(&layer.input_weight, Some(&layer.bias), input, rows, gates);
            cell.fill(0.0);
            let mut first = 0;
            for (t, &running) in active.iter().enumerate() {
                let (done, rest) = above[..rows * h].split_at_mut(first * h);
                let step_gates = &mut gates[first * 4 * h..(first + running) * 4 * h];
                if t > 0 {
                    // The previous step's block starts with these `running` rows.
                    let previous = &done[(first - active[t - 1]) * h..][..running * h];
                    kernels::add_transposed_product(
                        previous,
                        &layer.hidden_weight_t,
                        running,
                        step_gates,
                    );
                }
                cell_steps(
                    step_gates,
                    &mut cell[..running * h],
                    &mut rest[..running * h],
                    h,
                );
                first += running;
            }
            std::mem::swap(below, above);
        }
        // A sequence of length T ends in block T - 1 at its sorted position.
        let block_start = |t: usize| active[..t].iter().sum::<usize>();
        for (position, &i) in order.iter().enumerate() {
            let row = block_start(lengths[i] - 1) + position;
            out[i * h..(i + 1) * h].copy_from_slice(&below[row * h..(row + 1) * h]);
        }
    }
}

/// One step of every running sequence (`gates` `[B_t, 4H]`, `cell` and
/// `hidden_out` `[B_t, H]`), all in one vectorised region: dispatching the
/// activations per row and gate cost more than computing them at the
/// shipped width (H = 32). Each value goes through the same scalar
/// operations as before, so the bits do not change.
fn cell_steps(gates: &mut [f32], cell: &mut [f32], hidden_out: &mut [f32], h: usize) {
    activation::vectorized(
        #[inline(always)]
        || {
            for ((row_gates, row_cell), row_out) in gates
                .chunks_exact_mut(4 * h)
                .zip(cell.chunks_exact_mut(h))
                .zip(hidden_out.chunks_exact_mut(h))
            {
                cell_step(row_gates, row_cell, row_out);
            }
        },
    );
}

/// One step of one sequence from its gate pre-activations `[i, f, g, o]`
/// (`[4H]`, overwritten by the activations): updates the cell state and
/// writes the hidden state.
#[inline(always)]
fn cell_step(gates: &mut [f32], cell: &mut [f32], hidden_out: &mut [f32]) {
    let h = cell.len();
    let (sigmoid_gates, rest) = gates.split_at_mut(2 * h);
    let (g, o) = rest.split_at_mut(h);
    for v in sigmoid_gates.iter_mut() {
        *v = activation::sigmoid(*v);
    }
    for v in g.iter_mut() {
        *v = activation::tanh(*v);
    }
    for v in o.iter_mut() {
        *v = activation::sigmoid(*v);
    }
    let (i, f) = sigmoid_gates.split_at(h);
    for u in 0..h {
        cell[u] = f[u] * cell[u] + i[u] * g[u];
    }
    for ((v, &c), &o) in hidden_out.iter_mut().zip(cell.iter()).zip(o.iter()) {
        *v = activation::tanh(c) * o;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::layers::test_support::file;

    /// One unit, one input, two steps, computed by hand from the LSTM
    /// equations with gate order i, f, g, o.
    #[test]
    fn single_unit_matches_hand_computation() {
        let w_ih = vec![0.5, -0.3, 0.8, 1.2];
        let w_hh = vec![0.1, 0.2, -0.4, 0.3];
        let b_ih = vec![0.05, 0.0, -0.1, 0.2];
        let b_hh = vec![0.0, 0.1, 0.0, -0.05];
        let f = file(&[
            ("l.weight_ih_l0", vec![4, 1], w_ih.clone()),
            ("l.weight_hh_l0", vec![4, 1], w_hh.clone()),
            ("l.bias_ih_l0", vec![4], b_ih.clone()),
            ("l.bias_hh_l0", vec![4], b_hh.clone()),
        ]);
        let mut params = Params::new(&f);
        let lstm = Lstm::load(&mut params, "l", 1).unwrap();
        params.finish().unwrap();

        let s = |v: f64| 1.0 / (1.0 + (-v).exp());
        let (mut h, mut c) = (0.0f64, 0.0f64);
        for x in [1.0f64, -2.0] {
            let pre: Vec<f64> = (0..4)
                .map(|g| w_ih[g] as f64 * x + w_hh[g] as f64 * h + b_ih[g] as f64 + b_hh[g] as f64)
                .collect();
            c = s(pre[1]) * c + s(pre[0]) * pre[2].tanh();
            h = s(pre[3]) * c.tanh();
        }
        let mut out = [0.0];
        lstm.forward(&[1.0, -2.0], &[2], 2, &mut LstmScratch::default(), &mut out);
        assert!((out[0] as f64 - h).abs() < 1e-6, "{} vs {h}", out[0]);
    }

    #[test]
    fn stacked_layers_feed_hidden_states_upward() {
        // Layer 2 ignores its (non-zero) input through zero input weights,
        // so after one step its output depends only on its biases:
        // i = o = sigmoid(1), g = tanh(1), c = i * g, h = o * tanh(c).
        let zeros = vec![0.0; 4];
        let f = file(&[
            ("l.weight_ih_l0", vec![4, 1], vec![3.0; 4]),
            ("l.weight_hh_l0", vec![4, 1], zeros.clone()),
            ("l.bias_ih_l0", vec![4], zeros.clone()),
            ("l.bias_hh_l0", vec![4], zeros.clone()),
            ("l.weight_ih_l1", vec![4, 1], zeros.clone()),
            ("l.weight_hh_l1", vec![4, 1], zeros.clone()),
            ("l.bias_ih_l1", vec![4], vec![1.0; 4]),
            ("l.bias_hh_l1", vec![4], zeros.clone()),
        ]);
        let mut params = Params::new(&f);
        let lstm = Lstm::load(&mut params, "l", 1).unwrap();
        let mut out = [0.0];
        lstm.forward(&[0.7], &[1], 1, &mut LstmScratch::default(), &mut out);
        let s = 1.0 / (1.0 + (-1.0f64).exp());
        let expected = s * (s * 1.0f64.tanh()).tanh();
        assert!((out[0] as f64 - expected).abs() < 1e-6);
    }

    /// Per layer `(w_ih [4H, in], w_hh [4H, H], b_ih + b_hh)`.
    type LayerWeights = (Vec<f32>, Vec<f32>, Vec<f32>);

    /// The LSTM equations in f64, one sequence at a time.
    fn reference(weights: &[LayerWeights], hidden: usize, x: &[f32], inputs: usize) -> Vec<f64> {
        let s = |v: f64| 1.0 / (1.0 + (-v).exp());
        let mut sequence: Vec<Vec<f64>> = x
            .chunks(inputs)
            .map(|r| r.iter().map(|&v| f64::from(v)).collect())
            .collect();
        for (w_ih, w_hh, bias) in weights {
            let (mut h, mut c) = (vec![0.0; hidden], vec![0.0; hidden]);
            let mut outputs = Vec::new();
            for row in &sequence {
                let width = row.len();
                let pre: Vec<f64> = (0..4 * hidden)
                    .map(|g| {
                        f64::from(bias[g])
                            + (0..width)
                                .map(|k| f64::from(w_ih[g * width + k]) * row[k])
                                .sum::<f64>()
                            + (0..hidden)
                                .map(|k| f64::from(w_hh[g * hidden + k]) * h[k])
                                .sum::<f64>()
                    })
                    .collect();
                for u in 0..hidden {
                    c[u] = s(pre[hidden + u]) * c[u] + s(pre[u]) * pre[2 * hidden + u].tanh();
                    h[u] = s(pre[3 * hidden + u]) * c[u].tanh();
                }
                outputs.push(h.clone());
            }
            sequence = outputs;
        }
        sequence.pop().unwrap()
    }

    /// Values in [-1, 1) from a 64-bit linear congruential generator.
    fn uniform(state: &mut u64, len: usize) -> Vec<f32> {
        (0..len)
            .map(|_| {
                *state = state
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                ((*state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// A two-layer LSTM of random weights and those weights in the form
    /// [`reference`] takes.
    fn random_lstm(state: &mut u64, inputs: usize, hidden: usize) -> (Lstm, Vec<LayerWeights>) {
        let mut tensors = Vec::new();
        let mut weights = Vec::new();
        for k in 0..2 {
            let width = if k == 0 { inputs } else { hidden };
            let w_ih = uniform(state, 4 * hidden * width);
            let w_hh = uniform(state, 4 * hidden * hidden);
            let (b_ih, b_hh) = (uniform(state, 4 * hidden), uniform(state, 4 * hidden));
            let bias = b_ih.iter().zip(&b_hh).map(|(a, b)| a + b).collect();
            weights.push((w_ih.clone(), w_hh.clone(), bias));
            tensors.push((format!("l.weight_ih_l{k}"), vec![4 * hidden, width], w_ih));
            tensors.push((format!("l.weight_hh_l{k}"), vec![4 * hidden, hidden], w_hh));
            tensors.push((format!("l.bias_ih_l{k}"), vec![4 * hidden], b_ih));
            tensors.push((format!("l.bias_hh_l{k}"), vec![4 * hidden], b_hh));
        }
        let refs: Vec<(&str, Vec<usize>, Vec<f32>)> = tensors
            .iter()
            .map(|(n, s, v)| (n.as_str(), s.clone(), v.clone()))
            .collect();
        let lstm = Lstm::load(&mut Params::new(&file(&refs)), "l", inputs).unwrap();
        (lstm, weights)
    }

    /// A batch of sequences of mixed lengths (unsorted, with ties) gives
    /// every sequence its own final state, as if it ran alone.
    #[test]
    fn batch_of_mixed_lengths_matches_each_sequence_alone() {
        let (inputs, hidden, history) = (3, 5, 4);
        let mut state = 7u64;
        let (lstm, weights) = random_lstm(&mut state, inputs, hidden);
        let mut uniform = |len: usize| uniform(&mut state, len);

        let lengths = [2, 4, 1, 4, 3, 1];
        let x = uniform(lengths.len() * history * inputs);
        let mut out = vec![f32::NAN; lengths.len() * hidden];
        let mut scratch = LstmScratch::default();
        lstm.forward(&x, &lengths, history, &mut scratch, &mut out);
        for (i, &len) in lengths.iter().enumerate() {
            let rows = &x[i * history * inputs..(i * history + len) * inputs];
            assert_matches_reference(&weights, inputs, rows, &out[i * hidden..][..hidden], i);
        }
        // A smaller batch after a larger one reuses the buffers: the second
        // row of sequence 0 as a sequence of its own.
        let mut single = vec![0.0; hidden];
        lstm.forward(&x[inputs..], &[1], history, &mut scratch, &mut single);
        assert_matches_reference(&weights, inputs, &x[inputs..2 * inputs], &single, 0);
    }

    /// Sequence `i`'s final hidden state `got` (`[H]`) against the f64
    /// reference run of its `rows`.
    fn assert_matches_reference(
        weights: &[LayerWeights],
        inputs: usize,
        rows: &[f32],
        got: &[f32],
        i: usize,
    ) {
        let expected = reference(weights, got.len(), rows, inputs);
        for (u, (&e, &g)) in expected.iter().zip(got).enumerate() {
            let g = f64::from(g);
            assert!((g - e).abs() < 1e-5, "sequence {i} unit {u}: {g} vs {e}");
        }
    }

    /// More sequences than one batch holds run in several batches, each
    /// sequence still ending in its own row of the output, and the
    /// buffers stay within one batch's size.
    #[test]
    fn sequences_past_one_batch_run_in_bounded_batches() {
        let (inputs, hidden, history) = (3, 16, 64);
        let mut state = 11u64;
        let (lstm, weights) = random_lstm(&mut state, inputs, hidden);
        let limit = lstm.batch_limit(history);
        let count = limit + 3;
        // Lengths cycle through 1..=history, so both batches mix lengths.
        let lengths: Vec<usize> = (0..count).map(|i| 1 + (i * 7) % history).collect();
        let x = uniform(&mut state, count * history * inputs);
        let mut out = vec![f32::NAN; count * hidden];
        let mut scratch = LstmScratch::default();
        lstm.forward(&x, &lengths, history, &mut scratch, &mut out);
        assert!(out.iter().all(|v| v.is_finite()));
        // Both sides of the batch boundary and the last sequence.
        for i in (limit - 2..count).chain([0]) {
            let rows = &x[i * history * inputs..(i * history + lengths[i]) * inputs];
            assert_matches_reference(&weights, inputs, rows, &out[i * hidden..][..hidden], i);
        }
        let held = scratch.packed.len()
            + scratch.gates.len()
            + scratch.below.len()
            + scratch.above.len()
            + scratch.cell.len();
        assert!(held <= BATCH_FLOATS, "{held} floats held");
    }
}
