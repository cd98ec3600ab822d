use super::*;

fn p() -> &'static Path {
    Path::new("mem.txt")
}

#[test]
fn detection_line_parses_every_field() {
    let text = "3,2,1.5,2.5,100.0,80.25,4.5,1.6,1.7,3.9,-2.0,1.5,20.0,0.3,-0.2\n";
    let d = parse_detections(text, p()).unwrap();
    assert_eq!(d.len(), 1);
    let d = &d[0];
    assert_eq!(d.frame, 3);
    assert_eq!(d.class, ObjectClass::Car);
    assert_eq!(d.bbox2d, [1.5, 2.5, 100.0, 80.25]);
    assert_eq!(d.score, 4.5);
    assert_eq!(
        d.box3d,
        Box3d {
            x: -2.0,
            y: 1.5,
            z: 20.0,
            l: 3.9,
            w: 1.7,
            h: 1.6,
            ry: 0.3
        }
    );
    assert_eq!(d.alpha, -0.2);
    assert_eq!(d.line, 1);
}

#[test]
fn detection_errors_name_file_line_and_field() {
    let text = "0,2,1,2,3,4,5,1,1,1,0,0,10,0,0\n\n0,2,1,2,3,4,oops,1,1,1,0,0,10,0,0\n";
    let e = parse_detections(text, Path::new("dets/0007.txt")).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("dets/0007.txt:3"), "{msg}");
    assert!(msg.contains("field 7 (score)"), "{msg}");
    let e = parse_detections("0,2,1,2\n", p()).unwrap_err();
    assert!(matches!(
        e,
        KittiError::FieldCount {
            line: 1,
            found: 4,
            ..
        }
    ));
    let e = parse_detections("0,7,1,2,3,4,5,1,1,1,0,0,10,0,0", p()).unwrap_err();
    assert!(e.to_string().contains("field 2 (type)"), "{e}");
    let e = parse_detections("-1,2,1,2,3,4,5,1,1,1,0,0,10,0,0", p()).unwrap_err();
    assert!(e.to_string().contains("field 1 (frame)"), "{e}");
    let e = parse_detections("0,2,1,2,3,4,nan,1,1,1,0,0,10,0,0", p()).unwrap_err();
    assert!(e.to_string().contains("not a finite number"), "{e}");
}

#[test]
fn label_and_results_field_counts() {
    let gt =
        "0 -1 DontCare -1 -1 -10.0 219.31 188.49 245.5 218.56 -1000 -1000 -1000 -10 -1 -1 -1\n\
              0 1 Cyclist 0 0 -1.93 737.6 161.5 931.1 374.0 1.73 0.82 1.78 1.64 1.67 5.77 -1.67\n";
    let labels = parse_label_lines(gt, p(), false).unwrap();
    assert_eq!(labels.len(), 2);
    assert!(labels[0].is_dontcare());
    assert_eq!(labels[0].track_id, -1);
    assert_eq!(labels[1].kind, "Cyclist");
    assert_eq!(labels[1].box3d.h, 1.73);
    assert_eq!(labels[1].box3d.l, 1.78);
    assert_eq!(labels[1].box3d.z, 5.77);
    assert_eq!(labels[1].score, None);
    // 18 fields: fine for results, an error for ground truth
    let res = "5 3 Car -1 -1 0.1 1 2 3 4 1.5 1.6 3.9 1 1.6 20 0.2 7.5\n";
    let r = parse_label_lines(res, p(), true).unwrap();
    assert_eq!(r[0].score, Some(7.5));
    assert_eq!(r[0].truncated, -1);
    let e = parse_label_lines(res, Path::new("gt.txt"), false).unwrap_err();
    assert!(e.to_string().starts_with("gt.txt:1: expected 17"), "{e}");
    // integral floats accepted for integer fields, like int(float(x))
    let res = "5.0 3.0 Car 0.0 1 0.1 1 2 3 4 1.5 1.6 3.9 1 1.6 20 0.2\n";
    let r = parse_label_lines(res, p(), true).unwrap();
    assert_eq!((r[0].frame, r[0].track_id, r[0].occluded), (5, 3, 1));
    let res = "5 3.5 Car 0 1 0.1 1 2 3 4 1.5 1.6 3.9 1 1.6 20 0.2\n";
    let e = parse_label_lines(res, p(), true).unwrap_err();
    assert!(e.to_string().contains("field 2 (track_id)"), "{e}");
}

