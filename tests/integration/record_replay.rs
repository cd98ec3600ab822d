//! Record and replay as a user runs them: `demo --record` then `replay` at
//! one and two threads (identical, exit 0), damaged records (truncated, a
//! flipped input or output byte, an edited header, other weights) refused
//! as corrupted with the byte offset or frame (exit 2), a consistently
//! edited record reported as a divergence (exit 1), and version-2 records
//! (no checksums) replayed as before.

use std::path::{Path, PathBuf};
use std::process::Command;

use autoselect::io::record::Record;
use autoselect::io::sha256::Sha256;

use crate::common::Scratch;

fn autoselect(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_autoselect"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code().unwrap(), text)
}

/// The shipped Car model.
fn weights() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("weights/car_frame.safetensors")
        .display()
        .to_string()
}

/// Records a 60-frame demo run; returns the record path and the outputs
/// hash the demo printed.
fn record(scratch: &Scratch, name: &str) -> (PathBuf, String) {
    let path = scratch.join(name);
    let (code, text) = autoselect(&[
        "demo",
        "--frames",
        "60",
        "--weights",
        &weights(),
        "--baseline-weights",
        "/nonexistent",
        "--record",
        path.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{text}");
    let hash = text
        .split("outputs SHA-256 ")
        .nth(1)
        .and_then(|s| s.get(..64))
        .unwrap_or_else(|| panic!("no hash in {text}"))
        .to_string();
    (path, hash)
}

#[test]
fn demo_record_replays_identically_at_one_and_two_threads() {
    let scratch = Scratch::new();
    let (path, hash) = record(&scratch, "demo.rec");
    let record = Record::parse(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(record.frames.len(), 60);
    assert!(record.frames.iter().all(|(i, _)| i.calib.is_some()));
    for threads in ["1", "2"] {
        let (code, text) = autoselect(&["replay", path.to_str().unwrap(), "--threads", threads]);
        assert_eq!(code, 0, "{text}");
        assert!(text.contains(&format!("outputs SHA-256: {hash}")), "{text}");
        assert!(text.contains("identical"), "{text}");
    }
}

#[test]
fn truncated_and_corrupted_records_are_refused_with_the_offset() {
    let scratch = Scratch::new();
    let (path, _) = record(&scratch, "damaged.rec");
    let bytes = std::fs::read(&path).unwrap();

    let cut = scratch.join("truncated.rec");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let (code, text) = autoselect(&["replay", cut.to_str().unwrap()]);
    assert_eq!(code, 2, "{text}");
    assert!(
        text.contains("byte offset") && text.contains("truncated"),
        "{text}"
    );
    assert!(text.contains("(frame "), "{text}");

    let mut bad = bytes.clone();
    bad[3] ^= 0x20;
    let magic = scratch.join("magic.rec");
    std::fs::write(&magic, &bad).unwrap();
    let (code, text) = autoselect(&["replay", magic.to_str().unwrap()]);
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("byte offset 0"), "{text}");

    // A flipped bit in the stored outputs hash.
    let mut bad = bytes.clone();
    let hash_byte = bytes.len() - 1;
    bad[hash_byte] ^= 1;
    let flipped = scratch.join("flipped.rec");
    std::fs::write(&flipped, &bad).unwrap();
    let (code, text) = autoselect(&["replay", flipped.to_str().unwrap()]);
    assert_eq!(code, 2, "{text}");
    assert!(
        text.contains(&format!("byte offset {}", bytes.len() - 32)),
        "{text}"
    );
    assert!(text.contains("SHA-256 does not match"), "{text}");

    // A flipped bit in the last frame's last output byte (a count or
    // value; the frame's 32-byte checksum and the 37-byte end marker follow
    // it): refused at or before that byte, naming frame 59.
    let mut bad = bytes;
    let last_output_byte = bad.len() - 37 - 32 - 1;
    bad[last_output_byte] ^= 1;
    std::fs::write(&flipped, &bad).unwrap();
    let (code, text) = autoselect(&["replay", flipped.to_str().unwrap()]);
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("(frame 59)"), "{text}");
}

/// Where the SHA-256 of `bytes[start..p]` is stored at `bytes[p..p + 32]`
/// (the documented layout: the header and each frame are followed by their
/// checksum), found by hashing every prefix rather than by decoding.
fn checksum_at(bytes: &[u8], start: usize) -> usize {
    let mut hash = Sha256::new();
    for p in start..bytes.len() - 32 {
        if hash.clone().finish() == bytes[p..p + 32] {
            return p;
        }
        hash.update(&bytes[p..p + 1]);
    }
    panic!("no checksum after byte {start}");
}

/// The byte ranges of a version-3 record's header and frames, each without
/// its checksum.
fn regions(bytes: &[u8]) -> (std::ops::Range<usize>, Vec<std::ops::Range<usize>>) {
    let header = 0..checksum_at(bytes, 0);
    let mut frames = Vec::new();
    let mut at = header.end + 32;
    while bytes[at] == b'F' {
        let end = checksum_at(bytes, at);
        frames.push(at..end);
        at = end + 32;
    }
    assert_eq!(bytes[at], b'E');
    (header, frames)
}

/// The same record in format version 2: no header or frame checksums.
fn as_version_2(bytes: &[u8]) -> Vec<u8> {
    let (header, frames) = regions(bytes);
    let mut v2 = bytes[header].to_vec();
    v2[8..12].copy_from_slice(&2u32.to_le_bytes());
    for frame in &frames {
        v2.extend_from_slice(&bytes[frame.clone()]);
    }
    v2.extend_from_slice(&bytes[frames.last().unwrap().end + 32..]);
    v2
}

/// Frame 10's first detection's x, its first reported track's x and the
/// header's max_age, each changed: every one is reported as a corrupted
/// record (exit 2) naming the header or frame, never as a divergence.
#[test]
fn damaged_inputs_outputs_and_config_read_as_a_corrupted_record() {
    let scratch = Scratch::new();
    let (path, _) = record(&scratch, "checksums.rec");
    let bytes = std::fs::read(&path).unwrap();
    let (header, frames) = regions(&bytes);
    assert_eq!(frames.len(), 60);
    let frame = frames[10].start;
    // Tag, index, then the detection count (at least one detection).
    assert_eq!(&bytes[frame + 1..frame + 5], &10u32.to_le_bytes());
    assert_ne!(&bytes[frame + 5..frame + 9], &[0; 4]);
    let recorded = Record::parse(&bytes).unwrap();
    // The output ends the frame: track count, then the first track's id
    // and box (x first).
    let output = &recorded.frames[10].1;
    assert!(!output.tracks.is_empty());
    let output_start = frames[10].end - autoselect::io::record::encode_output(output).len();
    let track_x_byte = output_start + 4 + 8 + 5;
    // max_age u32, then crop_size, num_points (u32) and two choice bytes.
    let max_age = header.end - 2 - 3 * 4;
    assert_eq!(
        &bytes[max_age..max_age + 4],
        &recorded.settings.config.max_age.to_le_bytes()
    );
    assert_ne!(recorded.settings.config.max_age, 0);

    let in_frame_10 =
        format!("corrupted record at byte offset {frame} (frame 10): the SHA-256 of the frame");
    let in_header = "corrupted record at byte offset 0: the SHA-256 of the header".to_string();
    let x_byte = frame + 9 + 5;
    for (name, at, new, needle) in [
        (
            "input.rec",
            x_byte,
            vec![bytes[x_byte] ^ 0x10],
            &in_frame_10,
        ),
        (
            "output.rec",
            track_x_byte,
            vec![bytes[track_x_byte] ^ 0x10],
            &in_frame_10,
        ),
        ("max_age.rec", max_age, vec![0; 4], &in_header),
    ] {
        let mut bad = bytes.clone();
        bad[at..at + new.len()].copy_from_slice(&new);
        let path = scratch.join(name);
        std::fs::write(&path, bad).unwrap();
        let (code, text) = autoselect(&["replay", path.to_str().unwrap()]);
        assert_eq!(code, 2, "{name}: {text}");
        assert!(text.contains(needle.as_str()), "{name}: {text}");
        assert!(!text.contains("DIVERGED"), "{name}: {text}");
    }
}

/// A version-2 record replays exactly as before (identical, the same
/// outputs hash), says it carries no checksums, and still reports a changed
/// input as the divergence it causes.
#[test]
fn version_2_records_replay_as_before() {
    let scratch = Scratch::new();
    let (path, hash) = record(&scratch, "v3.rec");
    let bytes = std::fs::read(&path).unwrap();
    let v2 = as_version_2(&bytes);
    assert_eq!(v2.len(), bytes.len() - 61 * 32);
    let v2_path = scratch.join("v2.rec");
    std::fs::write(&v2_path, &v2).unwrap();
    let (code, text) = autoselect(&["replay", v2_path.to_str().unwrap()]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains(&format!("outputs SHA-256: {hash}")), "{text}");
    assert!(text.contains("identical"), "{text}");
    assert!(
        text.contains("a version-2 record has no checksums over its inputs and config"),
        "{text}"
    );

    // Frame 10 starts 11 checksums earlier than in the version-3 file.
    let frame = regions(&bytes).1[10].start - 11 * 32;
    let mut bad = v2;
    assert_eq!(bad[frame], b'F');
    bad[frame + 9 + 5] ^= 0x10;
    std::fs::write(&v2_path, &bad).unwrap();
    let (code, text) = autoselect(&["replay", v2_path.to_str().unwrap()]);
    assert_eq!(code, 1, "{text}");
    assert!(text.contains("DIVERGED at frame 10"), "{text}");
}

#[test]
fn replay_reports_the_first_divergence() {
    let scratch = Scratch::new();
    let (path, _) = record(&scratch, "diverge.rec");
    let mut record = Record::parse(&std::fs::read(&path).unwrap()).unwrap();
    // Pretend frame 7 had recorded a different score for its first track
    // (or, with no track, one more tracklet), then re-encode.
    let (_, out) = &mut record.frames[7];
    let field = match out.tracks.first_mut() {
        Some(t) => {
            t.score += 1.0;
            "tracks[0].score"
        }
        None => {
            out.tracklet_ids.push(u64::MAX);
            out.affinity
                .extend(std::iter::repeat_n(0.0, out.keep.len()));
            "tracklets.len"
        }
    };
    let mut w = autoselect::io::record::RecordWriter::new(Vec::new(), &record.settings).unwrap();
    for (i, o) in &record.frames {
        w.frame(i, o).unwrap();
    }
    let (bytes, _) = w.finish().unwrap();
    let edited = scratch.join("edited.rec");
    std::fs::write(&edited, bytes).unwrap();
    let (code, text) = autoselect(&["replay", edited.to_str().unwrap()]);
    assert_eq!(code, 1, "{text}");
    assert!(
        text.contains(&format!("DIVERGED at frame 7: {field}: expected")),
        "{text}"
    );
}

#[test]
fn replay_refuses_other_weights() {
    let scratch = Scratch::new();
    let (path, _) = record(&scratch, "weights.rec");
    let other = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/motion2d_instance/weights.safetensors");
    let (code, text) = autoselect(&[
        "replay",
        path.to_str().unwrap(),
        "--weights",
        other.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("differs from the record's"), "{text}");
}

#[test]
fn track_record_on_kitti_replays_identically() {
    let scratch = Scratch::new();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti");
    let seqmap = scratch.join("two.seqmap");
    std::fs::write(
        &seqmap,
        "0000 empty 000000 000154\n0003 empty 000000 000144\n",
    )
    .unwrap();
    let base = scratch.join("kitti.rec");
    let out = scratch.join("results");
    let w = weights();
    let track = |tracker: &[&str]| {
        let mut args = crate::common::track_args(&data, &seqmap, "Car", &out);
        args.extend(["--record", base.to_str().unwrap()]);
        args.extend_from_slice(tracker);
        autoselect(&args)
    };
    let (code, text) = track(&["--tracker", "autoselect", "--weights", &w]);
    assert_eq!(code, 0, "{text}");
    // Two sequences: one record each, named after the sequence.
    for (seq, frames) in [("0000", 154), ("0003", 144)] {
        let path = scratch.join(&format!("kitti.{seq}.rec"));
        let record = Record::parse(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(record.frames.len(), frames);
        assert!(record
            .settings
            .weights_path
            .ends_with("car_frame.safetensors"));
        let (code, text) = autoselect(&["replay", path.to_str().unwrap(), "--threads", "2"]);
        assert_eq!(code, 0, "{text}");
        assert!(text.contains("identical"), "{text}");
    }
    // The Kalman tracker has nothing to record.
    let (code, text) = track(&["--tracker", "kalman"]);
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("cannot be recorded"), "{text}");
}
