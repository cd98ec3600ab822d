//! The KITTI text parsers (detections, labels, results, calibration,
//! seqmap, grouping by frame) on arbitrary text: errors, never panics.
#![no_main]

use std::path::Path;

use autoselect::kitti;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&selector, rest)) = data.split_first() else {
        return;
    };
    let text = String::from_utf8_lossy(rest);
    let path = Path::new("fuzz.txt");
    match selector % 5 {
        0 => {
            if let Ok(detections) = kitti::parse_detections(&text, path) {
                let _ = kitti::group_by_frame(detections, 64, path);
            }
        }
        1 => {
            let _ = kitti::parse_label_lines(&text, path, false);
        }
        2 => {
            let _ = kitti::parse_label_lines(&text, path, true);
        }
        3 => {
            let _ = kitti::parse_calib(&text, path);
        }
        _ => {
            let _ = kitti::parse_seqmap(&text, path);
        }
    }
});
