//! `autoselect track --tracker autoselect` end to end on a real KITTI
//! sequence (`../shared/data/kitti`, sequence 0000 of the train split) with
//! a motion-only model (the committed `fixtures/tracking/motion_instance`
//! weights), scored by `autoselect eval`; `--dump-selection` rows; and the
//! usage errors. Fails when the data is missing under CI=true, skips
//! otherwise.
#![cfg(feature = "cli")]

use crate::common;

use crate::common::Scratch;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn run_in(dir: Option<&Path>, args: &[&str]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_autoselect"));
    if let Some(d) = dir {
        cmd.current_dir(d);
    }
    cmd.args(args).output().unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn weights() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/tracking/motion_instance/weights.safetensors")
}

/// `autoselect track --tracker autoselect` with the motion-only weights.
fn track_autoselect(data: &Path, seqmap: &Path, out: &Path, extra: &[&str]) -> Output {
    track_with(&weights(), data, seqmap, out, extra)
}

fn track_with(model: &Path, data: &Path, seqmap: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = crate::common::track_args(data, seqmap, "Car", out);
    args.extend(["--tracker", "autoselect", "--weights", s(model)]);
    args.extend_from_slice(extra);
    run_in(None, &args)
}

#[test]
fn autoselect_tracks_a_kitti_sequence_and_is_scored() {
    let Some(data) = common::kitti_root() else {
        return;
    };
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let seqmap = dir.join("one.seqmap");
    std::fs::write(&seqmap, "0000 empty 000000 000154\n").unwrap();
    let res = dir.join("res");
    let dump = dir.join("selection.csv");
    let o = track_autoselect(&data, &seqmap, &res, &["--dump-selection", s(&dump)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");

    // The dump has one row per Car detection of the sequence, in file order.
    let dets = std::fs::read_to_string(data.join("detections/pointrcnn/Car/0000.txt")).unwrap();
    let det_lines: Vec<Vec<&str>> = dets
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split(',').collect())
        .collect();
    let text = std::fs::read_to_string(&dump).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("seq,frame,det,score,kept,tau_or_lambda"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), det_lines.len());
    let mut kept = 0;
    for (row, det) in rows.iter().zip(&det_lines) {
        assert_eq!(row.len(), 6);
        assert_eq!(row[0], "0000");
        assert_eq!(
            row[1].parse::<u32>().unwrap(),
            det[0].trim().parse::<u32>().unwrap()
        );
        let score: f64 = row[3].parse().unwrap();
        assert_eq!(score, det[6].trim().parse::<f64>().unwrap());
        let lambda: f64 = row[5].parse().unwrap();
        assert!(lambda > 0.0 && lambda < 1.0, "lambda {lambda}");
        // Instance selection with lambda_threshold 0.3 (the weights' metadata).
        let k = row[4] == "1";
        assert_eq!(k, lambda as f32 > 0.3, "{row:?}");
        kept += usize::from(k);
    }
    assert!(
        kept > 0 && kept < rows.len(),
        "selection keeps some, drops some"
    );

    // Results: KITTI tracking lines, only kept detections reported.
    let results = std::fs::read_to_string(res.join("0000.txt")).unwrap();
    let reported = results.lines().count();
    assert!(
        reported > 0 && reported <= kept,
        "{reported} reports, {kept} kept"
    );
    for line in results.lines() {
        let f: Vec<&str> = line.split(' ').collect();
        assert_eq!(f.len(), 18, "{line}");
        assert_eq!(f[2], "Car");
        assert!(f[0].parse::<u32>().unwrap() < 154);
        assert!(f[1].parse::<u64>().unwrap() >= 1);
    }

    let json = dir.join("m.json");
    let o = run_in(
        None,
        &[
            "eval",
            "--labels",
            s(&data.join("labels")),
            "--seqmap",
            s(&seqmap),
            "--class",
            "car",
            "--iou",
            "0.25",
            "--json",
            s(&json),
            s(&res),
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let m = &v["car"]["0.25"];
    let samota = m["sAMOTA"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&samota), "{m}");
    let (tp, fp) = (m["TP"].as_f64().unwrap(), m["FP"].as_f64().unwrap());
    assert!(
        tp > 0.0,
        "reported detections sit on ground-truth cars: {m}"
    );
    assert!(tp + fp <= reported as f64, "{m}");
}

#[test]
fn autoselect_usage_errors() {
    let Some(data) = common::kitti_root() else {
        return;
    };
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let seqmap = dir.join("one.seqmap");
    std::fs::write(&seqmap, "0000 empty 000000 000154\n").unwrap();
    let out = dir.join("res");
    let base = [
        "track",
        "--data",
        s(&data),
        "--seqmap",
        s(&seqmap),
        "--out",
        s(&out),
    ];
    let check = |extra: &[&str], needle: &str| {
        let args: Vec<&str> = base.iter().chain(extra).copied().collect();
        // Run from an empty directory: no default weights/ there.
        let o = run_in(Some(dir), &args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(err.contains(needle), "{args:?}: {err}");
    };
    check(&["--class", "Car", "--tracker", "autoselect"], "--weights");
    check(
        &[
            "--class",
            "Pedestrian",
            "--tracker",
            "autoselect",
            "--weights",
            s(&weights()),
        ],
        "not Pedestrian",
    );
    check(
        &[
            "--class",
            "Car",
            "--tracker",
            "kalman",
            "--dump-selection",
            s(&dir.join("d.csv")),
        ],
        "no detection selection",
    );
}

/// Run-time overrides reach the tracker: with `--min-hits 1` every birth is
/// reported at once, so more boxes are written than with the weights'
/// `min_hits`; `--max-age 1` deletes tracks after one miss, so an object
/// coming back needs `min_hits` new frames and fewer boxes are written.
#[test]
fn config_overrides_change_the_tracking() {
    let Some(data) = common::kitti_root() else {
        return;
    };
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let seqmap = dir.join("one.seqmap");
    std::fs::write(&seqmap, "0000 empty 000000 000154\n").unwrap();
    let boxes = |name: &str, extra: &[&str]| -> usize {
        let out = dir.join(name);
        let o = track_autoselect(&data, &seqmap, &out, extra);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read_to_string(out.join("0000.txt"))
            .unwrap()
            .lines()
            .count()
    };
    let default = boxes("default", &[]);
    assert!(boxes("min_hits", &["--min-hits", "1"]) > default);
    assert!(
        boxes("max_age", &["--max-age", "1", "--min-hits", "3"])
            < boxes("min_hits3", &["--min-hits", "3"])
    );
}

/// The contract-v2 settings as run-time overrides: `--report-score lambda`
/// writes the instance model's lambda (its threshold is 0.3 and lambda is a
/// probability) as the score, `--selection-gates births` lets dropped
/// detections continue tracks (more boxes), and lambda scores with a frame
/// model are an error naming the setting.
#[test]
fn contract_v2_overrides_reach_the_tracker() {
    let Some(data) = common::kitti_root() else {
        return;
    };
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let seqmap = dir.join("one.seqmap");
    std::fs::write(&seqmap, "0000 empty 000000 000154\n").unwrap();
    let scores = |name: &str, extra: &[&str]| -> Vec<f64> {
        let out = dir.join(name);
        let o = track_autoselect(&data, &seqmap, &out, extra);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read_to_string(out.join("0000.txt"))
            .unwrap()
            .lines()
            .map(|l| l.split_whitespace().last().unwrap().parse().unwrap())
            .collect()
    };
    let detector = scores("default", &[]);
    assert!(detector.iter().any(|&s| s > 1.0));
    let lambda = scores("lambda", &["--report-score", "lambda"]);
    assert_eq!(lambda.len(), detector.len());
    assert!(lambda.iter().all(|&s| s > 0.3 && s < 1.0), "{lambda:?}");
    assert!(scores("births", &["--selection-gates", "births"]).len() > detector.len());

    let frame_model = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/car_frame.safetensors");
    let o = track_with(
        &frame_model,
        &data,
        &seqmap,
        &dir.join("bad"),
        &["--report-score", "lambda"],
    );
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("config.report_score"), "{err}");
}

/// Several sequences at `--threads 2` (tracked at once on a shared pool)
/// write byte-identical results and selection dump to `--threads 1` (one
/// after the other), the dump's rows in seqmap order; with one sequence's
/// detections missing, the error names the first such sequence of the
/// seqmap and the sequences before it keep their results.
#[test]
fn sequences_tracked_at_once_write_what_one_after_the_other_writes() {
    let Some(data) = common::kitti_root() else {
        return;
    };
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let seqmap = dir.join("three.seqmap");
    std::fs::write(
        &seqmap,
        "0003 empty 000000 000144\n0000 empty 000000 000154\n0017 empty 000000 000145\n",
    )
    .unwrap();
    let outputs = |threads: &str| {
        let res = dir.join(format!("res{threads}"));
        let dump = dir.join(format!("selection{threads}.csv"));
        let o = track_autoselect(
            &data,
            &seqmap,
            &res,
            &["--threads", threads, "--dump-selection", s(&dump)],
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let results: Vec<Vec<u8>> = ["0003", "0000", "0017"]
            .iter()
            .map(|seq| std::fs::read(res.join(format!("{seq}.txt"))).unwrap())
            .collect();
        (results, std::fs::read_to_string(dump).unwrap())
    };
    let (one, dump_one) = outputs("1");
    let (two, dump_two) = outputs("2");
    assert!(one.iter().all(|r| !r.is_empty()));
    assert_eq!(one, two);
    assert_eq!(dump_one, dump_two);
    let order: Vec<&str> = dump_one
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    let first_of = |seq: &str| order.iter().position(|s| *s == seq).unwrap();
    assert!(first_of("0003") < first_of("0000") && first_of("0000") < first_of("0017"));

    // A data directory without the detections of 0000 and 0017.
    let partial = dir.join("partial");
    let cars = partial.join("detections/pointrcnn/Car");
    std::fs::create_dir_all(&cars).unwrap();
    std::fs::copy(
        data.join("detections/pointrcnn/Car/0003.txt"),
        cars.join("0003.txt"),
    )
    .unwrap();
    std::os::unix::fs::symlink(data.join("calib"), partial.join("calib")).unwrap();
    let res = dir.join("res_partial");
    let o = track_autoselect(&partial, &seqmap, &res, &["--threads", "2"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("0000.txt"), "{err}");
    assert!(!err.contains("0017.txt"), "{err}");
    assert_eq!(std::fs::read(res.join("0003.txt")).unwrap(), one[0]);
    assert!(!res.join("0017.txt").exists());
}

/// The rows of the model card's first table (`weights/README.md`) that mark
/// a file as the **default**: (file name, class column).
fn card_defaults() -> Vec<(String, String)> {
    let card =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/README.md"))
            .unwrap();
    let table: Vec<&str> = card
        .lines()
        .skip_while(|l| !l.starts_with("| file |"))
        .take_while(|l| l.starts_with('|'))
        .collect();
    assert!(table.len() > 2, "the model card's first table is missing");
    table
        .iter()
        .filter(|row| row.contains("**default**"))
        .map(|row| {
            let cells: Vec<&str> = row.split('|').map(str::trim).collect();
            let file = cells[1].split('`').nth(1).expect("a `file` cell");
            (file.to_string(), cells[2].to_string())
        })
        .collect()
}

/// Every class's default learned model (`default_weights`) is a shipped
/// file whose metadata names that class and [`default_selection`], whose
/// name follows from that metadata (`<class>_<selection>`), and which is
/// the one file of its class the model card marks as the default.
#[test]
fn default_weights_per_class_are_the_shipped_files_the_card_names() {
    use autoselect::kitti::runner::{default_selection, default_weights};
    use autoselect::sensor::ObjectClass;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let card = card_defaults();
    for class in ObjectClass::ALL {
        let rel = default_weights(class);
        let path = root.join(&rel);
        assert!(
            path.is_file(),
            "{class:?}: {} is not shipped",
            rel.display()
        );
        let model = autoselect::Model::load(&path).unwrap();
        assert_eq!(model.class(), class.kitti_name(), "{}", rel.display());
        assert_eq!(model.selection_kind(), default_selection(class));
        let named = format!(
            "{}_{}.safetensors",
            model.class().to_ascii_lowercase(),
            model.selection_kind().name()
        );
        assert_eq!(rel, Path::new("weights").join(&named));
        let marked: Vec<&str> = card
            .iter()
            .filter(|(_, c)| c == class.kitti_name())
            .map(|(f, _)| f.as_str())
            .collect();
        assert_eq!(
            marked,
            [named.as_str()],
            "{class:?}: the card's default rows"
        );
    }
}

/// `track --tracker autoselect` without `--weights`, run from the
/// repository root, tracks with `default_weights(class)`: the same files as
/// with that path given, for a class whose default is not the instance file.
#[test]
fn track_without_weights_uses_the_class_default() {
    use autoselect::kitti::runner::default_weights;
    use autoselect::sensor::ObjectClass;
    let Some(data) = common::kitti_root() else {
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scratch = Scratch::new();
    let dir = scratch.dir();
    let seqmap = dir.join("one.seqmap");
    std::fs::write(&seqmap, "0000 empty 000000 000154\n").unwrap();
    let class = ObjectClass::Pedestrian;
    let run = |name: &str, extra: &[&str]| -> String {
        let out = dir.join(name);
        let mut args = crate::common::track_args(&data, &seqmap, class.kitti_name(), &out);
        args.extend(["--tracker", "autoselect"]);
        args.extend_from_slice(extra);
        let o = run_in(Some(root), &args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read_to_string(out.join("0000.txt")).unwrap()
    };
    let default = root.join(default_weights(class));
    let implicit = run("implicit", &[]);
    assert!(!implicit.is_empty(), "no tracks in 0000");
    assert_eq!(implicit, run("explicit", &["--weights", s(&default)]));
    let instance = root.join("weights/pedestrian_instance.safetensors");
    if default != instance {
        assert_ne!(implicit, run("instance", &["--weights", s(&instance)]));
    }
}
