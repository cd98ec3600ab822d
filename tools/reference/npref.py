"""Independent float64 NumPy re-implementation of the contract's forward.

Used by generate.py as a cross-check of model.py: it reads only the
state_dict tensors (by contract name) and the case inputs, and recomputes
every output with hand-written LSTM, BatchNorm, conv (im2col), pooling,
selection, gating, GNN and matching. No torch modules are used here.
"""
from __future__ import annotations

import itertools
import math
import re
from typing import Dict

import numpy as np

EPS = 1e-5


def _sig(x):
    return 1.0 / (1.0 + np.exp(-x))


def _lin(w, x, b=None):
    y = x @ w.T
    return y if b is None else y + b


def _bn(sd, p, x, axis=1):
    shape = [1] * x.ndim
    shape[axis] = -1
    rm, rv = sd[p + ".running_mean"].reshape(shape), sd[p + ".running_var"].reshape(shape)
    w, b = sd[p + ".weight"].reshape(shape), sd[p + ".bias"].reshape(shape)
    return (x - rm) / np.sqrt(rv + EPS) * w + b


def _relu(x):
    return np.maximum(x, 0.0)


def lstm(sd, p, rows):
    """rows [T, in]; multi-layer LSTM, zero state, gate order i, f, g, o."""
    x = rows
    layer = 0
    h = None
    while f"{p}.weight_ih_l{layer}" in sd:
        wih, whh = sd[f"{p}.weight_ih_l{layer}"], sd[f"{p}.weight_hh_l{layer}"]
        bih, bhh = sd[f"{p}.bias_ih_l{layer}"], sd[f"{p}.bias_hh_l{layer}"]
        hid = whh.shape[1]
        h = np.zeros(hid)
        c = np.zeros(hid)
        outs = []
        for t in range(x.shape[0]):
            z = wih @ x[t] + bih + whh @ h + bhh
            i, f, g, o = z[:hid], z[hid:2 * hid], z[2 * hid:3 * hid], z[3 * hid:]
            c = _sig(f) * c + _sig(i) * np.tanh(g)
            h = _sig(o) * np.tanh(c)
            outs.append(h)
        x = np.stack(outs, 0)
        layer += 1
    return h


def mlp2(sd, p, x):
    return _lin(sd[p + ".2.weight"], _relu(_lin(sd[p + ".0.weight"], x, sd[p + ".0.bias"])), sd[p + ".2.bias"])


def pointnet(sd, pts):  # [P, 4]
    x = pts.T  # [4, P]
    k = 0
    while f"appearance3d.point.{k}.conv.weight" in sd:
        p = f"appearance3d.point.{k}"
        w = sd[p + ".conv.weight"][:, :, 0]
        x = w @ x + sd[p + ".conv.bias"][:, None]
        x = _relu(_bn(sd, p + ".bn", x, axis=0))
        k += 1
    x = x.max(axis=1)
    x = _lin(sd["appearance3d.head.0.weight"], x, sd["appearance3d.head.0.bias"])
    x = _relu(_bn(sd, "appearance3d.head.1", x, axis=0))
    return _lin(sd["appearance3d.head.3.weight"], x, sd["appearance3d.head.3.bias"])


def conv2d(x, w, stride, pad):  # x [C, H, W], w [O, C, kh, kw]
    c, hh, ww = x.shape
    o, _, kh, kw = w.shape
    xp = np.zeros((c, hh + 2 * pad, ww + 2 * pad))
    xp[:, pad:pad + hh, pad:pad + ww] = x
    oh = (hh + 2 * pad - kh) // stride + 1
    ow = (ww + 2 * pad - kw) // stride + 1
    win = np.lib.stride_tricks.sliding_window_view(xp, (kh, kw), axis=(1, 2))  # [C, H', W', kh, kw]
    win = win[:, ::stride, ::stride][:, :oh, :ow]
    return np.einsum("chwij,ocij->ohw", win, w)


def maxpool(x, k=3, s=2, pad=1):
    c, hh, ww = x.shape
    xp = np.full((c, hh + 2 * pad, ww + 2 * pad), -np.inf)
    xp[:, pad:pad + hh, pad:pad + ww] = x
    oh = (hh + 2 * pad - k) // s + 1
    ow = (ww + 2 * pad - k) // s + 1
    win = np.lib.stride_tricks.sliding_window_view(xp, (k, k), axis=(1, 2))[:, ::s, ::s][:, :oh, :ow]
    return win.max(axis=(3, 4))


