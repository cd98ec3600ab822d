"""KITTI data pipeline for training the shipped AutoSelect models.

Reads the PointRCNN detections, the train-split labels and the calibration
from ``../shared/data/kitti`` (relative to the repository root; override with
``KITTI_ROOT``), and builds, per frame:

* the detections of one class (file order), as contract boxes
  ``[x, y, z, l, w, h, theta, s]`` and their projected 2D boxes
  ``[xc, yc, w, h]`` (MODEL.md section 7, P2, depth clamped at 0.1 m);
* TP/FP labels: Hungarian on exact rotated-box 3D IoU between the detections
  and the ground-truth objects of the class, a pair counts when IoU >= iou_min
  (0.25 for Car, 0.25 for Pedestrian / Cyclist too); a matched detection is a
  TP and carries the GT track id; an unmatched detection that overlaps a
  neighbour-class box (Van for Car, Person_sitting for Pedestrian) with
  IoU >= iou_min is "ignored" (label -1: no loss, not counted as FP); every
  other detection is an FP (label 0);
* tracklets as the tracker would hold them (see ``build_frames``).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np
from scipy.optimize import linear_sum_assignment

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
KITTI = os.environ.get("KITTI_ROOT", os.path.join(os.path.dirname(REPO), "shared", "data", "kitti"))

TRAIN_SEQS = ["0000", "0002", "0003", "0004", "0005", "0007", "0009", "0011", "0017", "0020"]
HELDOUT = ["0000", "0005", "0011"]           # cross-validation hold-out (never trained on)
FIT = [s for s in TRAIN_SEQS if s not in HELDOUT]
# Inner validation split inside the training sequences (early stopping and
# every threshold): the first VAL_FRAC of each training sequence's frames.
# The head, not the tail, so that the engine can track exactly those frames
# (a seqmap line steps frames 0..count-1; see inner_val_seqmap).
VAL_FRAC = 0.25
TYPE_CODE = {"Pedestrian": 1, "Car": 2, "Cyclist": 3}
NEIGHBOUR = {"Car": ("Van",), "Pedestrian": ("Person_sitting",), "Cyclist": ()}
IOU_MIN = {"Car": 0.25, "Pedestrian": 0.25, "Cyclist": 0.25}


def seq_lengths() -> Dict[str, int]:
    out = {}
    with open(os.path.join(KITTI, "splits", "train.seqmap")) as f:
        for line in f:
            p = line.split()
            if len(p) >= 4:
                out[p[0]] = int(p[3])
    return out


def read_p2(seq: str) -> np.ndarray:
    with open(os.path.join(KITTI, "calib", f"{seq}.txt")) as f:
        for line in f:
            if line.startswith("P2:"):
                return np.array([float(v) for v in line.split()[1:13]]).reshape(3, 4)
    raise ValueError(f"calib {seq}: no P2")


def read_dets(cls: str, seq: str) -> Dict[int, np.ndarray]:
    """frame -> [n, 8] boxes (x, y, z, l, w, h, rot_y, score), file order."""
    out: Dict[int, List[List[float]]] = {}
    path = os.path.join(KITTI, "detections", "pointrcnn", cls, f"{seq}.txt")
    with open(path) as f:
        for line in f:
            p = line.strip().split(",")
            if len(p) < 15:
                continue
            fr = int(p[0])
            score, h, w, l, x, y, z, ry = (float(v) for v in p[6:14])
            out.setdefault(fr, []).append([x, y, z, l, w, h, ry, score])
    return {k: np.array(v, dtype=np.float64) for k, v in out.items()}


def read_labels(cls: str, seq: str):
    """frame -> (ids [k], boxes [k, 7]) of the class, and frame -> neighbour boxes [k, 7]."""
    gt: Dict[int, Tuple[list, list]] = {}
    nb: Dict[int, list] = {}
    with open(os.path.join(KITTI, "labels", f"{seq}.txt")) as f:
        for line in f:
            p = line.split()
            fr, tid, typ = int(p[0]), int(p[1]), p[2]
            h, w, l, x, y, z, ry = (float(v) for v in p[10:17])
            box = [x, y, z, l, w, h, ry]
            if typ == cls:
                g = gt.setdefault(fr, ([], []))
                g[0].append(tid)
                g[1].append(box)
            elif typ in NEIGHBOUR[cls]:
                nb.setdefault(fr, []).append(box)
    gt2 = {k: (np.array(v[0], dtype=np.int64), np.array(v[1], dtype=np.float64).reshape(-1, 7)) for k, v in gt.items()}
    nb2 = {k: np.array(v, dtype=np.float64).reshape(-1, 7) for k, v in nb.items()}
    return gt2, nb2


# --------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------

def corners(b) -> np.ndarray:
    """8 corners [8, 3] of a box (x, y, z, l, w, h, ry, ...), MODEL.md section 7."""
    x, y, z, l, w, h, ry = (float(v) for v in b[:7])
    c, s = math.cos(ry), math.sin(ry)
    out = []
    for ox in (l / 2, -l / 2):
        for oy in (0.0, -h):
            for oz in (w / 2, -w / 2):
                out.append((x + c * ox + s * oz, y + oy, z - s * ox + c * oz))
    return np.array(out)


def box2d(b, p2: np.ndarray) -> np.ndarray:
    """[xc, yc, w, h] of the projected 8 corners, depth clamped at >= 0.1 m."""
    cs = corners(b)
    hom = np.concatenate([cs, np.ones((8, 1))], 1) @ p2.T
    d = np.maximum(hom[:, 2], 0.1)
    u, v = hom[:, 0] / d, hom[:, 1] / d
    x1, x2, y1, y2 = u.min(), u.max(), v.min(), v.max()
    return np.array([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1])


def footprint(b) -> List[Tuple[float, float]]:
    x, _, z, l, w, _, ry = (float(v) for v in b[:7])
    c, s = math.cos(ry), math.sin(ry)
    return [(x + c * ox + s * oz, z - s * ox + c * oz)
            for ox, oz in ((l / 2, w / 2), (l / 2, -w / 2), (-l / 2, -w / 2), (-l / 2, w / 2))]


def _area(poly) -> float:
    a = 0.0
    for i in range(len(poly)):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % len(poly)]
        a += x1 * y2 - x2 * y1
    return a / 2


def _clip(subject, clipper):
    """Sutherland-Hodgman: convex subject polygon clipped by a convex CCW clipper."""
    out = subject
    n = len(clipper)
    for i in range(n):
        ax, ay = clipper[i]
        bx, by = clipper[(i + 1) % n]
        inp, out = out, []
        if not inp:
            break

        def side(p):
            return (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax)

        for k in range(len(inp)):
            p, q = inp[k], inp[(k + 1) % len(inp)]
            sp, sq = side(p), side(q)
            if sp >= 0:
                out.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


def _ccw(poly):
    return poly if _area(poly) >= 0 else poly[::-1]


def iou3d(a, b) -> float:
    """Exact 3D IoU of two yaw-rotated boxes (bottom centre, y down, span [y - h, y])."""
    top = max(a[1] - a[5], b[1] - b[5])
    bottom = min(a[1], b[1])
    if bottom <= top:
        return 0.0
    if (a[0] - b[0]) ** 2 + (a[2] - b[2]) ** 2 > ((a[3] + a[4]) / 2 + (b[3] + b[4]) / 2) ** 2:
        return 0.0
    pa, pb = _ccw(footprint(a)), _ccw(footprint(b))
    inter_poly = _clip(pa, pb)
    inter_bev = abs(_area(inter_poly)) if len(inter_poly) >= 3 else 0.0
    inter = inter_bev * (bottom - top)
    union = a[3] * a[4] * a[5] + b[3] * b[4] * b[5] - inter
    return inter / union if union > 0 else 0.0


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros((len(a), len(b)))
    for i in range(len(a)):
        for j in range(len(b)):
            out[i, j] = iou3d(a[i], b[j])
    return out


def hungarian_iou(iou: np.ndarray, thr: float) -> List[Tuple[int, int]]:
    if iou.size == 0:
        return []
    r, c = linear_sum_assignment(iou, maximize=True)
    return [(int(i), int(j)) for i, j in zip(r, c) if iou[i, j] >= thr]


# --------------------------------------------------------------------------
# per-frame samples
# --------------------------------------------------------------------------

@dataclass
class Frame:
    seq: str
    frame: int
    det3: np.ndarray                  # [N, 8]
    det2: np.ndarray                  # [N, 4]
    label: np.ndarray                 # [N] 1 TP, 0 FP, -1 ignored
    gid: np.ndarray                   # [N] GT track id of a TP, else -1
    n_gt: int                         # GT objects of the class in this frame
    trk3: np.ndarray = None           # [M, H, 8]
    trk2: np.ndarray = None           # [M, H, 4]
    trk_len: np.ndarray = None        # [M]
    trk_gid: np.ndarray = None        # [M] GT id (-1 for a tracklet born from an FP: matches nothing)


def label_sequence(cls: str, seq: str):
    """Per frame: detections, projected 2D boxes, labels and GT ids."""
    n_frames = seq_lengths()[seq]
    p2 = read_p2(seq)
    dets = read_dets(cls, seq)
    gt, nb = read_labels(cls, seq)
    thr = IOU_MIN[cls]
    out = []
    for fr in range(n_frames):
        d3 = dets.get(fr, np.zeros((0, 8)))
        d2 = np.array([box2d(b, p2) for b in d3]).reshape(-1, 4)
        ids, g = gt.get(fr, (np.zeros(0, np.int64), np.zeros((0, 7))))
        label = np.zeros(len(d3), np.int64)
        gid = -np.ones(len(d3), np.int64)
        for i, j in hungarian_iou(iou_matrix(d3, g), thr):
            label[i] = 1
            gid[i] = ids[j]
        nbb = nb.get(fr)
        if nbb is not None and len(d3):
            ov = iou_matrix(d3, nbb).max(1)
            label[(label == 0) & (ov >= thr)] = -1
        out.append(Frame(seq, fr, d3, d2, label, gid, int(len(ids))))
    return out


def build_frames(cls: str, seq: str, history: int = 5, max_age: int = 2, fp_tracklets: bool = False):
    """Adds the training tracklets to every frame.

    Tracklets at frame f: for every GT id, the TP detections matched to it in
    the previous frames (the last ``history``, oldest first), when its last
    matched detection is at most ``max_age`` frames old (the tracker deletes a
    tracklet after ``max_age`` misses). With ``fp_tracklets`` each FP detection
    of frame f-1 also becomes a length-1 tracklet that matches nothing (the
    tracker starts one for every unmatched kept detection)."""
    frames = label_sequence(cls, seq)
    hist: Dict[int, List[Tuple[int, np.ndarray, np.ndarray]]] = {}
    for k, fr in enumerate(frames):
        rows3, rows2, lens, gids = [], [], [], []
        for g in sorted(hist):
            h = hist[g]
            if fr.frame - h[-1][0] > max_age:
                continue
            h = h[-history:]
            r3 = np.zeros((history, 8))
            r2 = np.zeros((history, 4))
            for t, (_, b3, b2) in enumerate(h):
                r3[t], r2[t] = b3, b2
            rows3.append(r3)
            rows2.append(r2)
            lens.append(len(h))
            gids.append(g)
        if fp_tracklets and k > 0:
            prev = frames[k - 1]
            for i in np.nonzero(prev.label == 0)[0]:
                r3 = np.zeros((history, 8))
                r2 = np.zeros((history, 4))
                r3[0], r2[0] = prev.det3[i], prev.det2[i]
                rows3.append(r3)
                rows2.append(r2)
                lens.append(1)
                gids.append(-1)
        fr.trk3 = np.array(rows3).reshape(-1, history, 8)
        fr.trk2 = np.array(rows2).reshape(-1, history, 4)
        fr.trk_len = np.array(lens, np.int64)
        fr.trk_gid = np.array(gids, np.int64)
        for i in np.nonzero(fr.label == 1)[0]:
            hist.setdefault(int(fr.gid[i]), []).append((fr.frame, fr.det3[i], fr.det2[i]))
            hist[int(fr.gid[i])] = hist[int(fr.gid[i])][-history:]
    return frames


def inner_val_count(seq: str) -> int:
    """Frames 0..count-1 of a training sequence form its inner validation part."""
    return int(round(VAL_FRAC * seq_lengths()[seq]))


def inner_split(frames: List[Frame], history: int):
    """(train, val) frames of training sequences: val = the head of each
    sequence (inner_val_count), train = the rest minus the first ``history``
    frames after the head (their tracklets hold validation boxes)."""
    train, val = [], []
    for fr in frames:
        k = inner_val_count(fr.seq)
        if fr.frame < k:
            val.append(fr)
        elif fr.frame >= k + history:
            train.append(fr)
    return train, val


def write_seqmap(path: str, counts: Dict[str, int]):
    """A seqmap (`NNNN empty 000000 <frames>`) stepping frames 0..count-1 of each sequence."""
    with open(path, "w") as f:
        for seq in sorted(counts):
            f.write(f"{seq} empty 000000 {counts[seq]:06d}\n")


def inner_val_seqmap(path: str, seqs):
    write_seqmap(path, {s: inner_val_count(s) for s in seqs})


_CACHE: Dict[Tuple, List[Frame]] = {}


def load(cls: str, seqs, history: int = 5, max_age: int = 2, fp_tracklets: bool = False) -> List[Frame]:
    out = []
    for s in seqs:
        key = (cls, s, history, max_age, fp_tracklets)
        if key not in _CACHE:
            _CACHE[key] = build_frames(cls, s, history, max_age, fp_tracklets)
        out.extend(_CACHE[key])
    return out


if __name__ == "__main__":
    import sys
    # self-check of the IoU against the Shapely fixtures of tools/geometry
    path = os.path.join(REPO, "tests", "data", "iou_shapely.txt")
    worst = 0.0
    with open(path) as f:
        for line in f:
            if line.startswith("#"):
                continue
            v = [float(t) for t in line.split()]
            worst = max(worst, abs(iou3d(v[0:7], v[7:14]) - v[14]))
    print(f"iou3d vs shapely: max abs diff {worst:.3g}")
    cls = sys.argv[1] if len(sys.argv) > 1 else "Car"
    for s in TRAIN_SEQS:
        fr = label_sequence(cls, s)
        lab = np.concatenate([f.label for f in fr])
        print(s, len(fr), "dets", len(lab), "TP", int((lab == 1).sum()), "FP", int((lab == 0).sum()),
              "ign", int((lab == -1).sum()), "GT", sum(f.n_gt for f in fr))
