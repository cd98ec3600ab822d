//! Seeded random models and frames that follow the contract, built in
//! memory: the paper-size model of `autoselect bench --paper-size` and the
//! criterion benches, and the synthetic weights of the loader, determinism
//! and allocation tests. (Golden numbers come from the PyTorch fixtures,
//! never from here.)

use std::collections::HashMap;

use safetensors::tensor::TensorView;
use safetensors::Dtype;

/// SplitMix64 (Steele, Lea, Flood 2014): tiny, fast, and fully determined by
/// its 64-bit state. The demo scene adds its distributions
/// (`kitti::scene`).
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform f32 in `[lo, hi)` from 24 random bits.
    pub fn uniform_f32(&mut self, lo: f32, hi: f32) -> f32 {
        let unit = (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        lo + (hi - lo) * unit
    }

    /// `len` values of [`Rng::uniform_f32`].
    pub fn vec_f32(&mut self, len: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..len).map(|_| self.uniform_f32(lo, hi)).collect()
    }
}

pub type Tensors = Vec<(String, Vec<usize>, Vec<f32>)>;

/// What the synthetic model contains.
#[derive(Clone)]
pub struct Spec {
    pub motion3d: Option<usize>,
    pub appearance3d: Option<usize>,
    pub motion2d: Option<usize>,
    /// (stage widths, blocks per stage, fc width)
    pub appearance2d: Option<(Vec<usize>, Vec<usize>, usize)>,
    pub gnn: Vec<usize>,
    pub edge_hidden: usize,
    pub selection: &'static str,
}

impl Spec {
    /// Every branch, narrow widths, ResNet-18 layout.
    pub fn narrow() -> Self {
        Spec {
            motion3d: Some(8),
            appearance3d: Some(8),
            motion2d: Some(8),
            appearance2d: Some((vec![4, 8, 8, 16], vec![2, 2, 2, 2], 8)),
            gnn: vec![16, 12],
            edge_hidden: 8,
            selection: "frame",
        }
    }

    /// The paper's sizes: D = 128 (four branches of 32), ResNet-34, L = 4.
    pub fn paper() -> Self {
        Spec {
            motion3d: Some(32),
            appearance3d: Some(32),
            motion2d: Some(32),
            appearance2d: Some((vec![64, 128, 256, 512], vec![3, 4, 6, 3], 32)),
            gnn: vec![128, 128, 128, 128],
            edge_hidden: 64,
            selection: "frame",
        }
    }

    pub fn width(&self) -> usize {
        self.motion3d.unwrap_or(0)
            + self.appearance3d.unwrap_or(0)
            + self.motion2d.unwrap_or(0)
            + self.appearance2d.as_ref().map_or(0, |a| a.2)
    }
}

fn linear(t: &mut Tensors, rng: &mut Rng, name: &str, out: usize, inp: usize, bias: bool) {
    let bound = 1.0 / (inp as f32).sqrt();
    t.push((
        format!("{name}.weight"),
        vec![out, inp],
        rng.vec_f32(out * inp, -bound, bound),
    ));
    if bias {
        t.push((
            format!("{name}.bias"),
            vec![out],
            rng.vec_f32(out, -bound, bound),
        ));
    }
}

fn batch_norm(t: &mut Tensors, rng: &mut Rng, name: &str, c: usize) {
    t.push((format!("{name}.weight"), vec![c], rng.vec_f32(c, 0.5, 1.5)));
    t.push((format!("{name}.bias"), vec![c], rng.vec_f32(c, -0.2, 0.2)));
    t.push((
        format!("{name}.running_mean"),
        vec![c],
        rng.vec_f32(c, -0.2, 0.2),
    ));
    t.push((
        format!("{name}.running_var"),
        vec![c],
        rng.vec_f32(c, 0.5, 2.0),
    ));
}

fn conv(t: &mut Tensors, rng: &mut Rng, name: &str, out: usize, inp: usize, k: usize) {
    let bound = (2.0 / (inp * k * k) as f32).sqrt();
    t.push((
        format!("{name}.weight"),
        vec![out, inp, k, k],
        rng.vec_f32(out * inp * k * k, -bound, bound),
    ));
}

fn lstm(t: &mut Tensors, rng: &mut Rng, name: &str, inp: usize, hidden: usize) {
    let bound = 1.0 / (hidden as f32).sqrt();
    for layer in 0..2 {
        let width = if layer == 0 { inp } else { hidden };
        let g = 4 * hidden;
        t.push((
            format!("{name}.weight_ih_l{layer}"),
            vec![g, width],
            rng.vec_f32(g * width, -bound, bound),
        ));
        t.push((
            format!("{name}.weight_hh_l{layer}"),
            vec![g, hidden],
            rng.vec_f32(g * hidden, -bound, bound),
        ));
        t.push((
            format!("{name}.bias_ih_l{layer}"),
            vec![g],
            rng.vec_f32(g, -bound, bound),
        ));
        t.push((
            format!("{name}.bias_hh_l{layer}"),
            vec![g],
            rng.vec_f32(g, -bound, bound),
        ));
    }
}

