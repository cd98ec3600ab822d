//! Regression tests of issue 12 (hardening): each crafted input, built here,
//! once aborted, hung, panicked, crashed or was silently accepted; each must
//! now give a clean error naming the value (and its limit) or run safely.
//! The items are numbered as in the issue.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use crate::common::{metadata, model_tensors, serialize, Scratch, Spec, Tensors};
use autoselect::engine::weights::TensorFile;
use autoselect::ffi::autoselect_status::{self, AUTOSELECT_INVALID_ARGUMENT, AUTOSELECT_OK};
use autoselect::io::case::Case;
use autoselect::kitti;
use autoselect::limits;
use autoselect::pipeline::geometry::Box3d;
use autoselect::sensor::ObjectClass;
use autoselect::tracker::kalman::{KalmanConfig, KalmanError, KalmanTracker};
use autoselect::{Detection, Frame, Model, Tracker};
use safetensors::tensor::TensorView;
use safetensors::Dtype;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn shipped_weights() -> PathBuf {
    root().join("weights/car_frame.safetensors")
}

fn load_error(bytes: Vec<u8>) -> String {
    match Model::from_bytes(bytes, "crafted.safetensors") {
        Ok(_) => panic!("a crafted weights file was accepted"),
        Err(e) => e.to_string(),
    }
}

fn assert_mentions(error: &str, needles: &[&str]) {
    for needle in needles {
        assert!(
            error.contains(needle),
            "`{error}` does not mention `{needle}`"
        );
    }
}

/// Gives tensor `name` a new shape, its values resized (finite filler).
fn reshape(tensors: &mut Tensors, name: &str, shape: Vec<usize>) {
    let t = tensors.iter_mut().find(|(n, _, _)| n == name).unwrap();
    t.2.resize(shape.iter().product(), 0.5);
    t.1 = shape;
}

fn narrow() -> Tensors {
    model_tensors(&Spec::narrow(), 7)
}

// 1. Zero-width layers.

#[test]
fn item01_zero_width_pointnet_layer_is_an_error_naming_the_tensor() {
    let mut t = narrow();
    // Layer 1 of the shared point MLP outputs nothing; layer 2 then has no inputs.
    let p = "appearance3d.point";
    reshape(&mut t, &format!("{p}.1.conv.weight"), vec![0, 16, 1]);
    reshape(&mut t, &format!("{p}.1.conv.bias"), vec![0]);
    for part in ["weight", "bias", "running_mean", "running_var"] {
        reshape(&mut t, &format!("{p}.1.bn.{part}"), vec![0]);
    }
    reshape(&mut t, &format!("{p}.2.conv.weight"), vec![64, 0, 1]);
    let error = load_error(serialize(&t, Some(metadata("frame"))));
    assert_mentions(
        &error,
        &["`appearance3d.point.1.conv.weight`", "at least 1"],
    );
}

#[test]
fn item01_lstm_hidden_size_zero_is_an_error_naming_the_tensor() {
    let mut spec = Spec::narrow();
    spec.motion3d = Some(0);
    let error = load_error(serialize(&model_tensors(&spec, 7), Some(metadata("frame"))));
    assert_mentions(&error, &["`motion3d.lstm.weight_hh_l0`", "at least 1"]);
}

#[test]
fn item01_layer_wider_than_the_limit_is_refused() {
    let mut t = narrow();
    let wide = limits::MAX_WIDTH + 1;
    reshape(&mut t, "appearance3d.head.0.weight", vec![wide, 128]);
    let error = load_error(serialize(&t, Some(metadata("frame"))));
    assert_mentions(
        &error,
        &[
            "`appearance3d.head.0.weight`",
            &format!("{wide} exceeds the limit 1024"),
        ],
    );
}

// 2. Case files whose sizes were trusted (also run in a child process below).

