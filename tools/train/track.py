"""Python re-implementation of the tracking rules (MODEL.md section 6) around the
reference forward (tools/reference/model.py), for export_cases.py: it yields
exactly the inputs the tracker feeds the network in every frame (tracklet
histories = boxes of the detections it associated). Births gating follows the
reference forward: its matches may use dropped detections, and only kept
unmatched detections start tracklets.

Evaluation and tuning use the engine and its evaluator (tune.py, heldout.sh),
never this module.
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Dict, List, Optional

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "reference"))
import data as D  # noqa: E402
import model as M  # noqa: E402


@dataclass
class Track:
    tid: int
    rows3: List[np.ndarray]
    rows2: List[np.ndarray]
    hits: int = 1
    misses: int = 0


class Tracker:
    def __init__(self, model: M.AutoSelectMOT, tr: Optional[M.TrackerCfg] = None):
        self.model = model
        self.tr = tr or model.tracker
        self.tracks: List[Track] = []
        self.next_id = 1

    def inputs(self, det3: np.ndarray, det2: np.ndarray) -> Dict[str, torch.Tensor]:
        h = self.tr.history
        m = len(self.tracks)
        b3 = np.zeros((m, h, 8), np.float32)
        b2 = np.zeros((m, h, 4), np.float32)
        ln = np.zeros(m, np.int64)
        for i, t in enumerate(self.tracks):
            ln[i] = len(t.rows3)
            b3[i, :ln[i]] = np.array(t.rows3)
            b2[i, :ln[i]] = np.array(t.rows2)
        return {"trk.box3d": torch.from_numpy(b3), "trk.box2d": torch.from_numpy(b2), "trk.len": torch.from_numpy(ln),
                "det.box3d": torch.tensor(det3, dtype=torch.float32).reshape(-1, 8),
                "det.box2d": torch.tensor(det2, dtype=torch.float32).reshape(-1, 4)}

    def step(self, f: int, det3: np.ndarray, det2: np.ndarray):
        inp = self.inputs(det3, det2)
        out = self.model(inp)
        keep = out["out.keep"].numpy().astype(bool)
        pairs = out["out.match"].tolist()
        d3 = inp["det.box3d"].numpy()
        d2 = inp["det.box2d"].numpy()
        h = self.tr.history
        matched_t = {i: j for i, j in pairs}
        matched_d = {j for _, j in pairs}
        reported = []
        for i, t in enumerate(self.tracks):
            if i in matched_t:
                j = matched_t[i]
                t.rows3 = (t.rows3 + [d3[j]])[-h:]
                t.rows2 = (t.rows2 + [d2[j]])[-h:]
                t.hits += 1
                t.misses = 0
                if t.hits >= self.tr.min_hits or f < self.tr.min_hits:
                    reported.append((t.tid, j))
            else:
                t.misses += 1
        for j in range(len(d3)):
            if keep[j] and j not in matched_d:
                t = Track(self.next_id, [d3[j]], [d2[j]])
                self.next_id += 1
                self.tracks.append(t)
                if t.hits >= self.tr.min_hits or f < self.tr.min_hits:
                    reported.append((t.tid, j))
        self.tracks = [t for t in self.tracks if t.misses < self.tr.max_age]
        return inp, out, keep, reported


def run_sequence(model, frames: List[D.Frame], tr=None, on_frame=None):
    trk = Tracker(model, tr)
    res = []
    for fr in frames:
        inp, out, keep, rep = trk.step(fr.frame, fr.det3, fr.det2)
        if on_frame is not None:
            on_frame(fr, inp, out, keep)
        res.append((keep, rep))
    return res