/// All tensors of a model following the contract.
pub fn model_tensors(spec: &Spec, seed: u64) -> Tensors {
    let mut rng = Rng::new(seed);
    let norm = |name: &str, values: Vec<f32>| (name.to_string(), vec![values.len()], values);
    let mut t = vec![
        norm(
            "norm.box3d.mean",
            vec![0.0, 1.5, 25.0, 4.0, 1.6, 1.5, 0.0, 4.0],
        ),
        norm(
            "norm.box3d.std",
            vec![10.0, 0.5, 12.0, 0.5, 0.2, 0.2, 1.8, 3.0],
        ),
        norm("norm.box2d.mean", vec![620.0, 190.0, 90.0, 60.0]),
        norm("norm.box2d.std", vec![300.0, 30.0, 60.0, 40.0]),
        norm("norm.image.mean", vec![0.485, 0.456, 0.406]),
        norm("norm.image.std", vec![0.229, 0.224, 0.225]),
    ];
    for (name, inp, width) in [
        ("motion3d", 8, spec.motion3d),
        ("motion2d", 4, spec.motion2d),
    ] {
        if let Some(w) = width {
            lstm(&mut t, &mut rng, &format!("{name}.lstm"), inp, w);
            linear(&mut t, &mut rng, &format!("{name}.mlp.0"), w / 2, inp, true);
            linear(&mut t, &mut rng, &format!("{name}.mlp.2"), w, w / 2, true);
        }
    }
    if let Some(w) = spec.appearance3d {
        let widths = [4, 16, 32, 64, 128];
        for k in 0..4 {
            let name = format!("appearance3d.point.{k}");
            linear(
                &mut t,
                &mut rng,
                &format!("{name}.conv"),
                widths[k + 1],
                widths[k],
                true,
            );
            let last = t.len() - 2;
            t[last].1.push(1); // Conv1d weight [out, in, 1]
            batch_norm(&mut t, &mut rng, &format!("{name}.bn"), widths[k + 1]);
        }
        linear(&mut t, &mut rng, "appearance3d.head.0", 64, 128, true);
        batch_norm(&mut t, &mut rng, "appearance3d.head.1", 64);
        linear(&mut t, &mut rng, "appearance3d.head.3", w, 64, true);
    }
    if let Some((widths, blocks, fc)) = &spec.appearance2d {
        let p = "appearance2d.backbone";
        conv(&mut t, &mut rng, &format!("{p}.conv1"), widths[0], 3, 7);
        batch_norm(&mut t, &mut rng, &format!("{p}.bn1"), widths[0]);
        let mut channels = widths[0];
        for (s, (&w, &count)) in widths.iter().zip(blocks).enumerate() {
            for b in 0..count {
                let name = format!("{p}.layer{}.{b}", s + 1);
                conv(&mut t, &mut rng, &format!("{name}.conv1"), w, channels, 3);
                batch_norm(&mut t, &mut rng, &format!("{name}.bn1"), w);
                conv(&mut t, &mut rng, &format!("{name}.conv2"), w, w, 3);
                batch_norm(&mut t, &mut rng, &format!("{name}.bn2"), w);
                if b == 0 && (s > 0 || channels != w) {
                    conv(
                        &mut t,
                        &mut rng,
                        &format!("{name}.downsample.0"),
                        w,
                        channels,
                        1,
                    );
                    batch_norm(&mut t, &mut rng, &format!("{name}.downsample.1"), w);
                }
                channels = w;
            }
        }
        linear(&mut t, &mut rng, "appearance2d.fc", *fc, channels, true);
    }
    let d = spec.width();
    match spec.selection {
        "frame" | "instance" => {
            let inputs = if spec.selection == "frame" { d } else { 2 * d };
            let p = format!("select.{}", spec.selection);
            linear(&mut t, &mut rng, &format!("{p}.0"), 32, inputs, true);
            linear(&mut t, &mut rng, &format!("{p}.2"), 8, 32, true);
            linear(&mut t, &mut rng, &format!("{p}.4"), 1, 8, true);
        }
        _ => {}
    }
    let mut width = d;
    for (l, &w) in spec.gnn.iter().enumerate() {
        linear(
            &mut t,
            &mut rng,
            &format!("gnn.layers.{l}.self"),
            w,
            width,
            true,
        );
        linear(
            &mut t,
            &mut rng,
            &format!("gnn.layers.{l}.neighbor"),
            w,
            width,
            false,
        );
        linear(
            &mut t,
            &mut rng,
            &format!("gnn.edges.{l}.0"),
            spec.edge_hidden,
            w,
            true,
        );
        linear(
            &mut t,
            &mut rng,
            &format!("gnn.edges.{l}.2"),
            1,
            spec.edge_hidden,
            true,
        );
        width = w;
    }
    t
}

