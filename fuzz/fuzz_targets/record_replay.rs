//! An arbitrary record through the parser and, when it parses, a replay of
//! its frames on the shipped model: errors or a divergence, never panics.
#![no_main]

use autoselect::io::record::{first_divergence, OutputFrame, Record};
use autoselect::session::{Session, Weights};
use libfuzzer_sys::fuzz_target;

static WEIGHTS: &[u8] = include_bytes!("../../weights/car_frame.safetensors");

fuzz_target!(|data: &[u8]| {
    let Ok(record) = Record::parse(data) else {
        return;
    };
    let weights = Weights::from_bytes(WEIGHTS.to_vec(), "car_frame").expect("shipped weights");
    let Ok(mut session) = Session::new(weights, record.settings.config.clone(), 0) else {
        return;
    };
    for (input, expected) in record.frames.iter().take(32) {
        match session.step_recorded(input) {
            Ok(output) => {
                if first_divergence(expected, &OutputFrame::from(output)).is_some() {
                    return;
                }
            }
            Err(_) => return,
        }
    }
});
