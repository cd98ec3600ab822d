//! Unit tests of the record format: round trip, documented layout, errors.

use super::*;
use crate::config::{ReportScore, SelectionGates};

fn settings() -> RunSettings {
    RunSettings {
        weights_sha256: [7; 32],
        weights_path: "weights/car_frame.safetensors".into(),
        config: Config {
            score_threshold: Some(1.5),
            ..Config::default()
        },
    }
}

fn bx(x: f64) -> Box3d {
    Box3d {
        x,
        y: 1.6,
        z: 20.0,
        l: 4.0,
        w: 1.7,
        h: 1.5,
        ry: -1.5,
    }
}

fn frames() -> Vec<(RecordedFrame, OutputFrame)> {
    let det = |x| RecordedDetection {
        box3d: bx(x),
        score: 7.25,
        bbox2d: Some([1.0, 2.0, 3.0, 4.0]),
    };
    let first = (
        RecordedFrame {
            detections: vec![det(0.5), det(-3.0)],
            calib: Some(Calib {
                p2: [
                    [700.5, 0.0, 600.25, 45.0],
                    [0.0, 700.5, 170.0, 0.2],
                    [0.0, 0.0, 1.0, 0.003],
                ],
                r0_rect: [[1.0, 0.01, 0.0], [-0.01, 1.0, 0.0], [0.0, 0.0, 1.0]],
                tr_velo_to_cam: [
                    [0.0, -1.0, 0.0, 0.1],
                    [0.0, 0.0, -1.0, -0.07],
                    [1.0, 0.0, 0.0, -0.27],
                ],
            }),
            image: Some(RgbImage {
                width: 2,
                height: 2,
                stride: 7,
                data: (0..14).collect(),
            }),
            lidar: Some(PointCloud {
                points: vec![[1.0, 2.0, 3.0, 0.5]],
            }),
        },
        OutputFrame {
            tracks: vec![OutputTrack {
                id: 1,
                box3d: bx(0.5),
                score: 7.25,
                box2d: Some([5.0, 6.0, 7.0, 8.0]),
                detection: 0,
            }],
            keep: vec![true, false],
            tau: Some(2.5),
            lambda: vec![],
            tracklet_ids: vec![],
            affinity: vec![],
            matches: vec![],
        },
    );
    let second = (
        RecordedFrame {
            detections: vec![det(0.6)],
            ..Default::default()
        },
        OutputFrame {
            tracks: vec![],
            keep: vec![true],
            tau: None,
            lambda: vec![0.75],
            tracklet_ids: vec![1, 2],
            affinity: vec![0.9, -0.0],
            matches: vec![(1, 0)],
        },
    );
    vec![first, second]
}

fn write(frames: &[(RecordedFrame, OutputFrame)]) -> (Vec<u8>, [u8; 32]) {
    let mut w = RecordWriter::new(Vec::new(), &settings()).unwrap();
    for (i, o) in frames {
        w.frame(i, o).unwrap();
    }
    w.finish().unwrap()
}

#[test]
fn round_trip_is_exact() {
    let frames = frames();
    let (bytes, digest) = write(&frames);
    let record = Record::parse(&bytes).unwrap();
    assert_eq!(record.settings, settings());
    assert_eq!(record.frames, frames);
    assert_eq!(record.outputs_sha256, digest);
    let mut h = OutputHasher::default();
    frames.iter().for_each(|(_, o)| h.add(o));
    assert_eq!(h.finish(), digest);
    // Negative zero survives as such.
    assert_eq!(
        record.frames[1].1.affinity[1].to_bits(),
        (-0.0f32).to_bits()
    );
}

#[test]
fn header_layout_is_as_documented() {
    let (bytes, _) = write(&[]);
    assert_eq!(&bytes[..8], b"ASRECORD");
    assert_eq!(&bytes[8..12], &[3, 0, 0, 0]);
    assert_eq!(&bytes[12..44], &[7u8; 32]);
    assert_eq!(&bytes[44..48], &29u32.to_le_bytes());
    assert_eq!(&bytes[48..77], b"weights/car_frame.safetensors");
    // history 5, lambda 0.1, score threshold present 1.5, no gate, ...
    assert_eq!(&bytes[77..81], &5u32.to_le_bytes());
    assert_eq!(&bytes[81..85], &0.1f32.to_le_bytes());
    assert_eq!(bytes[85], 1);
    assert_eq!(&bytes[86..90], &1.5f32.to_le_bytes());
    assert_eq!(bytes[90], 0);
    // ... then crop_size, num_points and the v2 choices (all, detection).
    assert_eq!(&bytes[103..111], &[84, 0, 0, 0, 0, 2, 0, 0]);
    assert_eq!(&bytes[111..113], &[0, 0]);
    // The header's checksum: the SHA-256 of every byte before it.
    assert_eq!(&bytes[113..145], &crate::io::sha256::digest(&bytes[..113]));
    assert_eq!(bytes[145], b'E');
    // End marker: 'E', zero frames, SHA-256 of nothing.
    let end = bytes.len() - 37;
    assert_eq!(bytes[end], b'E');
    assert_eq!(&bytes[end + 1..end + 5], &[0, 0, 0, 0]);
    assert_eq!(
        crate::io::sha256::hex(&bytes[end + 5..]),
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    );
}

