"""Golden cases from the shipped models: one real hold-out frame each.

    python tools/train/export_cases.py [--names car_frame,car_instance,...]  (default: all nine)

For weights/<name>.safetensors, runs the Python tracker (track.py) over the
hold-out sequences and picks the first frame (sequence order 0000, 0005,
0011) with M >= 3 tracklets, N >= 3 detections, at least one dropped and at
least two kept detections (for the `none` files: any keep mask), at least
two accepted matches, and safe margins: no score within 2e-3 of tau /
score_threshold, no lambda within 2e-3 of lambda_threshold, no edge affinity
within 2e-3 of affinity_threshold, no BEV distance within 2e-3 of
edge_gate_m ("strict", the only rule for Car).

Pedestrian and Cyclist frames hold few objects (fold 1 hold-out: at most 7
detections a frame) and some of their tuned selections drop almost nothing
(weights/README.md, "Golden cases"), so for these
classes, when no hold-out frame meets a rule, the next rule of RULES is
tried: first M >= 2 and N >= 2; then the dropped detection is no longer
required (a selection that drops no detection in any hold-out frame meeting
the other conditions), with M, N >= 3 before M, N >= 2. The matches and the
margins are never relaxed. CASES.json records the rule each case met. The
frame's
inputs are exactly what the tracker fed the network (tracklet histories =
boxes of the detections it associated). The case is written with
tools/reference/export.py to fixtures/shipped/<name>.case.safetensors; the
weights file export.py writes alongside is compared byte for byte with
weights/<name>.safetensors (and then discarded), so the case pairs with the
shipped file.
"""
from __future__ import annotations

import argparse
import filecmp
import json
import os
import sys
import tempfile

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "reference"))
import data as D  # noqa: E402
import export as E  # noqa: E402
import model as M  # noqa: E402
import track  # noqa: E402

MARGIN = 2e-3  # how far every thresholded value must be from its threshold

# (name, min tracklets M, min detections N, a dropped detection required),
# strictest first; Car uses only the first (see the docstring)
RULES = (("strict", 3, 3, True),
         ("M>=2,N>=2", 2, 2, True),
         ("no drop", 3, 3, False),
         ("M>=2,N>=2,no drop", 2, 2, False))
RELAXED_CLASSES = ("Pedestrian", "Cyclist")


def rules_for(cls: str):
    return RULES if cls in RELAXED_CLASSES else RULES[:1]


class Found(Exception):
    pass


def ok_frame(model: M.AutoSelectMOT, fr, inp, out, keep, need_drop: bool, min_m: int = 3,
             min_n: int = 3) -> bool:
    tr = model.tracker
    m, n = inp["trk.len"].shape[0], inp["det.box3d"].shape[0]
    if m < min_m or n < min_n or keep.sum() < 2:
        return False
    if need_drop and keep.all():
        return False
    s = inp["det.box3d"][:, 7]
    if "out.tau" in out and bool(((s - out["out.tau"]).abs() < MARGIN).any()):
        return False
    if "out.lambda" in out and bool(((out["out.lambda"] - np.float32(tr.lambda_threshold)).abs() < MARGIN).any()):
        return False
    if model.cfg.selection == "none" and tr.score_threshold is not None and \
            bool(((s - np.float32(tr.score_threshold)).abs() < MARGIN).any()):
        return False
    edges = model.debug["edges"]
    a = out["out.affinity"]
    if bool(((a - np.float32(tr.affinity_threshold)).abs()[edges] < MARGIN).any()):
        return False
    _, dist = model.gate(inp["trk.box3d"], inp["trk.len"], inp["det.box3d"])
    if tr.edge_gate_m is not None and bool(((dist - np.float32(tr.edge_gate_m)).abs() < MARGIN).any()):
        return False
    return out["out.match"].shape[0] >= 2


def export_one(name: str, root: str):
    wpath = os.path.join(root, "weights", f"{name}.safetensors")
    from safetensors import safe_open
    from safetensors.torch import load_file
    with safe_open(wpath, "pt") as f:
        md = dict(f.metadata())
    sd = load_file(wpath)
    model = M.from_state_dict(sd, md)
    found = {}

    for rule, min_m, min_n, drop in rules_for(md["class"]):
        need_drop = drop and md["selection"] != "none"

        def cb(fr, inp, out, keep):
            if ok_frame(model, fr, inp, out, keep, need_drop, min_m, min_n):
                found.update(seq=fr.seq, frame=fr.frame, rule=rule,
                             inp={k: v.clone() for k, v in inp.items()})
                raise Found

        for seq in D.HELDOUT:
            frames = D.load(md["class"], [seq], int(md["history"]))
            try:
                track.run_sequence(model, frames, on_frame=cb)
            except Found:
                break
        if found:
            break
    assert found, f"{name}: no frame satisfies the constraints"
    case = os.path.join(root, "fixtures", "shipped", f"{name}.case.safetensors")
    with tempfile.TemporaryDirectory() as td:
        tmpw = os.path.join(td, "w.safetensors")
        meta = {k: v for k, v in md.items() if k not in ("format", "version", "selection")}
        out = E.export(sd, found["inp"], tmpw, case, md["selection"], **meta)
        assert filecmp.cmp(tmpw, wpath, shallow=False), f"{name}: re-exported weights differ from {wpath}"
    info = {"seq": found["seq"], "frame": found["frame"], "M": int(found["inp"]["trk.len"].shape[0]),
            "N": int(found["inp"]["det.box3d"].shape[0]), "keep": out["out.keep"].tolist(),
            "match": out["out.match"].tolist(), "rule": found["rule"]}
    print(name, json.dumps(info))
    return info


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--names", default=",".join(f"{c}_{s}" for c in ("car", "pedestrian", "cyclist")
                                                 for s in ("frame", "instance", "none")))
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    root = D.REPO
    index = os.path.join(root, "fixtures", "shipped", "CASES.json")
    infos = {}
    if os.path.exists(index):  # a partial --names run keeps the other cases' entries
        with open(index) as f:
            infos = json.load(f)
    infos.update({n: export_one(n, root) for n in args.names.split(",")})
    with open(index, "w") as f:
        json.dump(infos, f, indent=1, sort_keys=True)
        f.write("\n")


if __name__ == "__main__":
    main()
