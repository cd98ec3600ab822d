"""The Python package against the CLI: the same files byte for byte, the
same evaluation numbers, and engine errors surfacing as exceptions.

Run from the repository root (the shipped weights and ../shared/data/kitti
are found from there); the CLI binary is $AUTOSELECT_CLI or
target/debug/autoselect.
"""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import autoselect

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data" / "kitti"
WEIGHTS = ROOT / "weights"
CLI = Path(os.environ.get("AUTOSELECT_CLI", ROOT / "target" / "debug" / "autoselect"))
# Two train sequences with ground truth: a short one and a long one.
SEQUENCES = ["0000", "0003"]


@pytest.fixture(scope="module")
def data():
    if not DATA.is_dir():
        pytest.fail(f"{DATA} is missing (the KITTI tests need it)")
    return DATA


@pytest.fixture(scope="module")
def seqmap(data, tmp_path_factory):
    lines = [
        line
        for line in (data / "splits" / "train.seqmap").read_text().splitlines()
        if line.split()[0] in SEQUENCES
    ]
    path = tmp_path_factory.mktemp("seqmap") / "two.seqmap"
    path.write_text("\n".join(lines) + "\n")
    return path


def cli(*args):
    if not CLI.is_file():
        pytest.fail(f"{CLI} is missing: build it with `cargo build` first")
    subprocess.run([str(CLI), *map(str, args)], check=True, cwd=ROOT, capture_output=True)


def files_of(directory):
    return {p.name: p.read_bytes() for p in sorted(Path(directory).iterdir())}


@pytest.mark.parametrize(
    "tracker, weights, overrides, flags",
    [
        ("autoselect", "car_frame.safetensors", {}, []),
        ("autoselect", None, {}, []),  # both default to autoselect.default_weights("Car")
        ("autoselect", "car_instance.safetensors", {"max_age": 4, "lambda_threshold": 0.3},
         ["--max-age", "4", "--lambda-threshold", "0.3"]),
        ("autoselect", "car_instance.safetensors",
         {"selection_gates": "births", "report_score": "lambda"},
         ["--selection-gates", "births", "--report-score", "lambda"]),
        ("kalman", None, {"min_hits": 2}, ["--min-hits", "2"]),
        ("kalman", None, {"report": "raw"}, ["--report", "raw"]),
    ],
)
def test_track_kitti_writes_the_cli_files(data, seqmap, tmp_path, tracker, weights, overrides, flags):
    weights_args = [] if weights is None else ["--weights", WEIGHTS / weights]
    cli("track", "--data", data, "--seqmap", seqmap, "--class", "Car", "--tracker", tracker,
        *weights_args, "--out", tmp_path / "cli", *flags)
    summary = autoselect.track_kitti(
        data, seqmap, "Car", tmp_path / "py", tracker=tracker,
        weights=None if weights is None else WEIGHTS / weights, **overrides)
    cli_files = files_of(tmp_path / "cli")
    assert sorted(cli_files) == [f"{s}.txt" for s in SEQUENCES]
    assert files_of(tmp_path / "py") == cli_files
    assert summary["sequences"] == len(SEQUENCES)
    assert summary["objects"] == sum(b.count(b"\n") for b in cli_files.values())


def test_selection_dump_equals_the_cli(data, seqmap, tmp_path):
    weights = WEIGHTS / "car_frame.safetensors"
    cli("track", "--data", data, "--seqmap", seqmap, "--class", "Car", "--tracker", "autoselect",
        "--weights", weights, "--out", tmp_path / "cli", "--dump-selection", tmp_path / "cli.csv")
    autoselect.track_kitti(data, seqmap, "Car", tmp_path / "py", weights=weights,
                           dump_selection=tmp_path / "py.csv")
    assert (tmp_path / "py.csv").read_bytes() == (tmp_path / "cli.csv").read_bytes()


def test_failed_run_leaves_no_selection_dump(data, seqmap, tmp_path):
    # The kalman tracker has no selection to dump: the run fails after the
    # dump was opened, and neither it nor its temporary file remains.
    dump = tmp_path / "selection.csv"
    with pytest.raises(autoselect.AutoselectError, match="--dump-selection"):
        autoselect.track_kitti(data, seqmap, "Car", tmp_path / "out", tracker="kalman",
                               dump_selection=dump)
    assert not dump.exists()
    assert not (tmp_path / "selection.csv.partial").exists()