#[test]
fn grouping_keeps_order_and_rejects_out_of_range_frames() {
    let text = "2,2,0,0,1,1,0.5,1,1,1,0,0,10,0,0\n0,2,0,0,1,1,0.7,1,1,1,0,0,10,0,0\n2,2,0,0,1,1,0.9,1,1,1,0,0,10,0,0\n";
    let d = parse_detections(text, p()).unwrap();
    let g = group_by_frame(d.clone(), 4, p()).unwrap();
    assert_eq!(g.len(), 4);
    assert_eq!(g[0].len(), 1);
    assert!(g[1].is_empty() && g[3].is_empty());
    assert_eq!(
        g[2].iter().map(|d| d.score).collect::<Vec<_>>(),
        vec![0.5, 0.9]
    );
    let e = group_by_frame(d, 2, Path::new("x.txt")).unwrap_err();
    assert!(e.to_string().starts_with("x.txt:1: frame 2"), "{e}");
}

#[test]
fn calib_reads_required_keys_and_tolerates_others() {
    let text = "P0: 1 0 0 0 0 1 0 0 0 0 1 0\n\
                P2: 700 0 600 45 0 700 170 0.2 0 0 1 0.003 \n\
                R0_rect: 1 0 0 0 1 0 0 0 1\n\
                Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 -0.27\n\
                Tr_imu_to_velo: 1 0 0 0 0 1 0 0 0 0 1 0\n";
    let c = parse_calib(text, p()).unwrap();
    assert_eq!(c.p2[0], [700.0, 0.0, 600.0, 45.0]);
    assert_eq!(c.p2[2], [0.0, 0.0, 1.0, 0.003]);
    assert_eq!(c.r0_rect[1], [0.0, 1.0, 0.0]);
    assert_eq!(c.tr_velo_to_cam[2], [1.0, 0.0, 0.0, -0.27]);
    // identity R0: velo_to_rect equals Tr_velo_to_cam
    assert_eq!(c.velo_to_rect(), c.tr_velo_to_cam);
    let e = parse_calib(
        "P2: 1 2 3\nR0_rect: 1 0 0 0 1 0 0 0 1\n",
        Path::new("c.txt"),
    )
    .unwrap_err();
    assert!(e.to_string().starts_with("c.txt:1: expected 12"), "{e}");
    let e = parse_calib("P2: 1 0 0 0 0 1 0 0 0 0 1 0\n", Path::new("c.txt")).unwrap_err();
    assert!(e.to_string().contains("R0_rect is missing"), "{e}");
    let e = parse_calib(
        "P2: 1 0 0 0 0 1 0 0 0 0 1 x\nR0_rect: 1 0 0 0 1 0 0 0 1\n",
        Path::new("c.txt"),
    )
    .unwrap_err();
    assert!(e.to_string().contains("c.txt:1: field 12 (P2)"), "{e}");
}

#[test]
fn velodyne_decodes_little_endian_and_checks_length() {
    let mut bytes = Vec::new();
    for v in [1.0f32, -2.5, 3.25, 0.5, 7.0, 8.0, 9.0, 0.0] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let pc = parse_velodyne(&bytes, p()).unwrap();
    assert_eq!(
        pc.points,
        vec![[1.0, -2.5, 3.25, 0.5], [7.0, 8.0, 9.0, 0.0]]
    );
    let e = parse_velodyne(&bytes[..20], Path::new("s.bin")).unwrap_err();
    assert!(
        e.to_string().contains("s.bin: velodyne scan has 20 bytes"),
        "{e}"
    );
    assert!(parse_velodyne(&[], p()).unwrap().points.is_empty());
}

fn encode_png(w: u32, h: u32, color: png::ColorType, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(color);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().unwrap();
        wr.write_image_data(data).unwrap();
    }
    out
}

