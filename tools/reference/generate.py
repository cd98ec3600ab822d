"""Regenerate every golden fixture (weights + cases + manifest) byte-identically.

    python tools/reference/generate.py            # writes ./fixtures (repo root)
    python tools/reference/generate.py --out DIR

Fixed seeds, single-threaded torch, deterministic algorithms, and a
deterministic safetensors writer (stwrite.py). Each output is cross-checked
against an independent float64 NumPy implementation (npref.py), against a
second torch forward with different padding junk (padding rows must never be
read), and the matching against brute force (unique optimum by a margin).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np
import torch
from torch import nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import model as M  # noqa: E402
import npref  # noqa: E402
import stwrite  # noqa: E402

torch.set_num_threads(1)
torch.use_deterministic_algorithms(True)

MARGIN = 1e-3          # contract: nothing within 1e-3 of a threshold
SAFE = 2e-3            # what the generator actually demands
ASSIGN_MARGIN = 2e-2   # any assignment whose accepted set differs is worse by this much
P2 = np.array([[721.5377, 0.0, 609.5593, 44.85728],
               [0.0, 721.5377, 172.854, 0.2163791],
               [0.0, 0.0, 1.0, 0.002745884]])
IMG_W, IMG_H = 1242, 375


# --------------------------------------------------------------------------
# model specifications
# --------------------------------------------------------------------------

@dataclass
class CaseSpec:
    name: str
    m: int
    n: int
    kind: str = "main"        # main | dropped (all detections low score) | subset (outputs subset)
    pad: str = "junk"         # junk | nan
    covers: str = ""
    wrapped: bool = False     # (v2) add multiples of 2 pi to some thetas (|theta| up to 5 pi)


@dataclass
class ModelSpec:
    name: str
    seed: int
    cfg: M.ModelCfg
    tracker: M.TrackerCfg
    cases: List[CaseSpec]
    covers: str
    with_score_threshold: bool = True   # write score_threshold into the metadata
    ignored_score_threshold: bool = False  # frame/instance: a score_threshold that would change keep


def specs() -> List[ModelSpec]:
    R18, R34 = (2, 2, 2, 2), (3, 4, 6, 3)
    out = []
    out.append(ModelSpec(
        "motion3d_frame", 101,
        M.ModelCfg(motion3d=M.MotionCfg(12, 10), selection="frame", select_hidden=(16, 6),
                   gnn_widths=(16, 8), edge_hidden=(8, 6)),
        M.TrackerCfg(history=5, edge_gate_m=5.0, affinity_threshold=0.5, crop_size=32, num_points=32),
        [CaseSpec("main", 5, 7, covers="mixed lengths 1..5, junk padding"),
         CaseSpec("nanpad", 4, 6, pad="nan", covers="NaN padding rows"),
         CaseSpec("no_tracklets", 0, 5, covers="M=0"),
         CaseSpec("no_detections", 4, 0, covers="N=0"),
         CaseSpec("empty", 0, 0, covers="M=N=0 (tau from zeros)"),
         CaseSpec("all_dropped", 3, 4, kind="dropped", covers="N'=0: no detection kept")],
        "motion3d alone; frame selection (TRN); score_threshold present but must be ignored; "
        "GNN widths 12->16->8; gate 5 m",
        with_score_threshold=True, ignored_score_threshold=True))
    out.append(ModelSpec(
        "motion2d_instance", 202,
        M.ModelCfg(motion2d=M.MotionCfg(10, 6), selection="instance", select_hidden=(12, 6),
                   gnn_widths=(12, 12, 6), edge_hidden=(8, 8, 8)),
        M.TrackerCfg(history=4, lambda_threshold=0.3, edge_gate_m=6.0, affinity_threshold=0.45,
                     crop_size=32, num_points=32),
        [CaseSpec("main", 5, 7, covers="mixed lengths 1..4 (H=4), junk padding"),
         CaseSpec("no_tracklets", 0, 5, covers="M=0: g_j = f_j"),
         CaseSpec("no_detections", 3, 0, covers="N=0"),
         CaseSpec("empty", 0, 0, covers="M=N=0")],
        "motion2d alone; instance selection with D input; lambda_threshold 0.3; H=4; "
        "GNN widths 10->12->12->6; gate 6 m"))
    out.append(ModelSpec(
        "appearance3d_none", 303,
        M.ModelCfg(appearance3d=M.PointNetCfg((8, 8, 16, 16), 12, 10), selection="none",
                   gnn_widths=(10, 14), edge_hidden=(6, 6)),
        M.TrackerCfg(history=5, edge_gate_m=4.5, affinity_threshold=0.5, crop_size=32, num_points=32),
        [CaseSpec("main", 5, 7, covers="score_threshold filter, points with n<P and n=0"),
         CaseSpec("all_dropped", 3, 4, kind="dropped", covers="N'=0 by score_threshold"),
         CaseSpec("no_tracklets", 0, 4, covers="M=0")],
        "appearance3d (PointNet) alone; selection none with score_threshold; GNN widths 10->10->14; gate 4.5 m"))
    out.append(ModelSpec(
        "appearance2d_r18_instance2", 404,
        M.ModelCfg(appearance2d=M.ResNetCfg(stem=6, widths=(4, 8, 8, 16), blocks=R18, out=12),
                   selection="instance", instance_concat=True, select_hidden=(16, 8),
                   gnn_widths=(12, 8), edge_hidden=(8, 8)),
        M.TrackerCfg(history=5, lambda_threshold=0.5, edge_gate_m=None, affinity_threshold=0.5,
                     crop_size=32, num_points=32),
        [CaseSpec("main", 4, 6, covers="ResNet-18 layout, all-zero crop"),
         CaseSpec("no_tracklets", 0, 4, covers="M=0: second half of [f_j ; max f_i] is zeros"),
         CaseSpec("no_detections", 3, 0, covers="N=0")],
        "appearance2d alone; ResNet 2-2-2-2 widths 4/8/8/16, stem 6 (so layer1.0.downsample exists); "
        "instance selection with 2D input [f_j ; max_i f_i]; no edge gate (key absent)"))
    out.append(ModelSpec(
        "all_r34_frame", 505,
        M.ModelCfg(motion3d=M.MotionCfg(8, 10), appearance3d=M.PointNetCfg((8, 12, 16, 16), 12, 8),
                   motion2d=M.MotionCfg(6, 6),
                   appearance2d=M.ResNetCfg(stem=4, widths=(4, 8, 8, 16), blocks=R34, out=10),
                   selection="frame", select_hidden=(16, 8),
                   gnn_widths=(24, 16, 16), edge_hidden=(12, 8, 8)),
        M.TrackerCfg(history=5, edge_gate_m=6.5, affinity_threshold=0.5, crop_size=33, num_points=24),
        [CaseSpec("main", 5, 7, covers="all branches, junk padding"),
         CaseSpec("nanpad", 4, 6, pad="nan", covers="NaN padding rows"),
         CaseSpec("no_tracklets", 0, 4, covers="M=0"),
         CaseSpec("no_detections", 3, 0, covers="N=0"),
         CaseSpec("empty", 0, 0, covers="M=N=0"),
         CaseSpec("all_dropped", 3, 4, kind="dropped", covers="N'=0"),
         CaseSpec("outputs_subset", 5, 7, kind="subset", covers="only out.keep, out.affinity, out.match present")],
        "all four branches (D=32); ResNet 3-4-6-3 widths 4/8/8/16, odd crop S=33; P=24; frame selection; "
        "GNN widths 32->24->16->16; gate 6.5 m", with_score_threshold=False))
    out.append(ModelSpec(
        "all_none_open", 606,
        M.ModelCfg(motion3d=M.MotionCfg(6, 8), appearance3d=M.PointNetCfg((6, 8, 8, 12), 8, 6),
                   motion2d=M.MotionCfg(6, 5),
                   appearance2d=M.ResNetCfg(stem=4, widths=(4, 6, 8, 8), blocks=(1, 1, 2, 1), out=6),
                   selection="none", gnn_widths=(8, 12), edge_hidden=(10, 4)),
        M.TrackerCfg(history=3, edge_gate_m=None, affinity_threshold=0.55, crop_size=32, num_points=16),
        [CaseSpec("main", 4, 6, covers="all kept (no score_threshold), no gate, H=3"),
         CaseSpec("no_tracklets", 0, 3, covers="M=0"),
         CaseSpec("no_detections", 3, 0, covers="N=0")],
        "all four branches (D=24); ResNet 1-1-2-1; selection none WITHOUT score_threshold (keeps all); "
        "no edge gate; H=3; P=16; GNN widths 24->8->12", with_score_threshold=False))
    out.append(ModelSpec(
        "paper_frame", 707,
        M.ModelCfg(motion3d=M.MotionCfg(32, 16), appearance3d=M.PointNetCfg((16, 32, 64, 128), 64, 32),
                   motion2d=M.MotionCfg(32, 8),
                   appearance2d=M.ResNetCfg(stem=8, widths=(8, 16, 16, 32), blocks=R34, out=32),
                   selection="frame", select_hidden=(32, 8),
                   gnn_widths=(128, 128, 128, 128), edge_hidden=(64, 64, 64, 64)),
        M.TrackerCfg(history=5, edge_gate_m=5.0, affinity_threshold=0.5, crop_size=48, num_points=64),
        [CaseSpec("main", 6, 8, covers="paper widths, mixed lengths, junk padding"),
         CaseSpec("nanpad", 5, 6, pad="nan", covers="paper widths, NaN padding")],
        "paper widths: D=128 (4 x 32), LSTM 32, MLPs 8->16->32 / 4->8->32, PointNet 4-16-32-64-128 "
        "+ 128->64->32, ResNet-34 layout (narrow 8/16/16/32) + fc 32->32, S=48, P=64; frame D->32->8->1; "
        "GNN L=4 width 128, edge hidden 64; gate 5 m", with_score_threshold=False))
    out.append(ModelSpec(
        "paper_instance", 808,
        M.ModelCfg(motion3d=M.MotionCfg(32, 16), appearance3d=M.PointNetCfg((16, 32, 64, 128), 64, 32),
                   motion2d=M.MotionCfg(32, 8),
                   appearance2d=M.ResNetCfg(stem=8, widths=(8, 8, 16, 16), blocks=R18, out=32),
                   selection="instance", select_hidden=(32, 8),
                   gnn_widths=(128, 128, 128, 128), edge_hidden=(64, 64, 64, 64)),
        M.TrackerCfg(history=5, lambda_threshold=0.1, edge_gate_m=5.0, affinity_threshold=0.5,
                     crop_size=32, num_points=32),
        [CaseSpec("main", 6, 8, covers="paper widths, instance selection")],
        "paper widths with instance selection (D input), default lambda_threshold 0.1; ResNet-18 layout narrow; "
        "GNN L=4 width 128, edge hidden 64", with_score_threshold=False))
    out.extend(specs_v2())
    return out


def specs_v2() -> List[ModelSpec]:
    """Version-2 models: geometric edge features, births gating, wrapped thetas."""
    out = []
    out.append(ModelSpec(
        "v2_geo_motion3d_frame", 901,
        M.ModelCfg(motion3d=M.MotionCfg(12, 10), selection="frame", select_hidden=(16, 6),
                   gnn_widths=(16, 8), edge_hidden=(8, 6), edge_geo=(True, True)),
        M.TrackerCfg(history=5, edge_gate_m=5.0, affinity_threshold=0.5, crop_size=32, num_points=32),
        [CaseSpec("main", 5, 7, covers="g_ij on both layers, lengths 1..5 (T_i = 1: p = L), junk padding"),
         CaseSpec("wrapped", 5, 7, wrapped=True, covers="thetas outside [-pi, pi] (beyond 3 pi, negative)"),
         CaseSpec("nanpad", 4, 6, pad="nan", wrapped=True, covers="NaN padding rows (row T_i - 2 never read "
                  "when T_i = 1), wrapped thetas"),
         CaseSpec("no_tracklets", 0, 5, covers="M=0: out.geo [0, N, 10]"),
         CaseSpec("no_detections", 4, 0, covers="N=0: out.geo [M, 0, 10]"),
         CaseSpec("all_dropped", 3, 4, kind="dropped", covers="N'=0: out.geo still covers every pair")],
        "v2: motion3d alone; frame selection; geometric edge features on every layer; "
        "GNN widths 12->16->8; gate 5 m", with_score_threshold=False))
    out.append(ModelSpec(
        "v2_geo_partial_instance_births", 902,
        M.ModelCfg(motion3d=M.MotionCfg(8, 8), motion2d=M.MotionCfg(6, 6), selection="instance",
                   select_hidden=(12, 6), gnn_widths=(12, 16, 6), edge_hidden=(8, 10, 6),
                   edge_geo=(True, False, True)),
        M.TrackerCfg(history=4, lambda_threshold=0.3, edge_gate_m=6.0, affinity_threshold=0.5,
                     crop_size=32, num_points=32, selection_gates="births"),
        [CaseSpec("main", 5, 7, covers="births gating: dropped detections are graph nodes and can match; "
                  "g_ij on layers 1 and 3 only; H=4"),
         CaseSpec("wrapped", 5, 7, wrapped=True, covers="wrapped thetas, births gating"),
         CaseSpec("no_tracklets", 0, 5, covers="M=0"),
         CaseSpec("all_dropped", 3, 4, kind="dropped", covers="no detection kept, yet all in the graph")],
        "v2: motion3d + motion2d (D=14); instance selection; selection_gates=births; geometric edge "
        "features on layers 1 and 3 of 3; GNN widths 14->12->16->6 (changing); gate 6 m",
        with_score_threshold=False))
    out.append(ModelSpec(
        "v2_geo_last_appearance3d_none", 903,
        M.ModelCfg(motion3d=M.MotionCfg(6, 6), appearance3d=M.PointNetCfg((8, 8, 12, 12), 8, 6),
                   selection="none", gnn_widths=(10, 14), edge_hidden=(6, 8), edge_geo=(False, True)),
        M.TrackerCfg(history=3, edge_gate_m=None, affinity_threshold=0.5, crop_size=32, num_points=16),
        [CaseSpec("main", 4, 6, wrapped=True, covers="g_ij on the last layer only, no gate, "
                  "score_threshold, wrapped thetas, H=3")],
        "v2: motion3d + appearance3d (D=12); selection none with score_threshold; geometric edge "
        "features on the last of 2 layers; no edge gate"))
    return out


# --------------------------------------------------------------------------
# weights
# --------------------------------------------------------------------------

def init_weights(model: M.AutoSelectMOT, g: torch.Generator):
    with torch.no_grad():
        for name, mod in model.named_modules():
            if isinstance(mod, (nn.Linear, nn.Conv1d, nn.Conv2d)):
                fan_in = mod.weight[0].numel()
                gain = 1.4
                if name.endswith(".neighbor"):
                    gain = 0.6
                mod.weight.copy_(torch.randn(mod.weight.shape, generator=g) * (gain / math.sqrt(fan_in)))
                if mod.bias is not None:
                    mod.bias.copy_((torch.rand(mod.bias.shape, generator=g) * 2 - 1) * 0.2)
            elif isinstance(mod, nn.LSTM):
                k = 3.0 / math.sqrt(mod.hidden_size)
                for pname, p in mod.named_parameters():
                    p.copy_((torch.rand(p.shape, generator=g) * 2 - 1) * k)
            elif isinstance(mod, nn.modules.batchnorm._BatchNorm):
                mod.weight.copy_(0.6 + 0.8 * torch.rand(mod.weight.shape, generator=g))
                mod.bias.copy_((torch.rand(mod.bias.shape, generator=g) * 2 - 1) * 0.3)

        def jit(v, rel):
            v = torch.tensor(v, dtype=torch.float32)
            return v * (1 + rel * (torch.rand(v.shape, generator=g) * 2 - 1))

        model.norm.box3d.mean.copy_(jit([0.5, 1.65, 24.0, 3.9, 1.62, 1.53, 0.1, 6.0], 0.05))
        model.norm.box3d.std.copy_(jit([9.0, 0.25, 11.0, 0.42, 0.10, 0.14, 1.8, 4.0], 0.1))
        model.norm.box2d.mean.copy_(jit([610.0, 190.0, 110.0, 75.0], 0.05))
        model.norm.box2d.std.copy_(jit([320.0, 30.0, 90.0, 55.0], 0.1))
        model.norm.image.mean.copy_(jit([0.485, 0.456, 0.406], 0.05))
        model.norm.image.std.copy_(jit([0.229, 0.224, 0.225], 0.05))


def calibrate_bn(model: M.AutoSelectMOT, calib: Dict[str, torch.Tensor], g: torch.Generator):
    """Set BN running stats from one train-mode batch, then perturb them, so
    the eval-mode activations are well scaled but the stats are non-trivial."""
    bns = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if not bns:
        return
    for bn in bns:
        bn.momentum = 1.0
    with torch.no_grad():
        if hasattr(model, "appearance3d"):
            model.appearance3d.train()
            model.appearance3d(calib["points"])
        if hasattr(model, "appearance2d"):
            model.appearance2d.train()
            model.appearance2d(model.norm.image_norm(calib["crop"]))
        model.eval()
        for bn in bns:
            bn.momentum = 0.1
            std = bn.running_var.sqrt()
            bn.running_mean.add_(0.2 * std * torch.randn(bn.running_mean.shape, generator=g))
            bn.running_var.mul_(torch.exp(0.3 * torch.randn(bn.running_var.shape, generator=g)))


# --------------------------------------------------------------------------
# scenes
# --------------------------------------------------------------------------

def box2d_from_box3d(b3: np.ndarray) -> np.ndarray:
    """Section 7: corners, projection with P2 (depth >= 0.1), [xc, yc, w, h]."""
    x, y, z, l, w, h, th = b3[:7]
    xs = np.array([l, l, -l, -l, l, l, -l, -l]) / 2
    ys = np.array([0, 0, 0, 0, -h, -h, -h, -h])
    zs = np.array([w, -w, -w, w, w, -w, -w, w]) / 2
    c, s = math.cos(th), math.sin(th)
    px = c * xs + s * zs + x
    py = ys + y
    pz = -s * xs + c * zs + z
    pts = np.stack([px, py, pz, np.ones(8)], 0)
    uvw = P2 @ pts
    d = np.maximum(uvw[2], 0.1)
    u, v = uvw[0] / d, uvw[1] / d
    x1, x2, y1, y2 = u.min(), u.max(), v.min(), v.max()
    return np.array([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1])


def random_car(rng, score_range=(3.0, 15.0)):
    return dict(x=rng.uniform(-18, 18), y=rng.uniform(1.45, 1.9), z=rng.uniform(7, 48),
                l=rng.uniform(3.3, 4.7), w=rng.uniform(1.5, 1.85), h=rng.uniform(1.35, 1.75),
                th=rng.uniform(-math.pi, math.pi), speed=rng.uniform(0.0, 1.3),
                score=rng.uniform(*score_range))


def car_box(c, dx=0.0, dz=0.0, score=None):
    th = (c["th"] + math.pi) % (2 * math.pi) - math.pi
    return np.array([c["x"] + dx, c["y"], c["z"] + dz, c["l"], c["w"], c["h"], th,
                     c["score"] if score is None else score])


def point_crop(rng, b3, p, empty=False):
    """Points in the box frame as section 7 feeds PointNet, subsampled by
    floor(k n / P) from n 'inside' points; n = 0 gives zeros."""
    if empty:
        return np.zeros((p, 4))
    l, w, h = b3[3], b3[4], b3[5]
    n = int(rng.integers(1, 3 * p))
    pts = np.stack([rng.uniform(-l / 2, l / 2, n), rng.uniform(-h / 2, h / 2, n),
                    rng.uniform(-w / 2, w / 2, n), rng.uniform(0, 1, n)], 1)
    idx = [(k * n) // p for k in range(p)]
    return pts[idx]


def image_crop(rng, s, empty=False):
    if empty:
        return np.zeros((3, s, s))
    coarse = torch.tensor(rng.uniform(0, 1, (1, 3, 4, 4)), dtype=torch.float64)
    fine = torch.nn.functional.interpolate(coarse, size=(s, s), mode="bilinear", align_corners=False)[0].numpy()
    return np.clip(fine + rng.normal(0, 0.08, (3, s, s)), 0, 1)


def make_case(rng, model: M.AutoSelectMOT, cs: CaseSpec):
    tr = model.tracker
    hh, p, s = tr.history, tr.num_points, tr.crop_size
    m, n = cs.m, cs.n
    lens = [(k % hh) + 1 for k in range(m)]
    rng.shuffle(lens)
    cars = [random_car(rng) for _ in range(m)]
    trk_b3 = np.zeros((m, hh, 8))
    trk_b2 = np.zeros((m, hh, 4))
    for i, c in enumerate(cars):
        vx, vz = c["speed"] * math.cos(c["th"]), -c["speed"] * math.sin(c["th"])
        for t in range(hh):
            if t < lens[i]:
                back = lens[i] - 1 - t
                b = car_box(c, -back * vx + rng.normal(0, 0.05), -back * vz + rng.normal(0, 0.05),
                            score=rng.uniform(2.0, 15.0))
                trk_b3[i, t] = b
                trk_b2[i, t] = box2d_from_box3d(b)
            else:
                if cs.pad == "nan":
                    trk_b3[i, t] = np.nan
                    trk_b2[i, t] = np.nan
                else:
                    trk_b3[i, t] = rng.uniform(-1e4, 1e4, 8)
                    trk_b2[i, t] = rng.uniform(-1e4, 1e4, 4)
        c["vx"], c["vz"] = vx, vz
    # detections: continuations of some tracklets, new cars, low-score clutter
    dets = []
    order = list(rng.permutation(m)) if m else []
    n_cont = min(m, max(0, n - 2)) if cs.kind != "dropped" else min(m, n)
    for k in range(n_cont):
        i = int(order[k])
        c = cars[i]
        last = trk_b3[i, lens[i] - 1]
        d = last.copy()
        d[0] += c["vx"] + rng.normal(0, 0.3)
        d[2] += c["vz"] + rng.normal(0, 0.3)
        d[6] = (d[6] + rng.normal(0, 0.1) + math.pi) % (2 * math.pi) - math.pi
        d[7] = rng.uniform(-1.0, 15.0)
        dets.append(d)
    while len(dets) < n:
        if rng.uniform() < 0.5 and m:
            # clutter near a tracklet
            i = int(rng.integers(0, m))
            d = trk_b3[i, lens[i] - 1].copy()
            d[0] += rng.normal(0, 2.0)
            d[2] += rng.normal(0, 2.0)
            d[7] = rng.uniform(-1.0, 4.0)
        else:
            d = car_box(random_car(rng, (-1.0, 16.0)))
        dets.append(d)
    dets = np.array(dets).reshape(n, 8)
    if cs.kind == "dropped":
        dets[:, 7] = rng.uniform(-1.0, 1.2, n)
    if n:
        dets = dets[rng.permutation(n)]
    det_b2 = np.array([box2d_from_box3d(d) for d in dets]).reshape(n, 4)
    if cs.wrapped:
        wrap_some_thetas(rng, trk_b3, lens, dets)
    inp = {"trk.box3d": trk_b3, "trk.len": np.array(lens, dtype=np.int64), "det.box3d": dets}
    if hasattr(model, "motion2d"):
        inp["trk.box2d"] = trk_b2
        inp["det.box2d"] = det_b2
    if hasattr(model, "appearance3d"):
        inp["trk.points"] = np.array([point_crop(rng, trk_b3[i, lens[i] - 1], p, empty=(i == 1))
                                      for i in range(m)]).reshape(m, p, 4)
        inp["det.points"] = np.array([point_crop(rng, dets[j], p, empty=(j == 2)) for j in range(n)]).reshape(n, p, 4)
    if hasattr(model, "appearance2d"):
        inp["trk.crop"] = np.array([image_crop(rng, s, empty=(i == 2)) for i in range(m)]).reshape(m, 3, s, s)
        inp["det.crop"] = np.array([image_crop(rng, s, empty=(j == 1)) for j in range(n)]).reshape(n, 3, s, s)
    # float32 is what is stored and what everything is computed from
    return {k: torch.from_numpy(v.astype(np.int64 if v.dtype == np.int64 else np.float32)).contiguous()
            for k, v in inp.items()}


def wrap_some_thetas(rng, trk_b3, lens, dets):
    """Adds 2 pi k, k in {-2, -1, 1, 2}, to about two thirds of the valid
    thetas (the same physical boxes: 2D boxes were made before)."""
    for i, t in enumerate(lens):
        for r in range(t):
            if rng.uniform() < 0.67:
                trk_b3[i, r, 6] += 2 * math.pi * rng.choice([-2, -1, 1, 2])
    for d in dets:
        if rng.uniform() < 0.67:
            d[6] += 2 * math.pi * rng.choice([-2, -1, 1, 2])


def calib_batch(rng, model: M.AutoSelectMOT, count=32):
    tr = model.tracker
    cars = [car_box(random_car(rng)) for _ in range(count)]
    return {"points": torch.tensor(np.array([point_crop(rng, b, tr.num_points) for b in cars]), dtype=torch.float32),
            "crop": torch.tensor(np.array([image_crop(rng, tr.crop_size) for _ in cars]), dtype=torch.float32)}


# --------------------------------------------------------------------------
# tuning of the selection bias and the last edge bias
# --------------------------------------------------------------------------

def last_linear(seq: nn.Sequential) -> nn.Linear:
    return [m for m in seq if isinstance(m, nn.Linear)][-1]


def rescale_last(lin: nn.Linear, values: torch.Tensor, target_std: float):
    sd = float(values.std()) if values.numel() > 1 else 1.0
    if sd > 1e-6:
        with torch.no_grad():
            lin.weight.mul_(target_std / sd)


def strict(cs: CaseSpec) -> bool:
    """Cases that must have non-trivial keep masks and matches."""
    return cs.kind in ("main", "subset") and cs.m > 0 and cs.n > 0


def tune_selection(model: M.AutoSelectMOT, spec: ModelSpec, cases, feats):
    sel = model.cfg.selection
    if sel == "none":
        if not spec.with_score_threshold:
            model.tracker.score_threshold = None
            return
        scores = np.concatenate([c["det.box3d"][:, 7].numpy() for c in cases])
        best = None
        for thr in np.arange(1.5, 6.01, 0.05):
            thr = round(float(thr), 2)
            f = np.float32(thr)
            marg = np.abs(scores - f).min() if scores.size else 1.0
            ok = True
            for cs, c in zip(spec.cases, cases):
                s = c["det.box3d"][:, 7].numpy()
                kept = (s >= f).sum()
                if cs.kind == "dropped" and kept:
                    ok = False
                if strict(cs) and not (0 < kept < len(s)):
                    ok = False
            if ok and marg > SAFE and (best is None or marg > best[0]):
                best = (marg, thr)
        assert best is not None, "no score_threshold"
        model.tracker.score_threshold = best[1]
        return
    head = model.select.frame if sel == "frame" else model.select.instance
    lin = last_linear(head)
    # logits with the current bias
    z = []
    for c, f in zip(cases, feats):
        _, extra = model.selection(f["out.trk.feat"], f["out.det.feat"], c["det.box3d"][:, 7])
        if sel == "frame":
            z.append(extra["out.tau"].double())
        else:
            z.append(model.debug["lambda_logits"].double())
    b0 = float(lin.bias[0])
    if sel == "instance":
        allz = torch.cat(z)
        rescale_last(lin, allz - b0, 2.5)
        with torch.no_grad():
            lin.bias.zero_()
        z = []
        for c, f in zip(cases, feats):
            model.selection(f["out.trk.feat"], f["out.det.feat"], c["det.box3d"][:, 7])
            z.append(model.debug["lambda_logits"].double())
        b0 = 0.0
    best = None
    for b in np.arange(-12.0, 12.0, 0.01):
        shift = b - b0
        ok, marg, nontriv = True, 1.0, 0
        for cs, c, zc in zip(spec.cases, cases, z):
            s = c["det.box3d"][:, 7].double().numpy()
            if sel == "frame":
                tau = float(zc[0]) + shift
                keep = s >= tau
                if s.size:
                    marg = min(marg, np.abs(s - tau).min())
            else:
                lam = 1 / (1 + np.exp(-(zc.numpy() + shift)))
                keep = lam > model.tracker.lambda_threshold
                if lam.size:
                    marg = min(marg, np.abs(lam - model.tracker.lambda_threshold).min())
            if cs.kind == "dropped" and keep.any():
                ok = False
            if strict(cs):
                if not (0 < keep.sum() < len(keep)) or keep.sum() < min(len(keep) - 1, 3):
                    ok = False
            if cs.kind == "main" and cs.m == 0 and cs.n > 0 and not keep.any():
                ok = False
        if ok and marg > SAFE and (best is None or marg > best[0]):
            best = (marg, b)
    assert best is not None, f"{spec.name}: no selection bias"
    with torch.no_grad():
        lin.bias.fill_(float(best[1]))


def accepted_set(a, edges, thr, pairs):
    return sorted((i, j) for i, j in pairs if edges[i, j] and a[i, j] >= thr)


def unique_assignment_margin(a, edges, thr):
    """Brute force: (accepted set of the optimum, margin to the best
    assignment whose accepted set differs)."""
    allas = npref.brute_force_assignments(a)
    best_total = max(t for t, _ in allas)
    best = [accepted_set(a, edges, thr, p) for t, p in allas if t >= best_total - 1e-12]
    ref = best[0]
    if any(b != ref for b in best):
        return ref, 0.0
    other = [best_total - t for t, p in allas if accepted_set(a, edges, thr, p) != ref]
    return ref, (min(other) if other else float("inf"))


def tune_edges(model: M.AutoSelectMOT, spec: ModelSpec, cases):
    lin = last_linear(model.gnn.edges[-1])
    thr = model.tracker.affinity_threshold
    # logits of the last edge layer
    births = model.tracker.selection_gates == "births"
    keeps = [model(c)["out.keep"].numpy().astype(bool) for c in cases]

    def logits():
        res = []
        for c in cases:
            model(c)
            res.append((model.debug["edge_logits"].double().numpy(), model.debug["edges"].numpy()))
        return res
    zs = logits()
    allz = np.concatenate([z[e] for z, e in zs]) if zs else np.zeros(0)
    b0 = float(lin.bias[0])
    if allz.size > 1:
        rescale_last(lin, torch.tensor(allz - b0), 2.5)
        with torch.no_grad():
            lin.bias.zero_()
        zs = logits()
        b0 = 0.0
    cands = []
    for b in np.arange(-6.0, 6.0, 0.02):
        shift = b - b0
        ok, marg = True, 1.0
        n_acc = n_rej = 0
        for cs, (z, e), keep in zip(spec.cases, zs, keeps):
            if not e.any():
                continue
            a = np.where(e, 1 / (1 + np.exp(-(z + shift))), 0.0)
            marg = min(marg, np.abs(a[e] - thr).min())
            from scipy.optimize import linear_sum_assignment
            r, cidx = linear_sum_assignment(a, maximize=True)
            acc = [(i, j) for i, j in zip(r, cidx) if e[i, j] and a[i, j] >= thr]
            rej = [(i, j) for i, j in zip(r, cidx) if e[i, j] and a[i, j] < thr]
            if strict(cs):
                want = 2 if min(e.shape[0], int(e.any(axis=0).sum())) >= 3 else 1
                if len(acc) < want or not rej:
                    ok = False
                if births and not any(not keep[j] for _, j in acc):
                    ok = False   # births gating must show a dropped detection continuing a tracklet
            n_acc += len(acc)
            n_rej += len(rej)
        if ok and marg > SAFE:
            cands.append((marg, b))
    cands.sort(key=lambda x: -x[0])
    for marg, b in cands[:60]:
        shift = b - b0
        good = True
        for z, e in zs:
            if not e.any():
                continue
            a = np.where(e, 1 / (1 + np.exp(-(z + shift))), 0.0)
            _, um = unique_assignment_margin(a, e, thr)
            if um < ASSIGN_MARGIN:
                good = False
                break
        if good:
            with torch.no_grad():
                lin.bias.fill_(float(b))
            return
    raise AssertionError(f"{spec.name}: no edge bias with a unique assignment")


# --------------------------------------------------------------------------
# checks
# --------------------------------------------------------------------------

def close(a: np.ndarray, b: np.ndarray, atol=2e-5, rtol=2e-4):
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= atol + rtol * np.abs(b)))


def verify_case(model, md, sd_np, spec, cs, inp, out):
    name = f"{spec.name}/{cs.name}"
    # 1. independent float64 NumPy forward
    ref, aux = npref.forward(sd_np, md, {k: v.numpy() for k, v in inp.items()})
    for k, v in out.items():
        r = ref[k]
        if v.dtype == torch.int64:
            assert np.array_equal(v.numpy(), r), (name, k, v, r)
        else:
            assert close(v.numpy().astype(np.float64), r), (name, k, np.abs(v.numpy() - r).max())
    # 2. padding is never read: same outputs with other junk in the padding rows
    alt = {k: v.clone() for k, v in inp.items()}
    hh = inp["trk.box3d"].shape[1]
    for i, t in enumerate(inp["trk.len"].tolist()):
        for key in ("trk.box3d", "trk.box2d"):
            if key in alt and t < hh:
                alt[key][i, t:] = float("nan") if cs.pad != "nan" else 12345.0
    out2 = model(alt)
    for k in out:
        assert torch.equal(out[k], out2[k]), (name, "padding read", k)
    # 3. thresholds: nothing within the margin
    s = inp["det.box3d"][:, 7].double().numpy()
    sel = md["selection"]
    if sel == "frame":
        assert s.size == 0 or np.abs(s - out["out.tau"].double().item()).min() > MARGIN, name
    elif sel == "instance":
        lam = out["out.lambda"].double().numpy()
        assert lam.size == 0 or np.abs(lam - float(md["lambda_threshold"])).min() > MARGIN, name
    elif "score_threshold" in md:
        assert s.size == 0 or np.abs(s - float(md["score_threshold"])).min() > MARGIN, name
    edges = aux["edges"]
    a = out["out.affinity"].double().numpy()
    thr = float(md["affinity_threshold"])
    if edges.any():
        assert np.abs(a[edges] - thr).min() > MARGIN, name
    assert np.all(a[~edges] == 0.0), name
    if "edge_gate_m" in md and aux["dist"].size:
        assert np.abs(aux["dist"] - float(md["edge_gate_m"])).min() > MARGIN, (name, "gate distance")
    # 4. unique optimum (brute force)
    stats = {"kept": int(out["out.keep"].sum()), "dropped": int(len(s) - out["out.keep"].sum()),
             "accepted": int(out["out.match"].shape[0]), "rejected_threshold": 0, "rejected_no_edge": 0,
             "edges": int(edges.sum()),
             "non_edges_kept": int(((~edges) & out["out.keep"].numpy().astype(bool)[None, :]).sum())}
    if md.get("selection_gates") == "births":
        keep = out["out.keep"].numpy().astype(bool)
        stats["accepted_not_kept"] = int(sum(1 for _, j in out["out.match"].tolist() if not keep[j]))
    if a.size:
        ref_set, um = unique_assignment_margin(a, edges, thr)
        assert um >= ASSIGN_MARGIN, (name, "assignment not unique", um)
        assert ref_set == [tuple(p) for p in out["out.match"].tolist()], name
        from scipy.optimize import linear_sum_assignment
        r, c = linear_sum_assignment(a, maximize=True)
        for i, j in zip(r, c):
            if edges[i, j] and a[i, j] < thr:
                stats["rejected_threshold"] += 1
            elif not edges[i, j]:
                stats["rejected_no_edge"] += 1
        stats["assignment_margin"] = round(float(um), 4) if um != float("inf") else "inf"
    return stats


def reload_check(wpath, cpath):
    """Rebuild the model from the written file alone (shape-driven, thresholds
    from the metadata), rerun on the written inputs: bit-identical outputs."""
    from safetensors.torch import load_file
    model = M.load_contract_file(wpath)
    case = load_file(cpath)
    inp = {k: v for k, v in case.items() if not k.startswith("out.")}
    out = model(inp)
    for k, v in case.items():
        if k.startswith("out."):
            assert torch.equal(out[k], v) or (v.dtype == torch.float32 and torch.equal(out[k].isnan(), v.isnan())
                                              and torch.equal(out[k].nan_to_num(), v.nan_to_num())), (cpath, k)


def lstm_by_hand_check(model: M.AutoSelectMOT, inp):
    """Explicit torch LSTM equations vs nn.LSTM for every tracklet (float32)."""
    for br, key, norm in (("motion3d", "trk.box3d", model.norm.box3d), ("motion2d", "trk.box2d", model.norm.box2d)):
        if not hasattr(model, br):
            continue
        lstm = getattr(model, br).lstm
        for i, t in enumerate(inp["trk.len"].tolist()):
            x = norm(inp[key][i, :t])
            for layer in range(lstm.num_layers):
                wih, whh = getattr(lstm, f"weight_ih_l{layer}"), getattr(lstm, f"weight_hh_l{layer}")
                b = getattr(lstm, f"bias_ih_l{layer}") + getattr(lstm, f"bias_hh_l{layer}")
                h = torch.zeros(lstm.hidden_size)
                c = torch.zeros(lstm.hidden_size)
                ys = []
                for step in range(t):
                    gi, gf, gg, go = (wih @ x[step] + whh @ h + b).chunk(4)
                    c = torch.sigmoid(gf) * c + torch.sigmoid(gi) * torch.tanh(gg)
                    h = torch.sigmoid(go) * torch.tanh(c)
                    ys.append(h)
                x = torch.stack(ys)
            with torch.no_grad():
                _, (hn, _) = lstm(norm(inp[key][i, :t]).unsqueeze(0))
            assert torch.allclose(hn[-1, 0], h.detach(), atol=1e-5), (br, i)


# --------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------

def metadata(model: M.AutoSelectMOT, spec: ModelSpec) -> Dict[str, str]:
    tr = model.tracker
    md = {"format": "autoselect-mot", "version": "2" if model.uses_v2() else "1", "class": "Car",
          "selection": model.cfg.selection, "history": str(tr.history),
          "lambda_threshold": repr(float(tr.lambda_threshold)),
          "affinity_threshold": repr(float(tr.affinity_threshold)),
          "min_hits": str(tr.min_hits), "max_age": str(tr.max_age),
          "crop_size": str(tr.crop_size), "num_points": str(tr.num_points)}
    if tr.score_threshold is not None:
        md["score_threshold"] = repr(float(tr.score_threshold))
    if tr.edge_gate_m is not None:
        md["edge_gate_m"] = repr(float(tr.edge_gate_m))
    if model.uses_v2():
        md["selection_gates"] = tr.selection_gates
        md["report_score"] = tr.report_score
    return md


def build(spec: ModelSpec, attempt: int):
    seed = spec.seed * 1000 + attempt
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = M.AutoSelectMOT(spec.cfg, M.TrackerCfg(**vars(spec.tracker)))
    init_weights(model, g)
    calibrate_bn(model, calib_batch(rng, model), g)
    model.eval()
    cases = [make_case(rng, model, cs) for cs in spec.cases]
    # gate distances away from the gate
    if model.tracker.edge_gate_m is not None:
        for c in cases:
            _, dist = model.gate(c["trk.box3d"], c["trk.len"], c["det.box3d"])
            if dist.numel() and (dist - model.tracker.edge_gate_m).abs().min() <= SAFE:
                raise AssertionError("gate distance too close")
    with torch.no_grad():
        feats = [model.features(c) for c in cases]
        tune_selection(model, spec, cases, feats)
        if spec.ignored_score_threshold:
            # a score_threshold that would change the keep mask of the main case if it were applied
            out = model(cases[0])
            s = cases[0]["det.box3d"][:, 7].numpy()
            keep = out["out.keep"].numpy().astype(bool)
            for thr in np.arange(0.5, 14.0, 0.25):
                # applied alone, or AND-ed with the selection, it would change the keep mask
                if np.abs(s - thr).min() > 0.05 and (keep & (s < thr)).any():
                    model.tracker.score_threshold = float(thr)
                    break
            assert model.tracker.score_threshold is not None
        tune_edges(model, spec, cases)
    return model, cases


def main():
    ap = argparse.ArgumentParser()
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    ap.add_argument("--out", default=os.path.join(root, "fixtures"))
    ap.add_argument("--only", default=None, help="comma-separated model names (debugging)")
    args = ap.parse_args()
    out_dir = args.out
    os.makedirs(out_dir, exist_ok=True)
    manifest = {"format": "autoselect-mot golden fixtures", "generator": "tools/reference/generate.py",
                "tolerance": "|a - b| <= 1e-4 + 1e-3 |b|; keep and match exact",
                "models": []}
    for spec in specs():
        if args.only and spec.name not in args.only.split(","):
            continue
        for attempt in range(50):
            try:
                model, cases = build(spec, attempt)
                break
            except AssertionError as e:
                print(f"  {spec.name} attempt {attempt}: {e}", flush=True)
        else:
            raise SystemExit(f"{spec.name}: no valid draw")
        mdir = os.path.join(out_dir, spec.name)
        if os.path.isdir(mdir):
            shutil.rmtree(mdir)
        os.makedirs(mdir)
        md = metadata(model, spec)
        sd = {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}
        wpath = os.path.join(mdir, "weights.safetensors")
        stwrite.save(sd, wpath, md)
        stwrite.check_roundtrip(sd, wpath, md)
        sd_np = {k: v.numpy() for k, v in sd.items()}
        entry = {"name": spec.name, "covers": spec.covers, "metadata": md,
                 "branches": model.branches(), "feat_dim": model.feat_dim,
                 "gnn_widths": [model.feat_dim] + list(spec.cfg.gnn_widths),
                 "weights_bytes": os.path.getsize(wpath), "cases": []}
        if model.gnn.uses_geo:
            entry["edge_geo"] = list(model.gnn.edge_geo)
        for cs, inp in zip(spec.cases, cases):
            lstm_by_hand_check(model, inp)
            out = model(inp)
            stats = verify_case(model, md, sd_np, spec, cs, inp, out)
            if cs.kind == "subset":
                out = {k: v for k, v in out.items() if k in ("out.keep", "out.affinity", "out.match")}
            tensors = dict(inp)
            tensors.update({k: v.contiguous() for k, v in out.items()})
            cpath = os.path.join(mdir, f"{cs.name}.case.safetensors")
            stwrite.save(tensors, cpath, None)
            stwrite.check_roundtrip(tensors, cpath, None)
            entry["cases"].append({"name": cs.name, "file": f"{spec.name}/{cs.name}.case.safetensors",
                                   "M": cs.m, "N": cs.n, "lens": inp["trk.len"].tolist(),
                                   "padding": cs.pad, "covers": cs.covers,
                                   "outputs": sorted(out), "bytes": os.path.getsize(cpath), **stats})
            reload_check(wpath, cpath)
            print(f"{spec.name}/{cs.name}: {stats}", flush=True)
        manifest["models"].append(entry)
    if not args.only:
        import check_torchvision
        check_torchvision.run(os.path.join(out_dir, "torchvision_resnet34_names.json"))
        with open(os.path.join(out_dir, "MANIFEST.json"), "w") as f:
            json.dump(manifest, f, indent=1, sort_keys=False)
            f.write("\n")
        write_manifest_md(manifest, os.path.join(out_dir, "MANIFEST.md"))


def write_manifest_md(man, path):
    lines = ["# Golden fixtures", "",
             "Generated by `python tools/reference/generate.py` (byte-identical on rerun). "
             "Machine-readable twin: `MANIFEST.json`.", "",
             "Each model folder holds `weights.safetensors` and `<case>.case.safetensors` "
             "(inputs and expected outputs per MODEL.md section 8). "
             "Tolerance: `|a - b| <= 1e-4 + 1e-3 |b|`; `out.keep` and `out.match` exact.", ""]
    for m in man["models"]:
        md = m["metadata"]
        lines.append(f"## {m['name']}")
        lines.append("")
        lines.append(m["covers"])
        lines.append("")
        lines.append(f"- branches: {', '.join(m['branches'])} (D = {m['feat_dim']}); "
                     f"GNN widths {' -> '.join(map(str, m['gnn_widths']))}")
        lines.append("- metadata: " + ", ".join(f"`{k}={v}`" for k, v in md.items()))
        if "edge_geo" in m:
            lines.append("- geometric edge features (v2) on GNN layers "
                         + ", ".join(str(l + 1) for l, g in enumerate(m["edge_geo"]) if g))
        lines.append(f"- weights.safetensors: {m['weights_bytes']} bytes")
        lines.append("")
        lines.append("| case | M | N | lens | padding | kept/dropped | matches accepted | assigned, rejected by threshold | assigned, not an edge | bytes | covers |")
        lines.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for c in m["cases"]:
            lines.append(f"| {c['name']} | {c['M']} | {c['N']} | {c['lens']} | {c['padding']} | "
                         f"{c['kept']}/{c['dropped']} | {c['accepted']} | {c['rejected_threshold']} | "
                         f"{c['rejected_no_edge']} | {c['bytes']} | {c['covers']} |")
        lines.append("")
    with open(path, "w") as f:
        f.write("\n".join(lines))


if __name__ == "__main__":
    main()