def read_detections(path):
    """PointRCNN detections by frame: rows of x, y, z, l, w, h, rot_y, score."""
    rows = np.loadtxt(path, delimiter=",", ndmin=2)
    frame, score, (h, w, l, x, y, z, ry) = rows[:, 0].astype(int), rows[:, 6], rows[:, 7:14].T
    boxes = np.stack([x, y, z, l, w, h, ry, score], axis=1)
    return {f: boxes[frame == f] for f in np.unique(frame)}


def test_streaming_tracker_reports_what_the_cli_writes(data, seqmap, tmp_path):
    # The quick start: step a sequence frame by frame from numpy.
    model = autoselect.Model(WEIGHTS / "car_frame.safetensors")
    tracker = autoselect.Tracker(model)
    calib = autoselect.read_calib(data / "calib" / "0000.txt")
    frames = dict(autoselect.read_seqmap(data / "splits" / "train.seqmap"))["0000"]
    detections = read_detections(data / "detections" / "pointrcnn" / "Car" / "0000.txt")
    lines = []
    for f in range(frames):
        out = tracker.step(detections.get(f, np.zeros((0, 8))), calib=calib)
        assert out.kept.shape == (len(detections.get(f, [])),)
        assert out.tau is not None and out.lambda_ is None
        assert out.affinity.shape == (len(out.tracklet_ids), len(out.kept))
        for i, b, s in zip(out.ids, out.boxes, out.scores):
            x, y, z, l, w, h, ry = b
            lines.append(" ".join(f"{v:.6f}" for v in (h, w, l, x, y, z, ry, s)) + f" {f} {i}")
    cli("track", "--data", data, "--seqmap", seqmap, "--class", "Car",
        "--tracker", "autoselect", "--weights", WEIGHTS / "car_frame.safetensors",
        "--out", tmp_path)
    expected = []
    for line in (tmp_path / "0000.txt").read_text().splitlines():
        fields = line.split()
        expected.append(" ".join(fields[10:18]) + f" {fields[0]} {fields[1]}")
    assert lines == expected


def test_evaluate_equals_eval_json(data, seqmap, tmp_path):
    autoselect.track_kitti(data, seqmap, "Car", tmp_path / "res", tracker="kalman")
    cli("eval", "--labels", data / "labels", "--seqmap", seqmap, "--class", "car",
        "--iou", "0.25,0.5,0.7", "--json", tmp_path / "cli.json", tmp_path / "res")
    expected = json.loads((tmp_path / "cli.json").read_text())
    got = autoselect.evaluate(tmp_path / "res", data / "labels", seqmap, "car", [0.25, 0.5, 0.7])
    assert got == expected
    assert set(got["car"]) == {"0.25", "0.5", "0.7"}
    assert 0.0 < got["car"]["0.25"]["sAMOTA"] <= 1.0


def test_verify_shipped_cases():
    names = [p.name[: -len(".safetensors")] for p in sorted(WEIGHTS.glob("*.safetensors"))]
    assert len(names) >= 9, names
    for name in names:
        report = autoselect.verify(WEIGHTS / f"{name}.safetensors",
                                   ROOT / "fixtures" / "shipped" / f"{name}.case.safetensors")
        assert report["passed"] is True
        assert report["outputs"], "a shipped case holds expected outputs"
        for row in report["outputs"]:
            assert set(row) == {"name", "shape", "max_abs_error", "tolerance", "passed"}
            assert row["passed"]


def test_verify_reports_a_mismatch():
    # The frame model's weights against the instance model's case: an
    # output is off (or the case does not fit), never a silent pass.
    try:
        report = autoselect.verify(WEIGHTS / "car_frame.safetensors",
                                   ROOT / "fixtures" / "shipped" / "car_instance.case.safetensors")
    except autoselect.AutoselectError:
        return
    assert report["passed"] is False


def test_default_weights_per_class():
    # The engine's per-class default: a shipped file of that class, named
    # <class>_<selection> after its own metadata.
    for cls in ["Car", "Pedestrian", "Cyclist"]:
        path = ROOT / autoselect.default_weights(cls)
        model = autoselect.Model(path)
        assert model.class_name == cls
        assert path.name == f"{cls.lower()}_{model.selection}.safetensors"
        assert Path(autoselect.default_weights(cls)).parts[0] == "weights"