/// Version-1 and version-2 records (no checksums; version 1 without the
/// v2 config bytes) still read, with the v2 settings at their defaults in
/// version 1; an out-of-range choice byte is an error.
#[test]
fn version_1_and_2_records_read_and_v2_choices_are_checked() {
    let mut settings = settings();
    settings.config.selection_gates = SelectionGates::Births;
    settings.config.report_score = ReportScore::Lambda;
    let (bytes, _) = RecordWriter::new(Vec::new(), &settings)
        .unwrap()
        .finish()
        .unwrap();
    let record = Record::parse(&bytes).unwrap();
    assert_eq!(record.settings, settings);
    assert!(record.is_checksummed());
    let mut bad = bytes.clone();
    bad[111] = 2;
    let err = Record::parse(&bad).unwrap_err();
    assert_eq!(err.offset, 111);
    assert!(err.to_string().contains("selection_gates"), "{err}");

    // Bytes 113..145 are the version-3 header checksum.
    let mut v2 = bytes[..113].to_vec();
    v2.extend_from_slice(&bytes[145..]);
    v2[8] = 2;
    let record = Record::parse(&v2).unwrap();
    assert_eq!((record.version, record.is_checksummed()), (2, false));
    assert_eq!(record.settings, settings);

    let mut v1 = bytes[..111].to_vec();
    v1.extend_from_slice(&bytes[145..]);
    v1[8] = 1;
    let record = Record::parse(&v1).unwrap();
    assert_eq!((record.version, record.is_checksummed()), (1, false));
    assert_eq!(record.settings.config.selection_gates, SelectionGates::All);
    assert_eq!(record.settings.config.report_score, ReportScore::Detection);
}

#[test]
fn every_truncation_is_a_clear_error() {
    let (bytes, _) = write(&frames());
    for len in 0..bytes.len() {
        let err = Record::parse(&bytes[..len]).unwrap_err();
        assert!(err.offset <= len, "{len}: {err}");
        assert!(err.to_string().contains("byte offset"), "{err}");
    }
}

#[test]
fn corruption_names_offset_and_frame() {
    let (bytes, _) = write(&frames());
    let mut bad = bytes.clone();
    bad[0] = b'X';
    assert_eq!(Record::parse(&bad).unwrap_err().offset, 0);

    // A flag byte of the first frame's calibration set to 2.
    let mut bad = bytes.clone();
    let header = 44 + 4 + 29 + 4 + 4 + 5 + 1 + 4 + 4 + 4 + 4 + 4 + 2 + 32;
    let calib_flag = header + 1 + 4 + 4 + 2 * (8 * 8 + 1 + 4 * 8);
    assert_eq!(bad[calib_flag], 1);
    bad[calib_flag] = 2;
    let err = Record::parse(&bad).unwrap_err();
    assert_eq!((err.offset, err.frame), (calib_flag, Some(0)));

    // A flipped bit in an input value that still decodes (the first
    // detection's score): frame 0's checksum fails, reported at its tag.
    let mut bad = bytes.clone();
    bad[header + 1 + 4 + 4 + 7 * 8] ^= 1;
    let err = Record::parse(&bad).unwrap_err();
    assert_eq!((err.offset, err.frame), (header, Some(0)));
    assert!(err.to_string().contains("corrupted record"), "{err}");
    assert!(err.problem.contains("SHA-256 of the frame"), "{err}");

    // max_age (before crop_size, num_points and the two choice bytes)
    // changed in the header: the header's checksum fails.
    let mut bad = bytes.clone();
    bad[header - 32 - 2 - 12] ^= 1;
    let err = Record::parse(&bad).unwrap_err();
    assert_eq!((err.offset, err.frame), (0, None));
    assert!(err.problem.contains("header"), "{err}");

    // A flipped bit in the last output value (before the last frame's
    // checksum and the 37-byte end marker) fails that frame's checksum.
    let mut bad = bytes.clone();
    let last = bad.len() - 37 - 32 - 1;
    bad[last] ^= 1;
    let err = Record::parse(&bad).unwrap_err();
    assert_eq!(err.frame, Some(1), "{err}");
    assert!(err.problem.contains("does not match its checksum"), "{err}");

    // A flipped bit in the stored outputs hash.
    let mut bad = bytes.clone();
    let hash_byte = bad.len() - 1;
    bad[hash_byte] ^= 1;
    let err = Record::parse(&bad).unwrap_err();
    assert_eq!((err.offset, err.frame), (bytes.len() - 32, None));
    assert!(err.problem.contains("outputs SHA-256"), "{err}");

    let mut long = bytes;
    long.push(0);
    assert!(Record::parse(&long)
        .unwrap_err()
        .problem
        .contains("after the end"));
}

#[test]
fn divergence_names_the_first_differing_field() {
    let (_, a) = frames().remove(1);
    assert_eq!(first_divergence(&a, &a), None);
    let mut b = a.clone();
    b.affinity[1] = 0.0; // -0.0 vs 0.0: different bits
    let d = first_divergence(&a, &b).unwrap();
    assert_eq!(d.field, "affinity[1, 0]");
    let mut c = a.clone();
    c.matches.clear();
    assert_eq!(first_divergence(&a, &c).unwrap().field, "matches.len");
    let (_, t) = frames().remove(0);
    let mut u = t.clone();
    u.tracks[0].box3d.ry += 1e-12;
    let d = first_divergence(&t, &u).unwrap();
    assert_eq!(d.field, "tracks[0].box3d.ry");
    assert!(d.expected.starts_with("-1.5"), "{d}");
}

#[test]
fn writer_refuses_inconsistent_affinity() {
    let mut w = RecordWriter::new(Vec::new(), &settings()).unwrap();
    let bad = OutputFrame {
        keep: vec![true],
        tracklet_ids: vec![1, 2],
        affinity: vec![0.5],
        ..Default::default()
    };
    assert!(w.frame(&RecordedFrame::default(), &bad).is_err());
}
