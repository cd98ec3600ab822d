//! Outputs are bit-identical at 1, 2 and 4 threads and on every run.

use crate::common::{model_bytes, Spec, SyntheticFrame};
use autoselect::Model;

#[derive(PartialEq, Debug)]
struct Outputs {
    trk: Vec<u32>,
    det: Vec<u32>,
    tau: Option<u32>,
    keep: Vec<bool>,
    affinity: Vec<u32>,
    matches: Vec<(usize, usize)>,
}

fn run(model: &Model, frame: &SyntheticFrame, threads: usize) -> Outputs {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut ws = model.workspace();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut config = model.config().clone();
        config.edge_gate_m = Some(25.0);
        model.forward(&frame.inputs(), &config, &mut ws).unwrap();
        Outputs {
            trk: bits(ws.trk_features()),
            det: bits(ws.det_features()),
            tau: ws.tau().map(f32::to_bits),
            keep: ws.keep().to_vec(),
            affinity: bits(ws.affinity()),
            matches: ws.matches().to_vec(),
        }
    })
}

#[test]
fn bit_identical_at_one_two_and_four_threads() {
    let model = Model::from_bytes(model_bytes(&Spec::narrow(), 11), "narrow").unwrap();
    let frame = SyntheticFrame::random(5, 9, 12, 5, 64, 32);
    let reference = run(&model, &frame, 1);
    assert!(
        reference.keep.iter().any(|&k| k),
        "the frame should keep some detections"
    );
    assert!(
        reference.affinity.iter().any(|&a| a != 0),
        "the frame should have edges"
    );
    for threads in [2, 4, 1, 4] {
        assert_eq!(run(&model, &frame, threads), reference, "{threads} threads");
    }
}

/// The image branch splits every layer over the pool by fixed chunks of
/// output channels (and, for batches, runs Winograd tiles): with stages
/// 32..80 channels wide a lone crop's layers split into 2 to 5 products,
/// and ten 64x64 crops take the Winograd path in the first three stages
/// (the variants chosen for the default 84x84: F(3x3), F(4x4), F(3x3));
/// the bits stay the same at any thread count either way.
#[test]
fn image_branch_split_over_threads_is_bit_identical() {
    let spec = Spec {
        appearance2d: Some((vec![32, 48, 64, 80], vec![1, 1, 1, 1], 16)),
        ..Spec::narrow()
    };
    let model = Model::from_bytes(model_bytes(&spec, 3), "wide image").unwrap();
    for (m, n) in [(1, 1), (3, 10)] {
        let frame = SyntheticFrame::random(7, m, n, 5, 16, 64);
        let reference = run(&model, &frame, 1);
        assert!(
            reference.det.iter().any(|&v| v != 0),
            "the crops should give features"
        );
        for threads in [2, 4] {
            assert_eq!(
                run(&model, &frame, threads),
                reference,
                "M = {m}, N = {n}, {threads} threads"
            );
        }
    }
}