def test_model_metadata(data):
    calib = autoselect.read_calib(data / "calib" / "0000.txt")
    model = autoselect.Model(WEIGHTS / "car_instance.safetensors")
    assert model.class_name == "Car"
    assert model.selection == "instance"
    assert set(model.config) >= {"history", "min_hits", "max_age", "affinity_threshold"}
    same = autoselect.Model.from_bytes((WEIGHTS / "car_instance.safetensors").read_bytes())
    assert same.sha256 == model.sha256 and same.config == model.config
    tracker = autoselect.Tracker(model, max_age=7, history=3)
    assert tracker.config["max_age"] == 7 and tracker.config["history"] == 3
    boxes = np.array([[1.0, 1.6, 12.0, 4.0, 1.7, 1.5, 0.2, 6.0]], dtype=np.float32)
    out = tracker.step(boxes, calib=calib)
    assert out.tau is None and out.lambda_.shape == (1,)


# --- errors are exceptions with the engine's message -----------------------


def test_missing_weights_file_names_the_path(tmp_path):
    with pytest.raises(autoselect.AutoselectError, match="nope.safetensors"):
        autoselect.Model(tmp_path / "nope.safetensors")


def test_malformed_weights_name_the_problem():
    with pytest.raises(autoselect.AutoselectError, match="<bytes>: not a valid safetensors file"):
        autoselect.Model.from_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{\"a\": 1}")
    good = (WEIGHTS / "car_frame.safetensors").read_bytes()
    with pytest.raises(autoselect.AutoselectError, match="mine"):
        autoselect.Model.from_bytes(good[: len(good) // 2], origin="mine")


def test_bad_frames_are_rejected_and_leave_the_tracker_usable(data):
    calib = autoselect.read_calib(data / "calib" / "0000.txt")
    with pytest.raises(autoselect.AutoselectError, match="frame.calibration"):
        autoselect.Tracker(autoselect.Model(WEIGHTS / "car_frame.safetensors")).step(np.zeros((0, 8)))
    tracker = autoselect.Tracker(autoselect.Model(WEIGHTS / "car_frame.safetensors"))
    good = np.array([[1.0, 1.6, 12.0, 4.0, 1.7, 1.5, 0.2, 6.0]])
    with pytest.raises(ValueError, match=r"boxes: expected shape \[N, 8\]"):
        tracker.step(np.zeros((2, 7)), calib=calib)
    bad = good.copy()
    bad[0, 2] = np.nan
    with pytest.raises(autoselect.AutoselectError, match=r"detections\[0\]"):
        tracker.step(bad, calib=calib)
    with pytest.raises(TypeError, match="boxes"):
        tracker.step("not boxes", calib=calib)
    assert tracker.step(good, calib=calib).ids.tolist() == [1]


def test_unknown_override_is_a_type_error():
    model = autoselect.Model(WEIGHTS / "car_frame.safetensors")
    with pytest.raises(TypeError, match="max_agee"):
        autoselect.Tracker(model, max_agee=3)
    with pytest.raises(TypeError, match="min_hits"):
        autoselect.Tracker(model, min_hits="three")
    with pytest.raises(TypeError, match="report"):
        autoselect.Tracker(model, report="raw")


def test_unknown_setting_name_lists_the_known_ones():
    model = autoselect.Model(WEIGHTS / "car_frame.safetensors")
    with pytest.raises(autoselect.AutoselectError, match="sometimes.*all, births"):
        autoselect.Tracker(model, selection_gates="sometimes")
    tracker = autoselect.Tracker(model, selection_gates="births")
    assert tracker.config["selection_gates"] == "births"


def test_malformed_seqmap_names_file_and_line(data, tmp_path):
    seqmap = tmp_path / "bad.seqmap"
    seqmap.write_text("0000 empty 000000 000154\n0002 empty 000000 many\n")
    with pytest.raises(autoselect.AutoselectError, match=r"bad.seqmap:2"):
        autoselect.track_kitti(data, seqmap, "Car", tmp_path / "out", tracker="kalman")


def test_malformed_calibration_names_the_key(tmp_path):
    calib = tmp_path / "calib.txt"
    calib.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(autoselect.AutoselectError, match="calib.txt"):
        autoselect.read_calib(calib)


def test_evaluate_of_missing_results_names_the_file(data, seqmap, tmp_path):
    with pytest.raises(autoselect.AutoselectError, match="0000.txt"):
        autoselect.evaluate(tmp_path, data / "labels", seqmap, "car", [0.25])