#[test]
fn png_rgb_rgba_and_gray_become_rgb8() {
    let rgb = encode_png(2, 1, png::ColorType::Rgb, &[1, 2, 3, 4, 5, 6]);
    let img = decode_png(std::io::Cursor::new(rgb), p()).unwrap();
    assert_eq!((img.width, img.height, img.stride), (2, 1, 6));
    assert_eq!(img.data, vec![1, 2, 3, 4, 5, 6]);
    assert_eq!(img.pixel(1, 0), Some([4, 5, 6]));
    assert_eq!(img.pixel(2, 0), None);
    let rgba = encode_png(1, 2, png::ColorType::Rgba, &[9, 8, 7, 255, 1, 1, 1, 0]);
    let img = decode_png(std::io::Cursor::new(rgba), p()).unwrap();
    assert_eq!(img.data, vec![9, 8, 7, 1, 1, 1]);
    let gray = encode_png(2, 1, png::ColorType::Grayscale, &[10, 200]);
    let img = decode_png(std::io::Cursor::new(gray), p()).unwrap();
    assert_eq!(img.data, vec![10, 10, 10, 200, 200, 200]);
    let e = decode_png(
        std::io::Cursor::new(b"not a png".to_vec()),
        Path::new("i.png"),
    )
    .unwrap_err();
    assert!(
        e.to_string().starts_with("i.png: PNG decoding failed"),
        "{e}"
    );
}

#[test]
fn seqmap_parses_and_rejects_bad_lines() {
    let s = parse_seqmap("0000 empty 000000 000154\n0011 empty 000000 000373\n", p()).unwrap();
    assert_eq!(s.len(), 2);
    assert_eq!(s[0].name, "0000");
    assert_eq!(s[0].frame_count, 154);
    assert_eq!(s[0].devkit_frames(), 155);
    assert_eq!(s[1].frame_count, 373);
    let e = parse_seqmap("0000 empty 000000\n", Path::new("m")).unwrap_err();
    assert!(e.to_string().starts_with("m:1: expected 4"), "{e}");
    let e = parse_seqmap("0000 empty 000000 12x\n", Path::new("m")).unwrap_err();
    assert!(e.to_string().contains("field 4 (frame count)"), "{e}");
    let e = parse_seqmap("../x empty 000000 12\n", Path::new("m")).unwrap_err();
    assert!(e.to_string().contains("field 1 (sequence)"), "{e}");
}

#[test]
fn writer_round_trips_through_the_results_reader() {
    let scratch = tempfile::tempdir().unwrap();
    let dir = scratch.path();
    let b = Box3d {
        x: 1.25,
        y: 1.5,
        z: 20.0,
        l: 3.9,
        w: 1.6,
        h: 1.5,
        ry: 0.25,
    };
    let recs = vec![
        TrackResult {
            frame: 0,
            track_id: 1,
            class: ObjectClass::Car,
            bbox2d: [10.0, 20.0, 110.0, 90.5],
            box3d: b,
            score: 3.5,
            alpha: Some(0.125),
        },
        TrackResult {
            frame: 4,
            track_id: 2,
            class: ObjectClass::Pedestrian,
            bbox2d: [1.0, 2.0, 3.0, 4.0],
            box3d: b,
            score: -0.75,
            alpha: None,
        },
    ];
    let path = write_results(dir, "0003", &recs).unwrap();
    assert_eq!(path, dir.join("0003.txt"));
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.starts_with("0 1 Car -1 -1 0.125000 10.000000 20.000000 110.000000 90.500000 1.500000 1.600000 3.900000 1.250000 1.500000 20.000000 0.250000 3.500000\n"), "{text}");
    let back = read_results(&path).unwrap();
    assert_eq!(back.len(), 2);
    assert_eq!(back[1].kind, "Pedestrian");
    assert_eq!(back[1].frame, 4);
    assert_eq!(back[1].score, Some(-0.75));
    assert_eq!(back[1].box3d, b);
    // alpha derived: ry - atan2(x, z)
    let expect = 0.25 - 1.25f64.atan2(20.0);
    assert!((back[1].alpha - expect).abs() < 1e-6);
    let mut bad = recs[0].clone();
    bad.score = f64::NAN;
    assert!(write_results(dir, "0004", &[bad]).is_err());
    assert!(!dir.join("0004.txt").exists());
}