def resnet(sd, crop_norm):  # [3, S, S]
    p = "appearance2d.backbone"
    x = conv2d(crop_norm, sd[p + ".conv1.weight"], 2, 3)
    x = maxpool(_relu(_bn(sd, p + ".bn1", x, axis=0)))
    for stage in range(1, 5):
        b = 0
        while f"{p}.layer{stage}.{b}.conv1.weight" in sd:
            q = f"{p}.layer{stage}.{b}"
            stride = 2 if (stage > 1 and b == 0) else 1
            y = _relu(_bn(sd, q + ".bn1", conv2d(x, sd[q + ".conv1.weight"], stride, 1), axis=0))
            y = _bn(sd, q + ".bn2", conv2d(y, sd[q + ".conv2.weight"], 1, 1), axis=0)
            if q + ".downsample.0.weight" in sd:
                idn = _bn(sd, q + ".downsample.1", conv2d(x, sd[q + ".downsample.0.weight"], stride, 0), axis=0)
            else:
                idn = x
            x = _relu(y + idn)
            b += 1
    x = x.mean(axis=(1, 2))
    return _lin(sd["appearance2d.fc.weight"], x, sd["appearance2d.fc.bias"])


def head(sd, p, x):
    k = 0
    while f"{p}.{k + 2}.weight" in sd:
        x = _relu(_lin(sd[f"{p}.{k}.weight"], x, sd[f"{p}.{k}.bias"]))
        k += 2
    return _lin(sd[f"{p}.{k}.weight"], x, sd[f"{p}.{k}.bias"])


def brute_force_assignments(a):
    """All maximal one-to-one assignments of the smaller side: list of (total, pairs)."""
    m, n = a.shape
    res = []
    if m <= n:
        for perm in itertools.permutations(range(n), m):
            pairs = list(zip(range(m), perm))
            res.append((sum(a[i, j] for i, j in pairs), pairs))
    else:
        for perm in itertools.permutations(range(m), n):
            pairs = sorted(zip(perm, range(n)))
            res.append((sum(a[i, j] for i, j in pairs), pairs))
    return res


def wrap(theta):
    """MODEL.md section 2 in float64, elementwise: theta - 2 pi round(theta / 2 pi)
    outside [-pi, pi], rounding half away from zero (NaN padding stays NaN)."""
    q = theta / (2 * np.pi)
    k = np.sign(q) * np.floor(np.abs(q) + 0.5)
    return np.where(np.abs(theta) > np.pi, theta - 2 * np.pi * k, theta)


def geo(trk_rows, d):
    """g_ij from tracklet i's valid rows (oldest first) and detection box d."""
    last = trk_rows[-1]
    p = 2 * last[[0, 2]] - trk_rows[-2][[0, 2]] if len(trk_rows) >= 2 else last[[0, 2]]
    rel = d[[0, 2]] - last[[0, 2]]
    pred = d[[0, 2]] - p
    return np.concatenate([rel / 2, [np.hypot(*rel) / 2], pred / 2, [np.hypot(*pred) / 2],
                           d[3:6] - last[3:6], [1 - math.cos(2 * (d[6] - last[6]))]])