fn i64_bytes(values: &[i64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// A case file with the given empty-or-small tensors (F32 unless the name is
/// `trk.len`).
fn case_bytes(tensors: &[(&str, Vec<usize>)]) -> Vec<u8> {
    let data: Vec<(String, Vec<usize>, Vec<u8>, Dtype)> = tensors
        .iter()
        .map(|(name, shape)| {
            let count: usize = shape.iter().product();
            let (dtype, bytes) = if *name == "trk.len" {
                (Dtype::I64, i64_bytes(&vec![1; count]))
            } else {
                (Dtype::F32, vec![0u8; 4 * count])
            };
            (name.to_string(), shape.clone(), bytes, dtype)
        })
        .collect();
    let views: Vec<(String, TensorView)> = data
        .iter()
        .map(|(n, s, b, d)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize(views, None).unwrap()
}

const TERA: usize = 1 << 40;

/// The crafted cases of the issue: each tiny, each sized to abort or hang.
fn hostile_cases() -> Vec<(&'static str, Vec<u8>, &'static str)> {
    let base = |extra: Vec<(&'static str, Vec<usize>)>, trk: Vec<usize>| {
        let mut tensors = vec![
            ("trk.box3d", trk),
            ("trk.len", vec![0]),
            ("det.box3d", vec![0, 8]),
        ];
        tensors.extend(extra);
        case_bytes(&tensors)
    };
    vec![
        (
            "huge_history",
            base(vec![], vec![0, TERA, 8]),
            "H 1099511627776 exceeds the limit 64",
        ),
        (
            "history_2_22",
            base(vec![], vec![0, 1 << 22, 8]),
            "H 4194304 exceeds the limit 64",
        ),
        (
            "huge_points",
            base(vec![("det.points", vec![0, TERA, 4])], vec![0, 5, 8]),
            "P 1099511627776 exceeds the limit 1024",
        ),
        (
            "huge_crop",
            base(
                vec![("det.crop", vec![0, 3, 1 << 20, 1 << 20])],
                vec![0, 5, 8],
            ),
            "S 1048576 exceeds the limit 128",
        ),
    ]
}

#[test]
fn item02_case_sizes_are_bounded_before_anything_is_sized_from_them() {
    for (name, bytes, expected) in hostile_cases() {
        let file = TensorFile::from_bytes(bytes, name).unwrap();
        let error = match Case::from_file(file) {
            Ok(_) => panic!("{name}: accepted"),
            Err(e) => e.to_string(),
        };
        assert_mentions(&error, &[expected]);
    }
}

// 3. Unbounded settings.

fn with_metadata(key: &str, value: &str) -> Vec<u8> {
    let mut meta = metadata("frame");
    meta.insert(key.to_string(), value.to_string());
    serialize(&narrow(), Some(meta))
}

#[test]
fn item03_metadata_sizes_past_the_limits_name_the_key() {
    for (key, value, expected) in [
        ("history", "4000000000", "4000000000 exceeds the limit 64"),
        ("history", "18446744073709551615", "exceeds the limit 64"),
        ("crop_size", "100000", "100000 exceeds the limit 128"),
        (
            "num_points",
            "1000000000",
            "1000000000 exceeds the limit 1024",
        ),
        ("max_age", "4000000000", "exceeds the limit 1000000"),
    ] {
        let error = load_error(with_metadata(key, value));
        assert_mentions(&error, &[&format!("metadata key `{key}`"), expected]);
    }
}

#[test]
fn item03_run_time_config_past_the_limits_is_refused() {
    let model = Arc::new(Model::load(shipped_weights()).unwrap());
    let mut config = model.config().clone();
    config.history = 20_000_000;
    let error = Tracker::with_config(model, config)
        .err()
        .unwrap()
        .to_string();
    assert_mentions(&error, &["config.history", "20000000 exceeds the limit 64"]);
}

#[test]
fn item03_forward_refuses_frame_sizes_past_the_limits() {
    let model = Model::from_bytes(serialize(&narrow(), Some(metadata("frame"))), "m").unwrap();
    let frame = crate::common::SyntheticFrame::random(1, 0, 0, 5, 16, 8);
    let mut inputs = frame.inputs();
    inputs.history = 1 << 22;
    let error = model
        .forward(&inputs, model.config(), &mut model.workspace())
        .unwrap_err()
        .to_string();
    assert_mentions(&error, &["history", "4194304 exceeds the limit 64"]);
}

// 4. Seqmap frame counts.

#[test]
fn item04_seqmap_frame_count_past_the_limit_is_refused() {
    let error = kitti::parse_seqmap("0000 empty 000000 4294967295\n", Path::new("m.seqmap"))
        .unwrap_err()
        .to_string();
    assert_mentions(
        &error,
        &[
            "m.seqmap:1",
            "4294967295 exceeds the limit of 1000000 frames",
        ],
    );
}

// 6. One rule for the edge gate everywhere.

#[test]
fn item06_negative_edge_gate_is_refused_by_metadata_and_config() {
    let error = load_error(with_metadata("edge_gate_m", "-1"));
    assert_mentions(&error, &["metadata key `edge_gate_m`", "-1 is negative"]);
    let model = Arc::new(Model::load(shipped_weights()).unwrap());
    let mut config = model.config().clone();
    config.edge_gate_m = Some(-1.0);
    let error = Tracker::with_config(model, config)
        .err()
        .unwrap()
        .to_string();
    assert_mentions(&error, &["config.edge_gate_m", "-1 is negative"]);
}

// 7. The weights file changing on disk under a loaded model.

fn car(x: f64, z: f64) -> Detection {
    Detection {
        box3d: Box3d {
            x,
            y: 1.6,
            z,
            l: 4.0,
            w: 1.7,
            h: 1.5,
            ry: 0.2,
        },
        score: 6.0,
        class: ObjectClass::Car,
        bbox2d: None,
    }
}

#[test]
fn item07_truncating_and_rewriting_the_weights_file_does_not_crash_the_tracker() {
    let scratch = Scratch::new();
    let path = scratch.join("rewritten.safetensors");
    std::fs::copy(shipped_weights(), &path).unwrap();
    let model = Arc::new(Model::load(&path).unwrap());
    let mut tracker = Tracker::new(Arc::clone(&model)).unwrap();
    let detections = [car(1.0, 20.0), car(-4.0, 30.0)];
    let calib = kitti::parse_calib(
        &format!("P2: 721.5 0 609.6 44.9 0 721.5 172.9 0.2 0 0 1 0.003\n{CALIB_REST}"),
        Path::new("calib.txt"),
    )
    .unwrap();
    let frame = |d| Frame {
        detections: d,
        calibration: Some(&calib),
        image: None,
        scan: None,
    };
    tracker.step(&frame(&detections)).unwrap();
    let before = tracker.output().tracks().len();
    // A user re-exports weights to the same path: truncated, then rewritten.
    let file = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    file.set_len(0).unwrap();
    std::fs::write(&path, b"not weights any more").unwrap();
    for _ in 0..3 {
        tracker.step(&frame(&detections)).unwrap();
    }
    assert_eq!(tracker.frames(), 4);
    assert!(before <= tracker.output().tracks().len());
}

// 8. Huge detection counts.

#[test]
fn item08_too_many_detections_in_one_frame_is_an_error() {
    let model = Arc::new(Model::load(shipped_weights()).unwrap());
    let mut tracker = Tracker::new(model).unwrap();
    let detections: Vec<Detection> = (0..20_000).map(|k| car(k as f64, 20.0)).collect();
    let frame = Frame {
        detections: &detections,
        calibration: None,
        image: None,
        scan: None,
    };
    let error = tracker.step(&frame).unwrap_err().to_string();
    assert_mentions(&error, &["frame.detections", "20000 exceeds the limit 512"]);
    assert_eq!(
        tracker.frames(),
        0,
        "a refused frame leaves the tracker untouched"
    );

    let mut kalman = KalmanTracker::new(KalmanConfig::for_class("Car").unwrap());
    let error = kalman.step(&detections).unwrap_err();
    assert!(
        matches!(
            error,
            KalmanError::TooManyObjects {
                detections: 20_000,
                ..
            }
        ),
        "{error}"
    );
}

// 10. Thread counts through the C API.

fn c_config(threads: u32, history: u32) -> autoselect::ffi::autoselect_config {
    let mut config = std::mem::MaybeUninit::uninit();
    // SAFETY: a valid pointer to one config.
    unsafe {
        assert_eq!(
            autoselect::ffi::autoselect_config_init(config.as_mut_ptr()),
            AUTOSELECT_OK
        );
        let mut config = config.assume_init();
        config.threads = threads;
        config.history = history;
        config
    }
}

fn c_create(config: &autoselect::ffi::autoselect_config) -> (autoselect_status, String) {
    let path = std::ffi::CString::new(shipped_weights().to_str().unwrap()).unwrap();
    let mut tracker = std::ptr::null_mut();
    // SAFETY: valid string, config and out pointer.
    let status = unsafe {
        autoselect::ffi::autoselect_tracker_new_from_file(path.as_ptr(), config, &mut tracker)
    };
    if status == AUTOSELECT_OK {
        assert_eq!(
            autoselect::ffi::autoselect_tracker_free(tracker),
            AUTOSELECT_OK
        );
        return (status, String::new());
    }
    assert!(tracker.is_null());
    // SAFETY: the library's NUL-terminated message.
    let message = unsafe { std::ffi::CStr::from_ptr(autoselect::ffi::autoselect_last_error()) };
    (status, message.to_string_lossy().into_owned())
}

fn thread_count() -> usize {
    std::fs::read_dir("/proc/self/task").map_or(0, |d| d.count())
}

#[test]
fn item03_item10_c_config_history_and_threads_past_the_limits_fail_fast() {
    let before = thread_count();
    let start = std::time::Instant::now();
    for (threads, history, expected) in [
        (u32::MAX, 0, "4294967295 exceeds the limit 256"),
        (4000, 0, "4000 exceeds the limit 256"),
        (0, u32::MAX, "config.history"),
    ] {
        let (status, message) = c_create(&c_config(threads, history));
        assert_eq!(
            status, AUTOSELECT_INVALID_ARGUMENT,
            "accepted threads {threads} history {history}"
        );
        assert_mentions(&message, &[expected]);
    }
    // No spawning happened: the refusals are immediate and leave no thread.
    assert!(start.elapsed().as_secs() < 10);
    assert!(thread_count() <= before, "threads left behind");
    let (status, message) = c_create(&c_config(3, 0));
    assert_eq!(status, AUTOSELECT_OK, "{message}");
}

// 12. Silent acceptances and unhelpful messages.

#[test]
fn item12_kalman_tracker_rejects_negative_box_sizes() {
    let mut kalman = KalmanTracker::new(KalmanConfig::for_class("Car").unwrap());
    let mut bad = car(1.0, 20.0);
    bad.box3d.w = -1.7;
    let error = kalman.step(&[bad]).unwrap_err();
    assert_eq!(error, KalmanError::InvalidDetection { index: 0 });
}

const CALIB_REST: &str = "R0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n";

#[test]
fn item12_zero_and_duplicated_p2_are_rejected_naming_the_file() {
    let zero = format!("P2: {}\n{CALIB_REST}", ["0"; 12].join(" "));
    let error = kitti::parse_calib(&zero, Path::new("c.txt"))
        .unwrap_err()
        .to_string();
    assert_mentions(&error, &["c.txt:1", "P2", "degenerate"]);
    let p2 = "P2: 721.5 0 609.6 44.9 0 721.5 172.9 0.2 0 0 1 0.003\n";
    let twice = format!("{p2}{p2}{CALIB_REST}");
    let error = kitti::parse_calib(&twice, Path::new("c.txt"))
        .unwrap_err()
        .to_string();
    assert_mentions(&error, &["c.txt:2", "P2 is given twice (first on line 1)"]);
    assert!(kitti::parse_calib(&format!("{p2}{CALIB_REST}"), Path::new("c.txt")).is_ok());
}

#[test]
fn item12_seqmap_naming_a_sequence_twice_or_none_is_an_error() {
    let twice = "0000 empty 000000 000010\n0001 empty 000000 000010\n0000 empty 000000 000005\n";
    let error = kitti::parse_seqmap(twice, Path::new("s.seqmap"))
        .unwrap_err()
        .to_string();
    assert_mentions(
        &error,
        &["s.seqmap:3", "sequence 0000 is already named on line 1"],
    );
    let error = kitti::parse_seqmap("\n", Path::new("s.seqmap"))
        .unwrap_err()
        .to_string();
    assert_mentions(&error, &["s.seqmap", "names no sequence"]);
}

#[test]
fn item12_semantically_bad_detection_names_file_and_line() {
    let good = "0,2,298.3,165.1,458.2,293.4,8.29,1.96,1.81,4.75,-4.57,1.84,13.53,-2.11,-1.78\n";
    let negative =
        "1,2,298.3,165.1,458.2,293.4,8.29,1.96,-1.81,4.75,-4.57,1.84,13.53,-2.11,-1.78\n";
    let error = kitti::parse_detections(&format!("{good}{negative}"), Path::new("0000.txt"))
        .unwrap_err()
        .to_string();
    assert_mentions(&error, &["0000.txt:2", "field 9 (w)", "negative box size"]);
}

#[test]
fn item12_inconsistent_safetensors_entry_names_the_tensor() {
    let header = r#"{"a.bias":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"b.weight":{"dtype":"F32","shape":[3],"data_offsets":[4,8]}}"#;
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(&[0u8; 8]);
    assert_mentions(
        &load_error(bytes),
        &["tensor `b.weight`", "do not match its data offsets"],
    );
}

#[test]
fn item12_directory_as_weights_gives_a_clear_message() {
    let dir = root().join("weights");
    let error = Model::load(&dir).err().unwrap().to_string();
    assert_mentions(&error, &["weights", "not a regular file"]);
}

// The crafted inputs in a child process (the CLI) under a memory cap: each
// must end in a clean error exit, not a signal (abort, OOM kill, SIGBUS).

const MEMORY_CAP_KB: u64 = 2 << 20;

/// Runs the CLI, under the memory cap when `capped`.
fn cli(args: &[&str], capped: bool) -> std::process::Output {
    let exe = env!("CARGO_BIN_EXE_autoselect");
    let cap = if capped {
        format!("ulimit -v {MEMORY_CAP_KB} && ")
    } else {
        String::new()
    };
    Command::new("sh")
        .arg("-c")
        .arg(format!("{cap}exec \"$0\" \"$@\""))
        .arg(exe)
        .args(args)
        .output()
        .expect("run the CLI under sh")
}

fn assert_clean_error(args: &[&str], code: i32, needle: &str) {
    assert_clean_exit(cli(args, true), args, code, needle);
}

fn assert_clean_exit(output: std::process::Output, args: &[&str], code: i32, needle: &str) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(
        output.status.code(),
        Some(code),
        "{args:?}: {:?} (a signal has no code), stderr: {stderr}",
        output.status
    );
    assert!(
        stderr.contains(needle),
        "{args:?}: stderr `{stderr}` lacks `{needle}`"
    );
}

#[test]
fn crafted_inputs_in_a_capped_child_end_in_clean_errors() {
    let scratch = Scratch::new();
    let weights = shipped_weights();
    let weights = weights.to_str().unwrap();
    for (name, bytes, expected) in hostile_cases() {
        let path = scratch.join(&format!("{name}.case.safetensors"));
        std::fs::write(&path, bytes).unwrap();
        let args = [
            "verify",
            "--weights",
            weights,
            "--case",
            path.to_str().unwrap(),
        ];
        assert_clean_error(&args, 2, expected);
    }
    let seqmap = scratch.join("huge.seqmap");
    std::fs::write(&seqmap, "0000 empty 000000 4294967295\n").unwrap();
    let out = scratch.join("out");
    let track = |extra: &[&str]| {
        let mut args = vec!["track", "--class", "Car", "--out", out.to_str().unwrap()];
        args.extend_from_slice(extra);
        args.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |args: Vec<String>, code, needle| {
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        assert_clean_error(&refs, code, needle);
    };
    run(
        track(&["--tracker", "kalman", "--seqmap", seqmap.to_str().unwrap()]),
        2,
        "exceeds the limit of 1000000 frames",
    );
    let autoselect = ["--tracker", "autoselect", "--weights", weights];
    for history in ["4000000000", "20000000"] {
        let mut args = autoselect.to_vec();
        args.extend(["--history", history]);
        run(track(&args), 2, "exceeds the limit 64");
    }
    let mut args = autoselect.to_vec();
    args.push("--edge-gate-m=-1");
    run(track(&args), 2, "-1 is negative");
}

// 11. A failed `track` leaves no truncated `--dump-selection` CSV.

#[test]
fn item11_failed_track_leaves_no_partial_selection_dump() {
    let scratch = Scratch::new();
    let data = scratch.join("data11");
    let det_dir = data.join("detections/pointrcnn/Car");
    std::fs::create_dir_all(&det_dir).unwrap();
    std::fs::create_dir_all(data.join("calib")).unwrap();
    let good = "0,2,298.3,165.1,458.2,293.4,8.29,1.96,1.81,4.75,-4.57,1.84,13.53,-2.11,-1.78\n\
                1,2,298.3,165.1,458.2,293.4,8.29,1.96,1.81,4.75,-4.50,1.84,13.60,-2.11,-1.78\n";
    std::fs::write(det_dir.join("0000.txt"), good).unwrap();
    // The second sequence fails after the first has written dump rows.
    std::fs::write(det_dir.join("0001.txt"), "0,2,oops\n").unwrap();
    let calib = format!("P2: 721.5 0 609.6 44.9 0 721.5 172.9 0.2 0 0 1 0.003\n{CALIB_REST}");
    for seq in ["0000", "0001"] {
        std::fs::write(data.join(format!("calib/{seq}.txt")), &calib).unwrap();
    }
    let seqmap = data.join("two.seqmap");
    std::fs::write(&seqmap, "0000 empty 000000 2\n0001 empty 000000 1\n").unwrap();
    let dump = data.join("selection.csv");
    let out = data.join("out");
    let weights = shipped_weights();
    let args = [
        "track",
        "--data",
        data.to_str().unwrap(),
        "--seqmap",
        seqmap.to_str().unwrap(),
        "--class",
        "Car",
        "--tracker",
        "autoselect",
        "--weights",
        weights.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--dump-selection",
        dump.to_str().unwrap(),
    ];
    // Not capped: the tracker's matrix kernels (faer's gemm) reserve
    // address space per thread in proportion to the L3 cache size.
    assert_clean_exit(cli(&args, false), &args, 2, "0001.txt:1");
    assert!(!dump.exists(), "a truncated selection dump was left behind");
    assert!(!data.join("selection.csv.partial").exists());
    // The same run without the broken sequence writes the whole dump.
    std::fs::write(&seqmap, "0000 empty 000000 2\n").unwrap();
    let output = cli(&args, false);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = std::fs::read_to_string(&dump).unwrap();
    assert_eq!(
        text.lines().count(),
        3,
        "header and one row per detection: {text}"
    );
}

// 3. Records whose header carries values past the limits are refused
// before anything runs (in a capped child, as a user would replay them).

#[test]
fn item03_record_header_past_the_limits_is_refused_by_replay() {
    let scratch = Scratch::new();
    use autoselect::io::record::{RecordWriter, RunSettings};
    use autoselect::session::Weights;
    let weights = Weights::read(&shipped_weights()).unwrap();
    // A record of no frames whose header holds `config`.
    let record = |name: &str, config: autoselect::Config| {
        let settings = RunSettings {
            weights_sha256: weights.sha256,
            weights_path: shipped_weights().to_str().unwrap().to_string(),
            config,
        };
        let (bytes, _) = RecordWriter::new(Vec::new(), &settings)
            .unwrap()
            .finish()
            .unwrap();
        let path = scratch.join(name);
        std::fs::write(&path, bytes).unwrap();
        path.to_str().unwrap().to_string()
    };
    for (key, spoil) in [
        (
            "config.history",
            (|c| c.history = 4_000_000_000) as fn(&mut autoselect::Config),
        ),
        ("config.crop_size", |c| c.crop_size = 100_000),
        ("config.edge_gate_m", |c| c.edge_gate_m = Some(-1.0)),
    ] {
        let mut config = weights.model.config().clone();
        spoil(&mut config);
        let path = record(&format!("{key}.asrec"), config);
        assert_clean_error(&["replay", &path], 2, key);
    }
    let path = record("threads.asrec", weights.model.config().clone());
    let args = ["replay", &path, "--threads", "4294967295"];
    assert_clean_error(&args, 2, "4294967295 exceeds the limit 256");
}

// 9. Damaged records read as corruption: tests/integration/record_replay.rs.

#[test]
fn oversized_scans_and_images_are_refused() {
    let scan = vec![0u8; (limits::MAX_SCAN_POINTS + 1) * 16];
    let error = kitti::parse_velodyne(&scan, Path::new("0000.bin"))
        .unwrap_err()
        .to_string();
    assert_mentions(
        &error,
        &[
            "0000.bin",
            "velodyne scan exceeds the limit of 2097152 points",
        ],
    );

    let mut png = Vec::new();
    let mut encoder = png::Encoder::new(&mut png, 10_000, 1);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().unwrap();
    writer.write_image_data(&[0u8; 10_000]).unwrap();
    writer.finish().unwrap();
    let error = kitti::decode_png(std::io::Cursor::new(png), Path::new("wide.png"))
        .unwrap_err()
        .to_string();
    assert_mentions(
        &error,
        &["wide.png", "image exceeds the limit", "10000 x 1"],
    );
}

/// The GNN is public API: slices that do not fit its widths, or a version-2
/// GNN called without the pairs' geometric features, are errors naming the
/// argument, not an out-of-bounds panic.
#[test]
fn gnn_forward_with_mismatched_inputs_is_an_error_naming_the_argument() {
    use autoselect::engine::gnn::{Gnn, GnnScratch, GEOMETRY_WIDTH};
    use autoselect::engine::layers::Params;
    let file = TensorFile::open(&shipped_weights()).unwrap();
    let model = Model::load(shipped_weights()).unwrap();
    let width = model.feature_width();
    let gnn = Gnn::load(&mut Params::new(&file), width, model.version()).unwrap();
    assert!(gnn.uses_geometry(), "the shipped model is version 2");
    let (m, n) = (3, 2);
    let (trk, det) = (vec![0.5; m * width], vec![0.25; n * width]);
    let (edges, mut affinity) = (vec![true; m * n], vec![0.0; m * n]);
    let geometry = vec![0.0; m * n * GEOMETRY_WIDTH];
    let mut scratch = GnnScratch::default();
    let mut run = |trk: &[f32], edges: &[bool], geometry: &[f32]| {
        gnn.forward(trk, &det, edges, geometry, &mut scratch, &mut affinity)
    };
    run(&trk, &edges, &geometry).unwrap();
    let error = run(&trk, &edges, &[]).unwrap_err().to_string();
    assert_mentions(&error, &["gnn.geometry", "0 values", "expected 60"]);
    let error = run(&trk[1..], &edges, &geometry).unwrap_err().to_string();
    assert_mentions(&error, &["gnn.tracklets"]);
    let error = run(&trk, &edges[1..], &geometry).unwrap_err().to_string();
    assert_mentions(&error, &["gnn.edges"]);
}