#[test]
fn observation_angle_wraps() {
    let mut b = Box3d {
        x: 0.0,
        y: 0.0,
        z: 10.0,
        l: 1.0,
        w: 1.0,
        h: 1.0,
        ry: 3.0,
    };
    assert!((observation_angle(&b) - 3.0).abs() < 1e-12);
    b.x = -10.0; // atan2(-10, 10) = -pi/4 -> 3 + pi/4 wraps below pi
    let a = observation_angle(&b);
    assert!((a - (3.0 + std::f64::consts::FRAC_PI_4 - 2.0 * std::f64::consts::PI)).abs() < 1e-12);
}

/// The six-decimal writer agrees with the standard library's `{:.6}`
/// (exact decimal rounding, ties to even) on exact ties (odd multiples of
/// 2^-7 and finer, whose scaled value ends in exactly one half), on values
/// whose rounding carries into the integer part, on signed zeros and tiny
/// negatives, on subnormals, around the 1e12 limit and on pseudo-random
/// values over thirty decades of both signs.
#[test]
fn six_decimal_writer_matches_the_standard_formatter() {
    let mut values = vec![
        0.0,
        -0.0,
        1e-300,
        -1e-300,
        f64::from_bits(1),
        -f64::from_bits(1),
        4e-7,
        5e-7,
        -5e-7,
        0.999_999_5,
        0.999_999_499_999,
        -9.999_999_5,
        123_456.999_999_9,
        999_999_999_999.999_9,
        -999_999_999_999.999_5,
        1e12,
        -1e12,
        2.5e15,
        f64::MAX,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for shift in 7..=30 {
        for odd in [1u64, 3, 5, 7, 125, 625, 15_625, 78_125, 1_000_001] {
            let v = odd as f64 / (1u64 << shift) as f64;
            values.extend([v, -v, v + 17.0, -(v + 4096.0)]);
        }
    }
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    for _ in 0..200_000 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let unit = (state >> 11) as f64 / (1u64 << 53) as f64;
        let decade = (state % 30) as i32 - 15;
        let sign = if state & (1 << 40) == 0 { 1.0 } else { -1.0 };
        values.push(sign * unit * 10f64.powi(decade));
    }
    for v in values {
        let mut ours = String::new();
        push_fixed6(&mut ours, v);
        assert_eq!(ours, format!("{v:.6}"), "bits {:#x}", v.to_bits());
    }
}

/// The short-decimal reader gives `str::parse`'s value, bit for bit, on
/// every string it takes (signs, leading and trailing zeros, a bare point
/// at either end, up to 15 digits with up to 15 decimals), and leaves
/// what it cannot read exactly (more digits, exponents, other text) to it.
#[test]
fn short_decimals_read_as_the_standard_parser_reads_them() {
    for text in [
        "0",
        "-0.0",
        "+1",
        "1.",
        ".5",
        "-.25",
        "007.50",
        "999999999999999",
    ] {
        let ours = short_decimal(text).unwrap_or_else(|| panic!("{text} not taken"));
        assert_eq!(
            ours.to_bits(),
            text.parse::<f64>().unwrap().to_bits(),
            "{text}"
        );
    }
    for text in [
        "",
        "-",
        ".",
        "1e3",
        "1.2.3",
        "nan",
        "inf",
        "1,5",
        "1234567890123456",
        "0.1234567890123456",
    ] {
        assert_eq!(short_decimal(text), None, "{text}");
    }
    let mut state = 0x2545_f491_4f6c_dd1du64;
    for _ in 0..300_000 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let digits = 1 + (state % 15) as usize;
        let decimals = ((state >> 8) % (digits as u64 + 1)) as usize;
        let value = (state >> 16) % 10u64.pow(digits as u32);
        let mut text = format!("{value:0digits$}");
        text.insert(digits - decimals, '.');
        if state & (1 << 60) != 0 {
            text.insert(0, '-');
        }
        let ours = short_decimal(&text).unwrap_or_else(|| panic!("{text} not taken"));
        assert_eq!(
            ours.to_bits(),
            text.parse::<f64>().unwrap().to_bits(),
            "{text}"
        );
    }
}
