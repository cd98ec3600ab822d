"""Tune the tracker settings of a trained model with the project's own tools.

    python tools/train/tune.py --weights /tmp/car_frame.safetensors \
        --grid tau_offset=0,1,2 --grid affinity_threshold=0.3,0.5

Every combination of the grid is run with the release engine
(`target/release/autoselect track`, then `autoselect eval`, the project's
AB3DMOT-protocol evaluator) on the inner validation part of the training
sequences (data.inner_split: the first data.VAL_FRAC of each data.FIT
sequence), never on the hold-out. Keys the CLI can override are passed as
`--key value`; the others (`tau_offset`, `selection_gates`, `report_score`)
go into a temporary copy of the weights file. The score of a row is the mean
of sAMOTA and MOTA over 3D IoU 0.25 and 0.7 for Car, of sAMOTA over 0.25 and
0.5 for Pedestrian and Cyclist (EVAL_IOUS, SCORED); rows are printed best last.

`AUTOSELECT_BIN` overrides the engine binary. The engine steps frames 0..count-1 of a seqmap line and refuses records past
them, so the validation view is a temporary data directory with the head of
each detection and label file (and the calibration linked).

With `--paper-selection` the best row is chosen among the rows whose
selection meets the paper's criterion on these frames (at least 45 % of the
false-positive detections removed for less than 1 point of recall), and
among all rows when none does (rows are then sorted by that first).

`--fixed-thresholds` instead prints the evaluator's best track-score
threshold at each IoU on these frames (the third MOTA of the model card:
at a threshold fixed on training data, `autoselect eval --score-threshold`).

`--write OUT --set key=value ...` instead rewrites the file's metadata (and
applies a `tau_offset`) to OUT.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
from typing import Dict, List

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "reference"))
import data as D  # noqa: E402
import stwrite  # noqa: E402

ENGINE = os.environ.get("AUTOSELECT_BIN", os.path.join(D.REPO, "target", "release", "autoselect"))
CLI_KEYS = ("min_hits", "max_age", "history", "lambda_threshold", "edge_gate_m", "affinity_threshold",
            "score_threshold")
# The tuning score: the mean of sAMOTA and MOTA over these IoUs for Car;
# sAMOTA only for Pedestrian and Cyclist, whose MOTA at tight IoUs is far
# below zero for every tracker (a handful of GT boxes per frame) and whose
# aim is the baseline's sAMOTA.
EVAL_IOUS = {"Car": ("0.25", "0.7"), "Pedestrian": ("0.25", "0.5"), "Cyclist": ("0.25", "0.5")}
SCORED = {"Car": ("sAMOTA", "MOTA"), "Pedestrian": ("sAMOTA",), "Cyclist": ("sAMOTA",)}


def with_tau_offset(sd, offset: float):
    """tau_offset (frame selection only): adds a constant to the bias of the
    last Linear of select.frame, i.e. tau' = tau + offset (a calibration of the
    frame-level threshold)."""
    if offset == 0.0:
        return sd
    sd = dict(sd)
    k = max((n for n in sd if n.startswith("select.frame.") and n.endswith(".bias")),
            key=lambda n: int(n.split(".")[2]))
    sd[k] = (sd[k].double() + offset).float()
    return sd


def rewrite(sd, md: Dict[str, str], path: str):
    md = dict(md)
    sd = with_tau_offset(sd, float(md.pop("tau_offset", "0")))
    stwrite.save(sd, path, md)
    stwrite.check_roundtrip(sd, path, md)


def head_lines(src: str, dst: str, count: int, sep):
    """Copies the lines of a KITTI file whose first field (the frame) is < count."""
    with open(src) as f, open(dst, "w") as g:
        for line in f:
            p = line.split(sep, 1)
            if p and p[0].strip() and int(p[0]) < count:
                g.write(line)


def validation_view(cls: str, seqs: List[str], root: str, whole: bool = False) -> str:
    """The inner validation part as a data directory (``whole``: the whole
    sequences, for a model trained without them); returns its seqmap."""
    counts = {s: (D.seq_lengths()[s] if whole else D.inner_val_count(s)) for s in seqs}
    det_dir = os.path.join(root, "detections", "pointrcnn", cls)
    os.makedirs(det_dir)
    os.makedirs(os.path.join(root, "labels"))
    os.makedirs(os.path.join(root, "calib"))
    for s, k in counts.items():
        head_lines(os.path.join(D.KITTI, "detections", "pointrcnn", cls, f"{s}.txt"),
                   os.path.join(det_dir, f"{s}.txt"), k, ",")
        head_lines(os.path.join(D.KITTI, "labels", f"{s}.txt"), os.path.join(root, "labels", f"{s}.txt"), k, None)
        os.symlink(os.path.join(D.KITTI, "calib", f"{s}.txt"), os.path.join(root, "calib", f"{s}.txt"))
    seqmap = os.path.join(root, "val.seqmap")
    D.write_seqmap(seqmap, counts)
    return seqmap


def run_engine(cls: str, weights, cli: Dict[str, str], root: str, seqmap: str, out: str,
               eval_flags: List[str], ious=None) -> Dict:
    """track + eval (weights None: the Kalman baseline) at ``ious`` (the class's EVAL_IOUS by default);
    returns {iou: report} of the evaluator's JSON,
    and for a learned tracker under "selection" the paper's selection measure of the run
    (`autoselect selection-report` on its `--dump-selection`)."""
    cmd = [ENGINE, "track", "--data", root, "--seqmap", seqmap, "--class", cls, "--out", out]
    cmd += ["--tracker", "kalman"] if weights is None else [
        "--tracker", "autoselect", "--weights", weights, "--dump-selection", out + ".csv"]
    for k, v in cli.items():
        cmd.append(f"--{k.replace('_', '-')}={v}")
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    js = out + ".json"
    subprocess.run([ENGINE, "eval", "--class", cls.lower(), "--seqmap", seqmap, "--labels",
                    os.path.join(root, "labels"), "--iou", ",".join(ious or EVAL_IOUS[cls]), "--json", js, *eval_flags, out],
                   check=True, stdout=subprocess.DEVNULL)
    with open(js) as f:
        (per_iou,) = json.load(f).values()
    if weights is not None:
        subprocess.run([ENGINE, "selection-report", "--class", cls, "--data", root, "--seqmap", seqmap,
                        "--json", out + ".selection.json", out + ".csv"], check=True, stdout=subprocess.DEVNULL)
        with open(out + ".selection.json") as f:
            per_iou["selection"] = json.load(f)
    return per_iou


def fixed_thresholds(cls: str, weights, root: str, seqmap: str, out: str, eval_flags: List[str]) -> Dict[str, float]:
    """The evaluator's best track-score threshold at 3D IoU 0.25, 0.5 and 0.7
    on these frames (weights None: the Kalman baseline): thresholds fixed on
    training data, for `autoselect eval --score-threshold` on a hold-out."""
    ious = ("0.25", "0.5", "0.7")
    per_iou = run_engine(cls, weights, {}, root, seqmap, out, eval_flags, ious)
    return {iou: per_iou[iou]["best_threshold"] for iou in ious}


def score(cls: str, per_iou: Dict) -> float:
    values = [per_iou[i][m] for i in EVAL_IOUS[cls] for m in SCORED[cls]]
    return sum(values) / len(values)


def row(cls: str, desc: str, r: Dict) -> str:
    return f"{desc}: score {100 * score(cls, r):.2f} " + " ".join(
        f"| IoU {i}: sAMOTA {100 * r[i]['sAMOTA']:.2f} MOTA {100 * r[i]['MOTA']:.2f} IDS {r[i]['IDS']} "
        f"FP {r[i]['FP']} FN {r[i]['FN']}" for i in EVAL_IOUS[cls]) + selection_measure(r)


# The paper's selection criterion (AutoSelect, Weng & Kitani): at least
# this share of FP detections removed for less than this many points of
# recall lost.
PAPER_FP_REMOVED = 0.45
PAPER_RECALL_LOST = 0.01


def meets_paper_selection(r: Dict) -> bool:
    s = r.get("selection")
    return s is not None and s["fp_removed"] >= PAPER_FP_REMOVED and \
        s["recall_before"] - s["recall_after"] < PAPER_RECALL_LOST


def selection_measure(r: Dict) -> str:
    if "selection" not in r:
        return ""
    s = r["selection"]
    lost = 100 * (s["recall_before"] - s["recall_after"])
    return f" | selection: FP removed {100 * s['fp_removed']:.1f} %, recall lost {lost:.2f} points"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", required=True)
    ap.add_argument("--grid", action="append", default=[])
    ap.add_argument("--seqs", default=",".join(D.FIT), help="training sequences whose inner validation part is used")
    ap.add_argument("--holdout", default=",".join(D.HELDOUT), help="sequences tuning must never see")
    ap.add_argument("--whole", action="store_true",
                    help="validate on the whole --seqs sequences (leave-sequences-out: the model must not have "
                         "been trained on them)")
    ap.add_argument("--stable-means", action="store_true",
                    help="score with `eval --stable-means` (no ulp drift of a track's mean between passes: with a "
                         "few long tracks the replicated drift decides whole blocks of recall levels)")
    ap.add_argument("--set", action="append", default=[], help="with --write: key=value")
    ap.add_argument("--kalman", action="store_true", help="also print the Kalman baseline's row")
    ap.add_argument("--paper-selection", action="store_true",
                    help="choose the best row among those whose selection meets the paper's criterion "
                         "(>= 45 %% of FP detections removed, < 1 point of recall lost) on these frames, "
                         "the best row of all when none does")
    ap.add_argument("--fixed-thresholds", action="store_true",
                    help="print the evaluator's best track-score threshold at IoU 0.25, 0.5 and 0.7 on these "
                         "frames for the weights (and, with --kalman, for the Kalman baseline) and exit: "
                         "thresholds fixed on training data for `autoselect eval --score-threshold`")
    ap.add_argument("--write", default=None, help="rewrite the file's metadata (--set) to this path and exit")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from safetensors import safe_open
    from safetensors.torch import load_file
    with safe_open(args.weights, "pt") as f:
        md0 = dict(f.metadata())
    sd = load_file(args.weights)
    if args.write:
        md = dict(md0)
        md.update(dict(kv.split("=", 1) for kv in args.set))
        rewrite(sd, md, args.write)
        print("wrote", args.write, md)
        return
    eval_flags = ["--stable-means"] if args.stable_means else []
    seqs = args.seqs.split(",")
    if set(seqs) & set(args.holdout.split(",")):
        sys.exit("tuning must not use the hold-out sequences")
    if args.fixed_thresholds:
        with tempfile.TemporaryDirectory() as td:
            root = os.path.join(td, "data")
            seqmap = validation_view(md0["class"], seqs, root, args.whole)
            for name, weights in ([("kalman", None)] if args.kalman else []) + [("weights", args.weights)]:
                found = fixed_thresholds(md0["class"], weights, root, seqmap, os.path.join(td, name), eval_flags)
                print(f"{name}: " + " ".join(f"IoU {iou}: {t!r}" for iou, t in found.items()))
        return
    keys, vals = [], []
    for g in args.grid:
        k, _, v = g.partition("=")
        keys.append(k)
        vals.append(v.split(","))
    rows = []
    with tempfile.TemporaryDirectory() as td:
        root = os.path.join(td, "data")
        seqmap = validation_view(md0["class"], seqs, root, args.whole)
        if args.kalman:
            print(row(md0["class"], "kalman", run_engine(md0["class"], None, {}, root, seqmap, os.path.join(td, "kalman"),
                                                         eval_flags)))
        for n, combo in enumerate(itertools.product(*vals)):
            setting = dict(zip(keys, combo))
            cli = {k: v for k, v in setting.items() if k in CLI_KEYS}
            in_file = {k: v for k, v in setting.items() if k not in CLI_KEYS}
            weights = args.weights
            if in_file:
                weights = os.path.join(td, f"w{n}.safetensors")
                rewrite(sd, {**md0, **in_file}, weights)
            r = run_engine(md0["class"], weights, cli, root, seqmap, os.path.join(td, f"out{n}"), eval_flags)
            line = row(md0["class"], " ".join(f"{k}={v}" for k, v in setting.items()), r)
            print(line, flush=True)
            rows.append((meets_paper_selection(r) if args.paper_selection else False,
                         score(md0["class"], r), line))
    rows.sort()
    if args.paper_selection:
        print("meets the paper's selection criterion:", "yes" if rows[-1][0] else "no row does")
    print("best:", rows[-1][2])


if __name__ == "__main__":
    main()
