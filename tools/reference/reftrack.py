"""Reference of the tracking management (MODEL.md section 6) on top of the
PyTorch model, and the writer of the multi-frame golden fixture.

    python tools/reference/reftrack.py            # writes ./fixtures/tracking (repo root)

The fixture is one synthetic sequence (`sequence.safetensors`: calibration,
detections, LiDAR scans; images come from a formula, `image()` below, which
the Rust test reimplements) and, per model, `weights.safetensors` and
`expected.safetensors` (ids, reported detections and 2D boxes, keep masks,
tau / lambda, affinities, matches, for every frame).

The reference tracker never caches: every frame it recomputes each
tracklet's appearance from the crops of its latest detection, so the Rust
engine's cached features are checked against recomputation.

Each draw is accepted only when, in every frame, no score is within 2e-3
of tau (frame selection), no lambda within 2e-3 of lambda_threshold, no
edge affinity within 2e-3 of affinity_threshold, no BEV distance within
2e-3 of edge_gate_m, and the accepted match set is unique by a margin
(every assignment with another accepted set is worse by >= 0.02); and when
the sequence covers births, deaths, gaps longer than max_age, false
positives, dropped detections and every history length 1..H.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import crops as C  # noqa: E402
import generate as G  # noqa: E402
import model as M  # noqa: E402
import stwrite  # noqa: E402

torch.set_num_threads(1)
torch.use_deterministic_algorithms(True)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SAFE = 2e-3
ASSIGN_MARGIN = 2e-2
FRAMES = 36
IMG_W, IMG_H = 1242, 375
# Made-up calibration (P2 as generate.py's; R0_rect a small rotation;
# Tr_velo_to_cam the usual axis swap with a small tilt and offset).
P2 = G.P2
R0 = np.array([[0.99995, 0.0098, -0.0012], [-0.0098, 0.99994, 0.0045], [0.0012, -0.0045, 0.99999]])
TR = np.array([[0.0075, -0.99997, -0.0006, -0.004], [0.0148, 0.0007, -0.99989, -0.076],
               [0.99986, 0.0075, 0.0148, -0.27]])


def image(f):
    """Synthetic RGB8 frame f, [H, W, 3]: an integer formula (reimplemented
    by the Rust test)."""
    y, x = np.mgrid[0:IMG_H, 0:IMG_W].astype(np.int64)
    out = np.empty((IMG_H, IMG_W, 3), dtype=np.uint8)
    for c in range(3):
        v = (x * 7 + y * 3 + c * 60 + f * 5 + ((x // 8) ^ (y // 8)) * 13 + (x * y) % 11) % 256
        out[:, :, c] = v.astype(np.uint8)
    return out


# --------------------------------------------------------------------------
# the sequence
# --------------------------------------------------------------------------

def scene(rng):
    """Ground-truth cars: (first frame, last frame, missing frames, start, velocity)."""
    cars = []

    def car(first, last, missing, x, z, vx, vz, th):
        cars.append(dict(first=first, last=last, missing=set(missing), x=x, z=z, vx=vx, vz=vz, th=th,
                         y=rng.uniform(1.5, 1.8), l=rng.uniform(3.5, 4.5), w=rng.uniform(1.55, 1.8),
                         h=rng.uniform(1.4, 1.65)))
    car(0, FRAMES - 1, [25], -6.0, 12.0, 0.05, 0.30, 1.5)          # whole sequence (history saturates)
    car(0, 30, [13, 14, 15, 16, 25], 5.0, 25.0, -0.05, -0.25, -1.6)  # gap of 4 > max_age: a new id
    car(5, 9, [], 9.0, 16.0, 0.0, 0.2, 0.2)                        # short life: dies
    car(10, FRAMES - 1, [14, 25], -1.5, 34.0, 0.1, 0.0, 3.0)       # gap of 1 < max_age: keeps its id
    car(20, 20, [], 11.0, 40.0, 0.0, 0.0, 0.0)                     # a single frame
    car(3, 22, [8, 9, 10, 25], -12.0, 30.0, 0.15, -0.1, 0.8)       # gap of 3 > max_age
    return cars


def detections(rng, cars):
    """Per frame: list of (box7 float64, score, bbox2d or None, is_true)."""
    frames = []
    for f in range(FRAMES):
        dets = []
        if f == 25:
            frames.append(dets)      # a frame without detections
            continue
        for c in cars:
            if not (c["first"] <= f <= c["last"]) or f in c["missing"]:
                continue
            t = f - c["first"]
            b = np.array([c["x"] + c["vx"] * t + rng.normal(0, 0.05), c["y"],
                          c["z"] + c["vz"] * t + rng.normal(0, 0.05), c["l"], c["w"], c["h"],
                          ((c["th"] + rng.normal(0, 0.03) + math.pi) % (2 * math.pi)) - math.pi])
            dets.append((b, rng.uniform(1.0, 15.0), True))
        for _ in range(int(rng.integers(0, 4))):   # false positives: clutter, mostly low scores
            b = np.array([rng.uniform(-14, 14), rng.uniform(1.4, 1.9), rng.uniform(6, 45),
                          rng.uniform(3.3, 4.6), rng.uniform(1.5, 1.85), rng.uniform(1.35, 1.7),
                          rng.uniform(-math.pi, math.pi)])
            dets.append((b, rng.uniform(-1.0, 4.0) if rng.uniform() < 0.8 else rng.uniform(4.0, 10.0), False))
        order = rng.permutation(len(dets))
        out = []
        for k in order:
            b, s, true = dets[k]
            # boxes and scores exactly representable in float32
            b = b.astype(np.float32).astype(np.float64)
            s = float(np.float32(s))
            bbox = None
            if rng.uniform() < 0.5:
                bbox = C.box2d_xyxy(b, P2) + rng.normal(0, 2.0, 4)
            out.append((b, s, bbox, true))
        frames.append(out)
    return frames


def scan(rng, m, dets):
    """LiDAR scan of one frame: points inside each detection box and scattered,
    float32 in the LiDAR frame."""
    pts = []
    for b, _, _, _ in dets:
        x, y, z, l, w, h, th = b
        n = int(rng.integers(0, 14))
        q = np.stack([rng.uniform(-0.55 * l, 0.55 * l, n), rng.uniform(-1.1 * h, 0.1 * h, n),
                      rng.uniform(-0.55 * w, 0.55 * w, n)], 1)
        s, c = math.sin(th), math.cos(th)
        pts.append(np.stack([c * q[:, 0] + s * q[:, 2] + x, q[:, 1] + y, -s * q[:, 0] + c * q[:, 2] + z], 1))
    pts.append(np.stack([rng.uniform(-20, 20, 40), rng.uniform(-1, 2.5, 40), rng.uniform(-5, 60, 40)], 1))
    rect = np.concatenate(pts, 0)
    rect = rect[rng.permutation(len(rect))]
    velo = np.linalg.solve(m[:, :3], (rect - m[:, 3]).T).T
    return np.concatenate([velo, rng.uniform(0, 1, (len(rect), 1))], 1).astype(np.float32)


def make_sequence(seed):
    rng = np.random.default_rng(seed)
    cars = scene(rng)
    frames = detections(rng, cars)
    m = C.velo_to_rect(R0, TR)
    scans = [scan(rng, m, d) for d in frames]
    return frames, scans


# --------------------------------------------------------------------------
# the reference tracker
# --------------------------------------------------------------------------

def assignment_margin(a, edges, thr):
    """Total-affinity gap between the optimum and the best assignment whose
    accepted pair set differs (inf if none): every such assignment either
    lacks an accepted pair of the optimum or has another accepted pair, so
    forbid / force each in turn."""
    m, n = a.shape
    if m == 0 or n == 0:
        return math.inf
    r, c = linear_sum_assignment(a, maximize=True)
    best = a[r, c].sum()
    acc = {(i, j) for i, j in zip(r, c) if edges[i, j] and a[i, j] >= thr}
    gap = math.inf
    for i, j in acc:                                   # lacking (i, j)
        b = a.copy()
        b[i, j] = -1e6
        r2, c2 = linear_sum_assignment(b, maximize=True)
        gap = min(gap, best - b[r2, c2].sum())
    for i in range(m):                                 # with another accepted (i, j)
        for j in range(n):
            if (i, j) in acc or not edges[i, j] or a[i, j] < thr:
                continue
            rest = np.delete(np.delete(a, i, 0), j, 1)
            tot = a[i, j]
            if rest.size:
                r2, c2 = linear_sum_assignment(rest, maximize=True)
                tot += rest[r2, c2].sum()
            gap = min(gap, best - tot)
    return gap


class RefTracker:
    def __init__(self, model: M.AutoSelectMOT):
        self.model = model
        self.cfg = model.tracker
        self.trk = []
        self.next_id = 1
        self.f = 0

    def step(self, dets, img, scan_velo):
        model, cfg = self.model, self.cfg
        hh, p, s = cfg.history, cfg.num_points, cfg.crop_size
        n, m = len(dets), len(self.trk)
        det_b3 = np.array([list(b) + [sc] for b, sc, _, _ in dets], dtype=np.float32).reshape(n, 8)
        xyxy = [C.box2d_xyxy(b, P2) for b, _, _, _ in dets]
        det_b2 = np.array([C.box2d(b, P2) for b, _, _, _ in dets], dtype=np.float32).reshape(n, 4)
        rect = C.scan_to_rect(scan_velo, C.velo_to_rect(R0, TR))
        det_pts = np.array([C.point_crop(rect, b, p)[0] for b, _, _, _ in dets], dtype=np.float32).reshape(n, p, 4)
        det_crop = np.array([C.image_crop(img, x, s) for x in xyxy], dtype=np.float32).reshape(n, 3, s, s)
        trk_b3 = np.zeros((m, hh, 8), dtype=np.float32)
        trk_b2 = np.zeros((m, hh, 4), dtype=np.float32)
        for i, t in enumerate(self.trk):
            trk_b3[i, :len(t["b3"])] = t["b3"]
            trk_b2[i, :len(t["b2"])] = t["b2"]
        inp = {"trk.box3d": torch.from_numpy(trk_b3),
               "trk.len": torch.tensor([len(t["b3"]) for t in self.trk], dtype=torch.int64),
               "trk.box2d": torch.from_numpy(trk_b2),
               "trk.points": torch.from_numpy(np.array([t["points"] for t in self.trk], dtype=np.float32).reshape(m, p, 4)),
               "trk.crop": torch.from_numpy(np.array([t["crop"] for t in self.trk], dtype=np.float32).reshape(m, 3, s, s)),
               "det.box3d": torch.from_numpy(det_b3), "det.box2d": torch.from_numpy(det_b2),
               "det.points": torch.from_numpy(det_pts), "det.crop": torch.from_numpy(det_crop)}
        out = model(inp)
        edges = model.debug["edges"].numpy()
        aff = out["out.affinity"].numpy()
        keep = out["out.keep"].numpy().astype(bool)
        # margins
        marg = {"assign": assignment_margin(aff.astype(np.float64), edges, np.float32(cfg.affinity_threshold))}
        sc = det_b3[:, 7].astype(np.float64)
        if "out.tau" in out and n:
            marg["tau"] = float(np.abs(sc - out["out.tau"].double().item()).min())
        if "out.lambda" in out and n:
            marg["lambda"] = float(np.abs(out["out.lambda"].double().numpy() - cfg.lambda_threshold).min())
        if cfg.score_threshold is not None and model.cfg.selection == "none" and n:
            marg["score"] = float(np.abs(sc - cfg.score_threshold).min())
        if edges.any():
            marg["affinity"] = float(np.abs(aff[edges].astype(np.float64) - cfg.affinity_threshold).min())
        _, dist = model.gate(inp["trk.box3d"], inp["trk.len"], inp["det.box3d"])
        in_graph = np.ones(n, bool) if cfg.selection_gates == "births" else keep
        if cfg.edge_gate_m is not None and dist.numel():
            kept_cols = dist.numpy()[:, in_graph]
            if kept_cols.size:
                marg["gate"] = float(np.abs(kept_cols.astype(np.float64) - cfg.edge_gate_m).min())
        rec = {"frame": self.f, "trk_ids": [t["id"] for t in self.trk], "keep": keep, "affinity": aff,
               "tau": out.get("out.tau"), "lambda": out.get("out.lambda"), "margins": marg,
               "lens": [len(t["b3"]) for t in self.trk], "reports": [], "matches": [], "born": [], "died": []}
        # management (section 6)
        reportable = lambda hits: hits >= cfg.min_hits or self.f < cfg.min_hits  # noqa: E731
        matched_t, matched_d = set(), set()

        def observe(t, j):
            t["b3"] = (t["b3"] + [det_b3[j]])[-hh:]
            t["b2"] = (t["b2"] + [det_b2[j]])[-hh:]
            t["points"], t["crop"] = det_pts[j], det_crop[j]

        lam = out.get("out.lambda")

        def report(tid, j):
            b, score, bbox, _ = dets[j]
            if cfg.report_score == "lambda":
                score = float(lam[j])
            rec["reports"].append((tid, j, bbox if bbox is not None else xyxy[j], score))
        for i, j in out["out.match"].tolist():
            t = self.trk[i]
            observe(t, j)
            t["hits"] += 1
            t["misses"] = 0
            matched_t.add(i)
            matched_d.add(j)
            rec["matches"].append((t["id"], j))
            if reportable(t["hits"]):
                report(t["id"], j)
        for i, t in enumerate(self.trk):
            if i not in matched_t:
                t["misses"] += 1
        for j in range(n):
            if keep[j] and j not in matched_d:
                t = {"id": self.next_id, "b3": [], "b2": [], "hits": 1, "misses": 0}
                self.next_id += 1
                observe(t, j)
                self.trk.append(t)
                rec["born"].append((t["id"], j))
                if reportable(1):
                    report(t["id"], j)
        rec["died"] = [t["id"] for t in self.trk if t["misses"] >= cfg.max_age]
        self.trk = [t for t in self.trk if t["misses"] < cfg.max_age]
        self.f += 1
        return rec


_IMAGES = {}


def run(model, frames, scans, stop_early=False):
    """The reference tracker over the sequence; with stop_early, stops at
    the first frame that breaks a margin."""
    tr = RefTracker(model)
    recs = []
    for f, (d, s) in enumerate(zip(frames, scans)):
        if f not in _IMAGES:
            _IMAGES[f] = image(f)
        recs.append(tr.step(d, _IMAGES[f], s))
        if stop_early and margins_ok(recs[-1:]) is not None:
            break
    return recs


# --------------------------------------------------------------------------
# models and tuning
# --------------------------------------------------------------------------

def model_specs():
    return {
        **model_specs_v1(),
        # (v2) geometric edge features on every layer; births gating, lambda as the reported score
        "v2_motion_frame_births": (
            M.ModelCfg(motion3d=M.MotionCfg(8, 8), motion2d=M.MotionCfg(6, 6), selection="frame",
                       select_hidden=(12, 6), gnn_widths=(12, 8), edge_hidden=(8, 6), edge_geo=(True, True)),
            M.TrackerCfg(history=5, edge_gate_m=2.5, affinity_threshold=0.5, min_hits=3, max_age=2,
                         crop_size=16, num_points=16, selection_gates="births"), 33),
        "v2_motion_instance_lambda": (
            M.ModelCfg(motion3d=M.MotionCfg(10, 8), selection="instance", select_hidden=(12, 6),
                       gnn_widths=(12, 8), edge_hidden=(8, 6), edge_geo=(True, True)),
            M.TrackerCfg(history=4, lambda_threshold=0.3, edge_gate_m=2.5, affinity_threshold=0.5,
                         min_hits=3, max_age=2, crop_size=16, num_points=16, report_score="lambda"), 44),
    }


def model_specs_v1():
    return {
        "all_branches_frame": (
            M.ModelCfg(motion3d=M.MotionCfg(8, 8), appearance3d=M.PointNetCfg((8, 8, 16, 16), 8, 6),
                       motion2d=M.MotionCfg(6, 6),
                       appearance2d=M.ResNetCfg(stem=4, widths=(4, 6, 8, 8), blocks=(1, 1, 1, 1), out=6),
                       selection="frame", select_hidden=(16, 8), gnn_widths=(16, 8), edge_hidden=(8, 8)),
            M.TrackerCfg(history=5, edge_gate_m=2.5, affinity_threshold=0.5, min_hits=3, max_age=2,
                         crop_size=16, num_points=16), 11),
        "motion_instance": (
            M.ModelCfg(motion3d=M.MotionCfg(10, 8), motion2d=M.MotionCfg(6, 6), selection="instance",
                       select_hidden=(12, 6), gnn_widths=(12, 8), edge_hidden=(8, 6)),
            M.TrackerCfg(history=4, lambda_threshold=0.3, edge_gate_m=2.5, affinity_threshold=0.5,
                         min_hits=3, max_age=2, crop_size=16, num_points=16), 22),
    }


def coverage(cfg, recs, frames):
    """Why a run does not cover what the fixture must (empty list: it does)."""
    miss = []
    lens = {l for r in recs for l in r["lens"]}
    if lens != set(range(1, cfg.history + 1)):
        miss.append(f"history lengths {sorted(lens)}")
    if not any(r["died"] for r in recs):
        miss.append("no death")
    keep = np.concatenate([r["keep"] for r in recs])
    if keep.all() or keep.mean() < 0.4:
        miss.append(f"kept fraction {keep.mean():.2f}")
    fp_born = sum(1 for r, d in zip(recs, frames) for _, j in r["born"] if not d[j][3])
    if fp_born == 0:
        miss.append("no false positive born")
    if sum(len(r["matches"]) for r in recs) < 40:
        miss.append("too few matches")
    ids = {tid for r in recs for tid, _, _, _ in r["reports"]}
    if len(ids) < 8:
        miss.append("too few ids")
    unreported = sum(1 for r in recs[3:] for _, j in r["born"]) > 0
    if not unreported:
        miss.append("no unreported birth after min_hits")
    if cfg.selection_gates == "births" and not any(not r["keep"][j] for r in recs for _, j in r["matches"]):
        miss.append("births gating: no dropped detection continues a tracklet")
    return miss


def margins_ok(recs):
    for r in recs:
        for k, v in r["margins"].items():
            lim = ASSIGN_MARGIN if k == "assign" else SAFE
            if v <= lim:
                return f"frame {r['frame']}: {k} margin {v:.2e}"
    return None


def build(name, attempt, frames, scans):
    cfg, tr, seed0 = model_specs()[name]
    seed = seed0 * 1000 + attempt
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = M.AutoSelectMOT(cfg, M.TrackerCfg(**vars(tr)))
    G.init_weights(model, g)
    G.calibrate_bn(model, G.calib_batch(rng, model), g)
    model.eval()
    sel_lin = G.last_linear(model.select.frame if cfg.selection == "frame" else model.select.instance)
    edge_lin = G.last_linear(model.gnn.edges[-1])
    with torch.no_grad():
        edge_lin.weight.mul_(0.5)
        sel_lin.weight.mul_(0.3)
    # Coarse grid over the two biases; the first run that covers everything with all margins wins.
    sel_grid = np.arange(1.0, 4.01, 0.25) if cfg.selection == "frame" else np.arange(-1.0, 1.51, 0.25)
    edge_grid = np.arange(0.5, 3.01, 0.25)
    order = [(sb, eb) for sb in sel_grid for eb in edge_grid]
    rng.shuffle(order)
    last = None
    for sb, eb in order[:40]:
        with torch.no_grad():
            sel_lin.bias.fill_(float(sb))
            edge_lin.bias.fill_(float(eb))
        recs = run(model, frames, scans, stop_early=True)
        bad = margins_ok(recs)
        miss = coverage(model.tracker, recs, frames)
        if bad is None and not miss:
            return model, recs
        last = bad or ", ".join(miss)
    raise AssertionError(f"{name} attempt {attempt}: {last}")


# --------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------

def f64(x):
    return torch.from_numpy(np.asarray(x, dtype=np.float64))


def i64(x):
    return torch.tensor(x, dtype=torch.int64)


def write_sequence(path, frames, scans):
    boxes = [d for fr in frames for d in fr]
    t = {"calib.p2": f64(P2), "calib.r0_rect": f64(R0), "calib.tr_velo_to_cam": f64(TR),
         "det.box": f64(np.array([b for b, _, _, _ in boxes]).reshape(-1, 7)),
         "det.score": f64([s for _, s, _, _ in boxes]),
         "det.bbox2d": f64(np.array([bb if bb is not None else [np.nan] * 4 for _, _, bb, _ in boxes]).reshape(-1, 4)),
         "det.has_bbox2d": i64([int(bb is not None) for _, _, bb, _ in boxes]),
         "det.true": i64([int(tr) for _, _, _, tr in boxes]),
         "det.offsets": i64(np.cumsum([0] + [len(f) for f in frames]).tolist()),
         "scan.points": torch.from_numpy(np.concatenate(scans, 0)),
         "scan.offsets": i64(np.cumsum([0] + [len(s) for s in scans]).tolist())}
    md = {"frames": str(FRAMES), "image": f"{IMG_W}x{IMG_H} formula v1 (tools/reference/reftrack.py image())",
          "class": "Car"}
    stwrite.save(t, path, md)
    stwrite.check_roundtrip(t, path, md)


def write_expected(path, recs, v2):
    rep = [r["reports"] for r in recs]
    flat = [x for r in rep for x in r]
    t = {"out.offsets": i64(np.cumsum([0] + [len(r) for r in rep]).tolist()),
         "out.id": i64([tid for tid, _, _, _ in flat]), "out.det": i64([j for _, j, _, _ in flat]),
         "out.bbox2d": f64(np.array([b for _, _, b, _ in flat]).reshape(-1, 4)),
         "out.keep": i64(np.concatenate([r["keep"] for r in recs]).astype(np.int64).tolist()),
         "out.match": i64([[f, tid, j] for f, r in enumerate(recs) for tid, j in r["matches"]]),
         "out.trk_ids": i64([tid for r in recs for tid in r["trk_ids"]]),
         "out.trk_offsets": i64(np.cumsum([0] + [len(r["trk_ids"]) for r in recs]).tolist()),
         "out.affinity": torch.from_numpy(np.concatenate([r["affinity"].reshape(-1) for r in recs]).astype(np.float32)),
         "out.aff_offsets": i64(np.cumsum([0] + [r["affinity"].size for r in recs]).tolist())}
    if recs[0]["tau"] is not None:
        t["out.tau"] = torch.cat([r["tau"] for r in recs]).contiguous()
    else:
        t["out.lambda"] = torch.cat([r["lambda"] for r in recs]).contiguous()
    if v2:   # the reported score (detector score or lambda_j), float32
        t["out.score"] = torch.tensor([sc for _, _, _, sc in flat], dtype=torch.float32)
    stwrite.save(t, path, None)
    stwrite.check_roundtrip(t, path, None)


def stats(name, model, md, recs, frames):
    keep = np.concatenate([r["keep"] for r in recs])
    return {"model": name, "metadata": md, "frames": len(recs),
            "detections": int(sum(len(f) for f in frames)),
            "false_positives": int(sum(1 for f in frames for d in f if not d[3])),
            "kept": int(keep.sum()), "matches": int(sum(len(r["matches"]) for r in recs)),
            "ids": int(max([tid for r in recs for tid, _ in r["born"]] or [0])),
            "reported": int(sum(len(r["reports"]) for r in recs)),
            "deaths": int(sum(len(r["died"]) for r in recs)),
            "history_lengths": sorted({l for r in recs for l in r["lens"]}),
            **({"matches_not_kept": int(sum(1 for r in recs for _, j in r["matches"] if not r["keep"][j]))}
               if model.tracker.selection_gates == "births" else {}),
            "min_margins": {k: round(min(r["margins"].get(k, math.inf) for r in recs), 5)
                            for k in ("tau", "lambda", "affinity", "gate", "assign")
                            if any(k in r["margins"] for r in recs)}}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(ROOT, "fixtures", "tracking"))
    ap.add_argument("--only", default=None,
                    help="comma-separated model names: rebuild only these, keep the other models' files "
                         "and manifest entries")
    args = ap.parse_args()
    out_dir = args.out
    only = args.only.split(",") if args.only else None
    frames, scans = make_sequence(777)
    kept_entries = {}
    if only:
        with open(os.path.join(out_dir, "MANIFEST.json")) as f:
            kept_entries = {e["model"]: e for e in json.load(f)}
    else:
        if os.path.isdir(out_dir):
            shutil.rmtree(out_dir)
        os.makedirs(out_dir)
    write_sequence(os.path.join(out_dir, "sequence.safetensors"), frames, scans)
    manifest = []
    for name in model_specs():
        if only and name not in only:
            if name in kept_entries:
                manifest.append(kept_entries[name])
            continue
        for attempt in range(60):
            try:
                model, recs = build(name, attempt, frames, scans)
                break
            except AssertionError as e:
                print(f"  {e}", flush=True)
        else:
            raise SystemExit(f"{name}: no valid draw")
        spec = argparse.Namespace(cfg=model.cfg)
        md = G.metadata(model, spec)
        mdir = os.path.join(out_dir, name)
        if os.path.isdir(mdir):
            shutil.rmtree(mdir)
        os.makedirs(mdir)
        sd = {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}
        stwrite.save(sd, os.path.join(mdir, "weights.safetensors"), md)
        stwrite.check_roundtrip(sd, os.path.join(mdir, "weights.safetensors"), md)
        # The written file alone reproduces the run.
        again = run(M.load_contract_file(os.path.join(mdir, "weights.safetensors")), frames, scans)
        assert [r["reports"] for r in again].__repr__() == [r["reports"] for r in recs].__repr__(), name
        write_expected(os.path.join(mdir, "expected.safetensors"), recs, model.uses_v2())
        st = stats(name, model, md, recs, frames)
        print(json.dumps(st), flush=True)
        manifest.append(st)
    with open(os.path.join(out_dir, "MANIFEST.json"), "w") as f:
        json.dump(manifest, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
