//! Forward-pass input handling: cached tracklet appearance equals
//! recomputation from crops, and every missing or malformed input a present
//! branch needs is an error naming the field.

use crate::common::{model_bytes, Spec, SyntheticFrame};
use autoselect::{Branch, Model, NetworkInputs};

fn model() -> Model {
    Model::from_bytes(model_bytes(&Spec::narrow(), 21), "narrow").unwrap()
}

fn columns(model: &Model, features: &[f32], branch: Branch) -> Vec<f32> {
    let &(_, start, width) = model
        .branches()
        .iter()
        .find(|(b, _, _)| *b == branch)
        .unwrap();
    features
        .chunks_exact(model.feature_width())
        .flat_map(|row| &row[start..start + width])
        .copied()
        .collect()
}

#[test]
fn cached_appearance_gives_the_same_bits_as_crops() {
    let model = model();
    let frame = SyntheticFrame::random(8, 6, 7, 5, 48, 32);
    let config = model.config().clone();
    let mut ws = model.workspace();
    model.forward(&frame.inputs(), &config, &mut ws).unwrap();
    let (features, affinity, matches) = (
        ws.trk_features().to_vec(),
        ws.affinity().to_vec(),
        ws.matches().to_vec(),
    );
    let points = columns(&model, &features, Branch::Appearance3d);
    let crops = columns(&model, &features, Branch::Appearance2d);
    let cached = NetworkInputs {
        trk_points: None,
        trk_crop: None,
        trk_appearance3d: Some(&points),
        trk_appearance2d: Some(&crops),
        ..frame.inputs()
    };
    model.forward(&cached, &config, &mut ws).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(ws.trk_features()), bits(&features));
    assert_eq!(bits(ws.affinity()), bits(&affinity));
    assert_eq!(ws.matches(), &matches[..]);
}

fn error(model: &Model, inputs: &NetworkInputs) -> String {
    let mut ws = model.workspace();
    model
        .forward(inputs, model.config(), &mut ws)
        .unwrap_err()
        .to_string()
}

#[test]
fn missing_or_malformed_inputs_name_the_field() {
    let model = model();
    let frame = SyntheticFrame::random(9, 3, 4, 5, 16, 32);
    let base = frame.inputs();
    let cases: Vec<(NetworkInputs, &str)> = vec![
        (
            NetworkInputs {
                det_crop: None,
                ..base
            },
            "det.crop",
        ),
        (
            NetworkInputs {
                trk_points: None,
                ..base
            },
            "trk.points",
        ),
        (
            NetworkInputs {
                det_box2d: None,
                ..base
            },
            "det.box2d",
        ),
        (
            NetworkInputs {
                det_box3d: &frame.det_box3d[..7],
                ..base
            },
            "det.box3d",
        ),
        (
            NetworkInputs {
                trk_len: &[1, 0, 2],
                ..base
            },
            "trk.len",
        ),
        (
            NetworkInputs {
                trk_len: &[1, 6, 2],
                ..base
            },
            "trk.len",
        ),
        (
            NetworkInputs {
                crop_size: 1,
                ..base
            },
            "trk.crop",
        ),
        (
            NetworkInputs {
                num_points: 0,
                ..base
            },
            "det.points",
        ),
        (
            NetworkInputs {
                trk_appearance2d: Some(&[0.0; 3]),
                ..base
            },
            "trk.appearance2d",
        ),
    ];
    for (inputs, field) in cases {
        let message = error(&model, &inputs);
        assert!(message.contains(field), "`{message}` does not name {field}");
    }
    let mut nan_box = frame.det_box3d.clone();
    nan_box[10] = f32::NAN;
    let message = error(
        &model,
        &NetworkInputs {
            det_box3d: &nan_box,
            ..base
        },
    );
    assert!(
        message.contains("det.box3d") && message.contains("non-finite"),
        "{message}"
    );
}

#[test]
fn a_workspace_serves_only_the_model_that_made_it() {
    let (first, second) = (model(), model());
    let frame = SyntheticFrame::random(3, 2, 2, 3, 48, 32);
    let mut ws = first.workspace();
    first
        .forward(&frame.inputs(), first.config(), &mut ws)
        .unwrap();
    let err = second
        .forward(&frame.inputs(), second.config(), &mut ws)
        .unwrap_err()
        .to_string();
    assert!(err.contains("workspace"), "{err}");
}