pub fn metadata(selection: &str) -> HashMap<String, String> {
    [
        ("format", "autoselect-mot"),
        ("version", "1"),
        ("class", "Car"),
        ("selection", selection),
        ("edge_gate_m", "5.0"),
        ("score_threshold", "2.0"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

/// Serialises tensors (F32) with the given metadata.
pub fn serialize(tensors: &Tensors, metadata: Option<HashMap<String, String>>) -> Vec<u8> {
    serialize_with_counters(tensors, &[], metadata)
}

/// Like [`serialize`], plus scalar I64 tensors (BatchNorm's
/// `num_batches_tracked`) under the given names.
pub fn serialize_with_counters(
    tensors: &Tensors,
    counters: &[String],
    metadata: Option<HashMap<String, String>>,
) -> Vec<u8> {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect())
        .collect();
    let counter = 100i64.to_le_bytes();
    let views: Vec<(String, TensorView)> = tensors
        .iter()
        .zip(&bytes)
        .map(|((n, s, _), b)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
            )
        })
        .chain(counters.iter().map(|n| {
            (
                n.clone(),
                TensorView::new(Dtype::I64, vec![], &counter[..]).unwrap(),
            )
        }))
        .collect();
    safetensors::serialize(views, metadata).unwrap()
}

/// A whole weights file for `spec`.
pub fn model_bytes(spec: &Spec, seed: u64) -> Vec<u8> {
    serialize(&model_tensors(spec, seed), Some(metadata(spec.selection)))
}

/// Owned frame inputs with plausible KITTI-like boxes.
pub struct SyntheticFrame {
    pub history: usize,
    pub trk_len: Vec<usize>,
    pub trk_box3d: Vec<f32>,
    pub trk_box2d: Vec<f32>,
    pub trk_points: Vec<f32>,
    pub trk_crop: Vec<f32>,
    pub det_box3d: Vec<f32>,
    pub det_box2d: Vec<f32>,
    pub det_points: Vec<f32>,
    pub det_crop: Vec<f32>,
    pub num_points: usize,
    pub crop_size: usize,
}

fn box3d(rng: &mut Rng) -> Vec<f32> {
    vec![
        rng.uniform_f32(-15.0, 15.0),
        rng.uniform_f32(1.0, 2.0),
        rng.uniform_f32(5.0, 45.0),
        rng.uniform_f32(3.5, 4.8),
        rng.uniform_f32(1.5, 1.9),
        rng.uniform_f32(1.4, 1.7),
        rng.uniform_f32(-3.1, 3.1),
        rng.uniform_f32(-1.0, 16.0),
    ]
}

impl SyntheticFrame {
    pub fn random(
        seed: u64,
        m: usize,
        n: usize,
        history: usize,
        num_points: usize,
        crop_size: usize,
    ) -> Self {
        let mut rng = Rng::new(seed);
        let trk_len: Vec<usize> = (0..m).map(|i| 1 + i % history).collect();
        let trk_box3d = (0..m * history).flat_map(|_| box3d(&mut rng)).collect();
        let det_box3d = (0..n).flat_map(|_| box3d(&mut rng)).collect();
        SyntheticFrame {
            history,
            trk_len,
            trk_box3d,
            trk_box2d: rng.vec_f32(m * history * 4, 50.0, 600.0),
            trk_points: rng.vec_f32(m * num_points * 4, -2.0, 2.0),
            trk_crop: rng.vec_f32(m * 3 * crop_size * crop_size, 0.0, 1.0),
            det_box3d,
            det_box2d: rng.vec_f32(n * 4, 50.0, 600.0),
            det_points: rng.vec_f32(n * num_points * 4, -2.0, 2.0),
            det_crop: rng.vec_f32(n * 3 * crop_size * crop_size, 0.0, 1.0),
            num_points,
            crop_size,
        }
    }

    pub fn inputs(&self) -> crate::engine::model::NetworkInputs<'_> {
        crate::engine::model::NetworkInputs {
            history: self.history,
            trk_len: &self.trk_len,
            trk_box3d: &self.trk_box3d,
            trk_box2d: Some(&self.trk_box2d),
            trk_points: Some(&self.trk_points),
            trk_crop: Some(&self.trk_crop),
            trk_appearance3d: None,
            trk_appearance2d: None,
            det_box3d: &self.det_box3d,
            det_box2d: Some(&self.det_box2d),
            det_points: Some(&self.det_points),
            det_crop: Some(&self.det_crop),
            num_points: self.num_points,
            crop_size: self.crop_size,
        }
    }
}
