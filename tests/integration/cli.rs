//! End-to-end tests of the `track`, `eval` and `sweep` subcommands on the
//! shared KITTI data (`../shared/data/kitti`; skipped without it, a failure
//! under `CI=true`), and the structure of `bench --json` (never timings).
#![cfg(feature = "cli")]

use crate::common::Scratch;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn kitti_dir() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti");
    if dir.join("labels").is_dir() && dir.join("detections/pointrcnn/Car").is_dir() {
        return Some(dir);
    }
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!(
            "KITTI data missing at {} (required when CI=true)",
            dir.display()
        );
    }
    eprintln!("skipping: no KITTI data at {}", dir.display());
    None
}

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_autoselect"))
        .args(args)
        .output()
        .unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn track_eval_json_and_sweep_agree() {
    let Some(data) = kitti_dir() else { return };
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let seqmap = dir.join("two.seqmap");
    std::fs::write(
        &seqmap,
        "0000 empty 000000 000154\n0003 empty 000000 000144\n",
    )
    .unwrap();
    let res = dir.join("res");
    let mut args = crate::common::track_args(&data, &seqmap, "Car", &res);
    args.extend(["--tracker", "kalman"]);
    let o = run(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("frames/s"), "{}", stdout(&o));
    for seq in ["0000", "0003"] {
        let text = std::fs::read_to_string(res.join(format!("{seq}.txt"))).unwrap();
        let first = text.lines().next().expect("results not empty");
        let f: Vec<&str> = first.split(' ').collect();
        assert_eq!(f.len(), 18, "{first}");
        assert_eq!((f[2], f[3], f[4]), ("Car", "-1", "-1"), "{first}");
        // every frame index lies inside the sequence
        let max_frame = text
            .lines()
            .map(|l| l.split(' ').next().unwrap().parse::<u32>().unwrap())
            .max()
            .unwrap();
        assert!(max_frame < if seq == "0000" { 154 } else { 144 });
    }

    let json = dir.join("m.json");
    let labels = data.join("labels");
    let o = run(&[
        "eval",
        "--labels",
        s(&labels),
        "--seqmap",
        s(&seqmap),
        "--class",
        "car",
        "--iou",
        "0.25,0.5",
        "--json",
        s(&json),
        s(&res),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("| Car (3D IoU 0.25) |"), "{out}");
    assert!(out.contains("| Car (3D IoU 0.5) |"), "{out}");
    assert!(out.contains("best confidence threshold"), "{out}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for iou in ["0.25", "0.5"] {
        let m = &v["car"][iou];
        for key in [
            "sAMOTA",
            "AMOTA",
            "AMOTP",
            "MOTA",
            "MOTP",
            "MODA",
            "IDS",
            "FRAG",
            "FP",
            "FN",
            "TP",
            "recall",
            "precision",
            "best_threshold",
        ] {
            assert!(m.get(key).is_some(), "missing {key} for {iou}: {m}");
        }
        let samota = m["sAMOTA"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&samota));
        let (tp, fn_) = (m["TP"].as_f64().unwrap(), m["FN"].as_f64().unwrap());
        assert!((m["recall"].as_f64().unwrap() - tp / (tp + fn_)).abs() < 1e-12);
    }

    // a sweep with one score threshold below every detection score tracks
    // exactly as `track` did, so it must report the same metrics
    let o = run(&[
        "sweep",
        "--data",
        s(&data),
        "--seqmap",
        s(&seqmap),
        "--class",
        "Car",
        "--thresholds=-100",
        "--iou",
        "0.25",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    let m = &v["car"]["0.25"];
    let row = format!(
        "| kalman score >= -100 | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} | {} | {} |",
        100.0 * m["sAMOTA"].as_f64().unwrap(),
        100.0 * m["AMOTA"].as_f64().unwrap(),
        100.0 * m["AMOTP"].as_f64().unwrap(),
        100.0 * m["MOTA"].as_f64().unwrap(),
        100.0 * m["MOTP"].as_f64().unwrap(),
        m["IDS"],
        m["FRAG"],
        m["FP"],
        m["FN"]
    );
    assert!(out.contains(&row), "expected {row} in\n{out}");
    assert!(out.contains("best score threshold per metric"), "{out}");
}

#[test]
fn malformed_input_fails_naming_file_and_line_and_keeps_earlier_results() {
    let Some(data) = kitti_dir() else { return };
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let d = dir.join("data");
    std::fs::create_dir_all(d.join("detections/pointrcnn/Car")).unwrap();
    std::fs::create_dir_all(d.join("calib")).unwrap();
    for seq in ["0000", "0003"] {
        std::fs::copy(
            data.join(format!("calib/{seq}.txt")),
            d.join(format!("calib/{seq}.txt")),
        )
        .unwrap();
    }
    std::fs::copy(
        data.join("detections/pointrcnn/Car/0000.txt"),
        d.join("detections/pointrcnn/Car/0000.txt"),
    )
    .unwrap();
    // sequence 0003: line 5 has a broken score field
    let good = std::fs::read_to_string(data.join("detections/pointrcnn/Car/0003.txt")).unwrap();
    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    let mut f: Vec<String> = lines[4].split(',').map(String::from).collect();
    f[6] = "abc".into();
    lines[4] = f.join(",");
    std::fs::write(
        d.join("detections/pointrcnn/Car/0003.txt"),
        lines.join("\n"),
    )
    .unwrap();
    let seqmap = dir.join("two.seqmap");
    std::fs::write(
        &seqmap,
        "0000 empty 000000 000154\n0003 empty 000000 000144\n",
    )
    .unwrap();
    let out = dir.join("res");
    let o = run(&crate::common::track_args(&d, &seqmap, "Car", &out));
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("0003.txt:5: field 7 (score)"), "{err}");
    let kept = std::fs::read_to_string(out.join("0000.txt")).unwrap();
    assert!(kept.lines().count() > 100);
    assert!(!out.join("0003.txt").exists());

    // eval of a results directory missing a sequence names the file
    let o = run(&[
        "eval",
        "--labels",
        s(&data.join("labels")),
        "--seqmap",
        s(&seqmap),
        "--class",
        "car",
        s(&out),
    ]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("0003.txt: cannot read"), "{err}");

    // a malformed seqmap names its line
    std::fs::write(&seqmap, "0000 empty 000000 000154\n0003 empty\n").unwrap();
    let o = run(&["eval", "--seqmap", s(&seqmap), "--class", "car", s(&out)]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("two.seqmap:2: expected 4"),
        "{}",
        stderr(&o)
    );
}

/// `track --tracker kalman --report raw` writes each track with the
/// detection box it was matched with (as the learned tracker does); the
/// default writes the filtered boxes, which leave the detections.
#[test]
fn kalman_reports_raw_or_filtered_boxes() {
    let Some(data) = kitti_dir() else { return };
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let seqmap = dir.join("one.seqmap");
    std::fs::write(&seqmap, "0000 empty 000000 000154\n").unwrap();
    // Per frame, the detections' h w l x y z ry (CSV columns 7..=13).
    let dets = std::fs::read_to_string(data.join("detections/pointrcnn/Car/0000.txt")).unwrap();
    let mut boxes: std::collections::HashMap<u32, Vec<Vec<f64>>> = Default::default();
    for line in dets.lines() {
        let f: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
        boxes
            .entry(f[0] as u32)
            .or_default()
            .push(f[7..14].to_vec());
    }
    let unmatched = |report: &[&str]| -> (usize, usize) {
        let res = dir.join(format!("res{}", report.len()));
        let mut args = crate::common::track_args(&data, &seqmap, "Car", &res);
        args.extend(["--tracker", "kalman"]);
        args.extend_from_slice(report);
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = std::fs::read_to_string(res.join("0000.txt")).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let off = lines
            .iter()
            .filter(|line| {
                let f: Vec<f64> = line
                    .split(' ')
                    .enumerate()
                    .filter(|&(k, _)| k != 2)
                    .map(|(_, v)| v.parse().unwrap())
                    .collect();
                // h w l x y z ry are fields 10..=16 (9..=15 without the class).
                let own = &f[9..16];
                !boxes[&(f[0] as u32)]
                    .iter()
                    .any(|d| d.iter().zip(own).all(|(a, b)| (a - b).abs() <= 1e-6))
            })
            .count();
        (off, lines.len())
    };
    let (raw_off, raw_lines) = unmatched(&["--report", "raw"]);
    let (filtered_off, filtered_lines) = unmatched(&[]);
    assert_eq!(raw_lines, filtered_lines, "the same tracks either way");
    assert_eq!(raw_off, 0, "a raw box that is no detection of its frame");
    assert!(
        filtered_off > raw_lines / 2,
        "{filtered_off} of {filtered_lines}"
    );
}

/// Runs `bench` with `args` and `--json`; its output and the JSON report.
fn bench_report(args: &[&str]) -> (Output, serde_json::Value) {
    let scratch = Scratch::new();
    let json = scratch.dir().join("bench.json");
    let mut all = vec!["bench"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--json", s(&json)]);
    let out = run(&all);
    assert!(out.status.success(), "{}", stderr(&out));
    let report = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (out, report)
}

#[test]
fn bench_json_names_every_stage_with_its_statistics() {
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/car_frame.safetensors");
    let (out, report) = bench_report(&[
        "--paper-size",
        "--weights",
        s(&weights),
        "--threads",
        "2",
        "--runs",
        "2",
        "--warmup",
        "0",
    ]);
    let sorted_keys = |v: &serde_json::Value| {
        let mut keys: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        keys.sort_unstable();
        keys
    };
    assert_eq!(sorted_keys(&report), ["stages", "threads"]);
    assert_eq!(report["threads"], 2);
    assert_eq!(
        sorted_keys(&report["stages"]),
        [
            "frame_motion",
            "frame_paper",
            "gnn",
            "lstm",
            "pointnet",
            "resnet_1",
            "resnet_24",
            "resnet_8"
        ]
    );
    for (name, stage) in report["stages"].as_object().unwrap() {
        assert_eq!(
            sorted_keys(stage),
            ["max_ms", "median_ms", "min_ms", "runs"],
            "{name}"
        );
        assert_eq!(stage["runs"], 2, "{name}");
        let (min, median, max) = (
            stage["min_ms"].as_f64().unwrap(),
            stage["median_ms"].as_f64().unwrap(),
            stage["max_ms"].as_f64().unwrap(),
        );
        assert!(
            0.0 <= min && min <= median && median <= max,
            "{name}: {stage}"
        );
    }
    for stage in ["lstm", "resnet_24", "frame_motion"] {
        assert!(stdout(&out).contains(stage), "{}", stdout(&out));
    }
}

/// Without `--paper-size` the network stages run the given weights' own
/// layers; the shipped models are version 2, whose GNN also reads the
/// pairs' geometric features.
#[test]
fn bench_runs_the_stages_of_the_shipped_version_2_weights() {
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/car_frame.safetensors");
    let out = run(&[
        "bench",
        "--weights",
        s(&weights),
        "--threads",
        "1",
        "--runs",
        "1",
        "--warmup",
        "0",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    for stage in ["lstm", "gnn", "frame_motion"] {
        assert!(stdout(&out).contains(stage), "{}", stdout(&out));
    }
}

/// `--stages` runs exactly the named stages and refuses a name the table
/// does not have.
#[test]
fn bench_stages_runs_only_the_named_stages() {
    let (_, report) = bench_report(&[
        "--paper-size",
        "--stages",
        "resnet_1,gnn",
        "--runs",
        "1",
        "--warmup",
        "0",
    ]);
    let mut names: Vec<&String> = report["stages"].as_object().unwrap().keys().collect();
    names.sort_unstable();
    assert_eq!(names, ["gnn", "resnet_1"]);

    let out = run(&["bench", "--paper-size", "--stages", "resnet_2"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("resnet_2"), "{}", stderr(&out));
}
