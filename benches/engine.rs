//! Criterion benches of the engine's heavy stages at the paper's sizes,
//! with seeded random weights built in memory (no large files), and of the
//! LSTM's recurrent product on its two kernels.

#[path = "../tests/common/mod.rs"]
mod common;

use autoselect::engine::gnn::{Gnn, GnnScratch};
use autoselect::engine::kernels;
use autoselect::engine::layers::Params;
use autoselect::engine::weights::TensorFile;
use autoselect::Model;
use common::{model_bytes, model_tensors, serialize, Spec, SyntheticFrame};
use criterion::{criterion_group, criterion_main, Criterion};

fn only(spec: Spec) -> Spec {
    Spec {
        gnn: vec![32],
        edge_hidden: 16,
        ..spec
    }
}

fn bench_branch(
    c: &mut Criterion,
    name: &str,
    spec: Spec,
    m: usize,
    n: usize,
    points: usize,
    crop: usize,
) {
    let model = Model::from_bytes(model_bytes(&spec, 1), name).unwrap();
    let frame = SyntheticFrame::random(2, m, n, 5, points, crop);
    let mut ws = model.workspace();
    let config = model.config().clone();
    c.bench_function(name, |b| {
        b.iter(|| model.forward(&frame.inputs(), &config, &mut ws).unwrap())
    });
}

fn stages(c: &mut Criterion) {
    let none = Spec {
        motion3d: None,
        appearance3d: None,
        motion2d: None,
        appearance2d: None,
        ..Spec::paper()
    };
    bench_branch(
        c,
        "lstm_30_tracklets_h5_hidden32",
        only(Spec {
            motion3d: Some(32),
            ..none.clone()
        }),
        30,
        0,
        1,
        1,
    );
    bench_branch(
        c,
        "pointnet_20_objects_512_points",
        only(Spec {
            appearance3d: Some(32),
            ..none.clone()
        }),
        0,
        20,
        512,
        1,
    );
    bench_branch(
        c,
        "resnet34_paper_widths_8_crops_84",
        only(Spec {
            appearance2d: Spec::paper().appearance2d,
            ..none.clone()
        }),
        0,
        8,
        1,
        84,
    );

    // The GNN alone: M = N = 20 nodes at D = 128, four layers, every pair an edge.
    let tensors: common::Tensors = model_tensors(&Spec::paper(), 3)
        .into_iter()
        .filter(|(n, _, _)| n.starts_with("gnn."))
        .collect();
    let file = TensorFile::from_bytes(serialize(&tensors, None), "gnn").unwrap();
    let gnn = Gnn::load(&mut Params::new(&file), 128, autoselect::Version::V1).unwrap();
    let mut rng = common::Rng::new(4);
    let (trk, det) = (
        rng.vec_f32(20 * 128, -1.0, 1.0),
        rng.vec_f32(20 * 128, -1.0, 1.0),
    );
    let edges = vec![true; 400];
    let mut affinity = vec![0.0; 400];
    let mut scratch = GnnScratch::default();
    c.bench_function("gnn_m20_n20_d128_l4", |b| {
        b.iter(|| {
            gnn.forward(&trk, &det, &edges, &[], &mut scratch, &mut affinity)
                .unwrap()
        })
    });

    bench_branch(
        c,
        "frame_paper_size_m20_n20_all_branches",
        Spec::paper(),
        20,
        20,
        512,
        84,
    );
}

/// The LSTM's recurrent product at the shipped width (H = 32, 4H = 128) on
/// the few-row kernel and on faer (which packs the weight on every call),
/// for a frame's usual numbers of running tracklets.
fn recurrent_product(c: &mut Criterion) {
    let (hidden, gates) = (32, 128);
    let mut rng = common::Rng::new(5);
    let weight = rng.vec_f32(gates * hidden, -1.0, 1.0);
    let transposed = kernels::transposed(&weight, gates);
    for rows in [1, 4, 12, 30] {
        let x = rng.vec_f32(rows * hidden, -1.0, 1.0);
        let mut y = vec![0.0; rows * gates];
        c.bench_function(&format!("recurrent_product_{rows}_rows_kernel"), |b| {
            b.iter(|| kernels::add_transposed_product(&x, &transposed, rows, &mut y))
        });
        c.bench_function(&format!("recurrent_product_{rows}_rows_faer"), |b| {
            b.iter(|| kernels::linear(&weight, None, &x, rows, &mut y))
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = stages, recurrent_product
}
criterion_main!(benches);
