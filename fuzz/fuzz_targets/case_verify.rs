//! An arbitrary golden case file through `verify` against the shipped
//! model: errors or a report, never panics, aborts or hangs.
#![no_main]

use std::sync::OnceLock;

use autoselect::engine::weights::TensorFile;
use autoselect::io::case::{verify, Case};
use autoselect::Model;
use libfuzzer_sys::fuzz_target;

static WEIGHTS: &[u8] = include_bytes!("../../weights/car_frame.safetensors");

fuzz_target!(|data: &[u8]| {
    let Ok(file) = TensorFile::from_bytes(data.to_vec(), "fuzz.case") else {
        return;
    };
    let Ok(case) = Case::from_file(file) else {
        return;
    };
    // Loaded once: verify only reads the model.
    static MODEL: OnceLock<Model> = OnceLock::new();
    let model = MODEL.get_or_init(|| {
        Model::from_bytes(WEIGHTS.to_vec(), "car_frame").expect("shipped weights load")
    });
    let _ = verify(model, &case, &mut model.workspace());
});