def forward(sd: Dict[str, np.ndarray], md: Dict[str, str], inp: Dict[str, np.ndarray]):
    sd = {k: v.astype(np.float64) for k, v in sd.items() if not k.endswith("num_batches_tracked")}
    inp = dict(inp)
    for key in ("trk.box3d", "det.box3d"):
        b = inp[key].astype(np.float64).copy()
        b[..., 6] = wrap(b[..., 6])
        inp[key] = b
    out = {}
    lens = inp["trk.len"].astype(np.int64)
    m = lens.shape[0]
    n = inp["det.box3d"].shape[0]
    b3m, b3s = sd["norm.box3d.mean"], sd["norm.box3d.std"]
    b2m, b2s = sd["norm.box2d.mean"], sd["norm.box2d.std"]
    im, istd = sd["norm.image.mean"], sd["norm.image.std"]
    f64 = {k: v.astype(np.float64) if v.dtype != np.int64 else v for k, v in inp.items()}
    names = []
    if "motion3d.lstm.weight_ih_l0" in sd:
        names.append("motion3d")
        w = sd["motion3d.lstm.weight_hh_l0"].shape[1]
        out["out.trk.motion3d"] = np.array([lstm(sd, "motion3d.lstm", (f64["trk.box3d"][i, :t] - b3m) / b3s)
                                            for i, t in enumerate(lens)]).reshape(m, w)
        out["out.det.motion3d"] = mlp2(sd, "motion3d.mlp", (f64["det.box3d"] - b3m) / b3s).reshape(n, w)
    if "appearance3d.head.0.weight" in sd:
        names.append("appearance3d")
        w = sd["appearance3d.head.3.weight"].shape[0]
        out["out.trk.appearance3d"] = np.array([pointnet(sd, p) for p in f64["trk.points"]]).reshape(m, w)
        out["out.det.appearance3d"] = np.array([pointnet(sd, p) for p in f64["det.points"]]).reshape(n, w)
    if "motion2d.lstm.weight_ih_l0" in sd:
        names.append("motion2d")
        w = sd["motion2d.lstm.weight_hh_l0"].shape[1]
        out["out.trk.motion2d"] = np.array([lstm(sd, "motion2d.lstm", (f64["trk.box2d"][i, :t] - b2m) / b2s)
                                            for i, t in enumerate(lens)]).reshape(m, w)
        out["out.det.motion2d"] = mlp2(sd, "motion2d.mlp", (f64["det.box2d"] - b2m) / b2s).reshape(n, w)
    if "appearance2d.fc.weight" in sd:
        names.append("appearance2d")
        w = sd["appearance2d.fc.weight"].shape[0]
        nrm = lambda c: (c - im[:, None, None]) / istd[:, None, None]
        out["out.trk.appearance2d"] = np.array([resnet(sd, nrm(c)) for c in f64["trk.crop"]]).reshape(m, w)
        out["out.det.appearance2d"] = np.array([resnet(sd, nrm(c)) for c in f64["det.crop"]]).reshape(n, w)
    ft = np.concatenate([out[f"out.trk.{b}"] for b in names], 1)
    fd = np.concatenate([out[f"out.det.{b}"] for b in names], 1)
    d = ft.shape[1]
    out["out.trk.feat"], out["out.det.feat"] = ft, fd
    scores = f64["det.box3d"][:, 7]
    sel = md["selection"]
    if sel == "frame":
        allf = np.concatenate([ft, fd], 0)
        g = allf.max(axis=0) if allf.shape[0] else np.zeros(d)
        tau = head(sd, "select.frame", g)
        out["out.tau"] = tau.reshape(1)
        keep = scores >= tau[0]
    elif sel == "instance":
        lam = []
        concat = sd["select.instance.0.weight"].shape[1] == 2 * d
        tmax = ft.max(axis=0) if m else None
        for j in range(n):
            if concat:
                g = np.concatenate([fd[j], tmax if m else np.zeros(d)])
            else:
                g = fd[j] if not m else np.maximum(fd[j], tmax)
            lam.append(_sig(head(sd, "select.instance", g))[0])
        lam = np.array(lam).reshape(n)
        out["out.lambda"] = lam
        keep = lam > float(md.get("lambda_threshold", "0.1"))
    else:
        keep = scores >= float(md["score_threshold"]) if "score_threshold" in md else np.ones(n, bool)
    out["out.keep"] = keep.astype(np.int64)
    # gate over all detections; births gating (v2) puts every detection in the graph
    in_graph = np.ones(n, bool) if md.get("selection_gates", "all") == "births" else keep
    edges = np.zeros((m, n), bool)
    dist = np.zeros((m, n))
    g = np.zeros((m, n, 10))
    for i in range(m):
        last = f64["trk.box3d"][i, lens[i] - 1]
        for j in range(n):
            dist[i, j] = np.hypot(last[0] - f64["det.box3d"][j, 0], last[2] - f64["det.box3d"][j, 2])
            edges[i, j] = in_graph[j] and ("edge_gate_m" not in md or dist[i, j] <= float(md["edge_gate_m"]))
            g[i, j] = geo(f64["trk.box3d"][i, :lens[i]], f64["det.box3d"][j])
    out["out.geo"] = g
    # GNN over tracklets and graph detections (the others: no edges, never read)
    ht = ft.copy()
    hd = fd.copy()
    a = edges.astype(np.float64)
    l = 0
    while f"gnn.layers.{l}.self.weight" in sd:
        ws, bs = sd[f"gnn.layers.{l}.self.weight"], sd[f"gnn.layers.{l}.self.bias"]
        wn = sd[f"gnn.layers.{l}.neighbor.weight"]
        new_t = np.zeros((m, ws.shape[0]))
        new_d = np.zeros((n, ws.shape[0]))
        for i in range(m):
            acc = ws @ ht[i] + bs
            for j in range(n):
                if edges[i, j]:
                    acc = acc + a[i, j] * (wn @ (hd[j] - ht[i]))
            new_t[i] = _relu(acc)
        for j in range(n):
            acc = ws @ hd[j] + bs
            for i in range(m):
                if edges[i, j]:
                    acc = acc + a[i, j] * (wn @ (ht[i] - hd[j]))
            new_d[j] = _relu(acc)
        ht, hd = new_t, new_d
        a = np.zeros((m, n))
        for i in range(m):
            for j in range(n):
                if edges[i, j]:
                    x = ht[i] - hd[j]
                    if sd[f"gnn.edges.{l}.0.weight"].shape[1] == x.shape[0] + 10:
                        x = np.concatenate([x, g[i, j]])
                    e = _relu(_lin(sd[f"gnn.edges.{l}.0.weight"], x, sd[f"gnn.edges.{l}.0.bias"]))
                    a[i, j] = _sig(_lin(sd[f"gnn.edges.{l}.2.weight"], e, sd[f"gnn.edges.{l}.2.bias"]))[0]
        l += 1
    out["out.affinity"] = a
    thr = float(md.get("affinity_threshold", "0.5"))
    pairs = []
    if m and n:
        from scipy.optimize import linear_sum_assignment
        r, c = linear_sum_assignment(a, maximize=True)
        pairs = sorted((int(i), int(j)) for i, j in zip(r, c) if edges[i, j] and a[i, j] >= thr)
    out["out.match"] = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    return out, {"edges": edges, "dist": dist}
