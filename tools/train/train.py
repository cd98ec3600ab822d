"""Train the shipped AutoSelect models of one class (motion branches only) on KITTI, on the CPU.

    python tools/train/train.py --class Car --seed 0 --out-dir weights

One network is trained with both selection heads (frame and instance) on the
shared motion branches and GNN; it is written as three files,
``<class>_frame``, ``<class>_instance`` and ``<class>_none`` (the same
weights without the other head / without any head), each with its own tuned
tracker metadata. The three therefore differ only in the selection.

The module tree is tools/reference/model.py (AutoSelectMOT; its state_dict
names are the contract's tensor names) and the file is written with
tools/reference/stwrite.py (deterministic bytes). Training uses the
sequences of data.FIT only (the train split minus the hold-out data.HELDOUT),
split once more in time (data.inner_split): the head of every sequence is an
inner validation part that chooses the epoch (early stopping on its loss) and,
with tools/train/tune.py, every tracker threshold.

Contract version 2 (MODEL.md sections 5, 6): every edge MLP takes
``[h_i - h_j ; g_ij]`` (``model.geometry``), and the metadata says
``selection_gates``. Augmentation (``augment``): with probability 0.8 per
training frame one rigid bird's-eye-view transform of all its rows (mirror
x -> -x, theta -> pi - theta with p = 0.5; rotation about the camera y axis by
U(+-10 deg); shift of x and z by U(+-4 m)); the 2D boxes are re-projected with
the sequence's P2.

Training forward (``batch_forward``): the same modules as the reference
forward, batched over several frames. The LSTMs run per group of tracklets
with the same length (identical to running each tracklet alone over its
T_i rows from zero state); the GNN runs on one block-diagonal graph (edges
only inside a frame and inside the BEV gate) and uses that ``neighbor`` and
``edges.{l}.0`` are linear in a difference (W(a - b) = Wa - Wb, plus bias), so
no [M, N, D] difference tensor is built; this is the same function as
MODEL.md section 5 (checked against the reference forward in ``selfcheck``).

Losses (all weights 1, summed):
* frame selection: L2 between tau and tau* = min(min(S_TP) - s_buff, s_upper),
  s_buff = s_upper = 3; a frame without TP gets tau* = s_upper; frames
  without detections are skipped;
* instance selection: BCE on lambda, TP = 1, FP = 0 (ignored detections,
  those overlapping a Van, carry no loss);
* GNN, at every layer l: BCE of A^l on the edges against the ground-truth
  association (tracklet and detection carry the same GT id), and a batch-hard
  triplet loss (margin 1, Euclidean) on the node features h^l: anchor a
  tracklet (detection) with a positive detection (tracklet) in its frame,
  negative the closest node of the other kind in the frame with another id.

The GNN sees every detection of the frame, which is exactly what the tracker
does with ``selection_gates = "births"``.

Options for the small classes (defaults off, so the Car runs are unchanged):
``--sel-blind P`` hides the tracklets from the selection heads of a training
frame with probability P (training tracklets exist only for ground-truth
objects, a shortcut the heads otherwise learn); ``--pool C1,C2`` trains on
the frames of other classes too; ``--fp-tracklets 1`` adds length-1 FP
tracklets; ``--shift`` sets the augmentation's x / z shift.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from typing import Dict, List

import numpy as np
import torch
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "reference"))
import data as D  # noqa: E402
import model as M  # noqa: E402
import stwrite  # noqa: E402

S_BUFF = 3.0
S_UPPER = 3.0
IMAGENET_MEAN = [0.485, 0.456, 0.406]
IMAGENET_STD = [0.229, 0.224, 0.225]

# tracker settings written into the metadata; the tuned ones (TUNED) come
# from tools/train/tune.py on the inner validation part (weights/README.md)
# min_hits / max_age are the Kalman baseline's per-class settings (AB3DMOT).
TRACKER = {
    cls: dict(history=5, edge_gate_m=3.5, affinity_threshold=0.5, min_hits=min_hits, max_age=max_age,
              lambda_threshold=0.1, score_threshold=2.5, selection_gates="births",
              crop_size=32, num_points=32)
    for cls, min_hits, max_age in (("Car", 3, 2), ("Pedestrian", 1, 4), ("Cyclist", 3, 4))
}
# The training data and the training graph use these fixed values, so the
# tuned tracker metadata below never changes the trained weights.
TRAIN_MAX_AGE = 2      # a GT tracklet is alive while its last TP is <= 2 frames old
TRAIN_GATE_M = 5.0     # BEV gate of the training graph (99.9 % of GT continuations are within 3.4 m)
STRING_KEYS = ("selection_gates", "report_score")
INT_KEYS = ("history", "min_hits", "max_age", "crop_size", "num_points")

# per (class, selection) overrides of TRACKER (tuned values)
TUNED = {
    # Car: trained with --instance-concat 1 --sel-blind 0.5; lambda chosen with tune.py --paper-selection
    ("Car", "frame"): dict(tau_offset=1.5),          # tau' = tau + offset (bias of select.frame.4)
    ("Car", "instance"): dict(lambda_threshold=0.15, report_score="lambda"),
    ("Car", "none"): dict(score_threshold=1.0),
    # Pedestrian / Cyclist: trained with --sel-blind 0.5 --pool <the other class> (Pedestrian also
    # --crowd 0.8 --crowd-guests 5 --crowd-spread 2, which left these choices level); chosen on whole
    # training sequences left out of a validation model (weights/README.md, "Pedestrian and Cyclist")
    ("Pedestrian", "frame"): dict(tau_offset=-2.0, min_hits=3),
    ("Pedestrian", "instance"): dict(lambda_threshold=0.02, report_score="lambda", min_hits=1),
    ("Pedestrian", "none"): dict(score_threshold=1.0, min_hits=2),
    ("Cyclist", "frame"): dict(tau_offset=-1.0, min_hits=1),
    ("Cyclist", "instance"): dict(lambda_threshold=0.003, report_score="detection", min_hits=1),
    ("Cyclist", "none"): dict(score_threshold=1.0, min_hits=2),
}


def tracker_settings(cls: str, selection: str) -> Dict:
    tr = dict(TRACKER[cls])
    tr.update(TUNED.get((cls, selection), {}))
    return tr


SELECTIONS = ("frame", "instance", "none")


def model_cfg(selection: str, args) -> M.ModelCfg:
    return M.ModelCfg(motion3d=M.MotionCfg(args.lstm, 16), motion2d=M.MotionCfg(args.lstm, 8),
                      selection=selection, select_hidden=(32, 8), instance_concat=bool(args.instance_concat),
                      gnn_widths=tuple([args.gnn] * args.layers), edge_hidden=tuple([args.edge] * args.layers))


def freeze_columns(weight: torch.Tensor, columns: int):
    """Holds the first ``columns`` columns of ``weight`` at zero: zeroed
    now, and their gradient masked."""
    with torch.no_grad():
        weight[:, :columns] = 0.0
    mask = torch.ones_like(weight)
    mask[:, :columns] = 0.0
    weight.register_hook(lambda g, m=mask: g * m)


def make_model(heads: List[str], args, tr: Dict) -> M.AutoSelectMOT:
    """The reference module tree with the selection heads in ``heads`` (both
    under ``select.``, the contract's names); with ``args.geo`` every edge
    MLP's first Linear takes D_l + 10 inputs (same tensor names, v2 shapes)."""
    first = heads[0] if heads else "none"
    model = M.AutoSelectMOT(model_cfg(first, args), M.TrackerCfg(**{k: tr[k] for k in (
        "history", "lambda_threshold", "score_threshold", "edge_gate_m", "affinity_threshold", "min_hits",
        "max_age", "crop_size", "num_points")}))
    for head in heads[1:]:
        other = M.Select(model_cfg(head, args), model.feat_dim)
        setattr(model.select, head, getattr(other, head))
    if args.geo:
        # built as version 1, then widened: the initialisation stream of the
        # shipped runs (their edge MLPs were created this way)
        for emlp in model.gnn.edges:
            first = emlp[0]
            emlp[0] = torch.nn.Linear(first.in_features + M.GEO_WIDTH, first.out_features)
        model.gnn.edge_geo = [True] * len(model.gnn.edges)
    if args.edge_geo_only:
        assert args.geo, "--edge-geo-only needs the geometric edge features (--geo 1)"
        # the affinity a function of the geometry alone: the h columns of every
        # edge MLP's first Linear
        for emlp in model.gnn.edges:
            freeze_columns(emlp[0].weight, emlp[0].in_features - M.GEO_WIDTH)
    if args.no_messages:
        # no message passing: a node's features never depend on its
        # neighbours, so a pair's affinity is the same in a crowd as alone
        for layer in model.gnn.layers:
            freeze_columns(layer.neighbor.weight, layer.neighbor.in_features)
    return model


_P2: Dict[str, torch.Tensor] = {}


def p2_of(seq: str) -> torch.Tensor:
    if seq not in _P2:
        _P2[seq] = torch.tensor(D.read_p2(seq), dtype=torch.float64)
    return _P2[seq]


class T:
    """One frame as float32 tensors."""

    def __init__(self, fr: D.Frame):
        self.fr = fr
        self.p2 = p2_of(fr.seq)
        self.det3 = torch.tensor(fr.det3, dtype=torch.float32).reshape(-1, 8)
        self.det2 = torch.tensor(fr.det2, dtype=torch.float32).reshape(-1, 4)
        self.trk3 = torch.tensor(fr.trk3, dtype=torch.float32)
        self.trk2 = torch.tensor(fr.trk2, dtype=torch.float32)
        self.len = torch.tensor(fr.trk_len, dtype=torch.int64)
        self.label = torch.tensor(fr.label, dtype=torch.int64)
        self.gid = torch.tensor(fr.gid, dtype=torch.int64)
        self.tgid = torch.tensor(fr.trk_gid, dtype=torch.int64)
        self.blind = False   # selection heads see no tracklets (--sel-blind)
        tp = fr.det3[fr.label == 1, 7]
        self.tau = float(min(tp.min() - S_BUFF, S_UPPER)) if len(tp) else S_UPPER


def truncate(t: T, gen: torch.Generator, p: float) -> T:
    """Augmentation: each tracklet keeps, with probability p, only its last
    k rows (k uniform in 1..T_i), so short (newborn) tracklets are frequent."""
    if p <= 0 or t.len.numel() == 0:
        return t
    u = torch.rand(t.len.shape[0], generator=gen)
    k = (torch.rand(t.len.shape[0], generator=gen) * t.len.float()).long() + 1   # 1..T_i
    new_len = torch.where(u < p, k, t.len)
    if bool((new_len == t.len).all()):
        return t
    c = object.__new__(T)
    c.__dict__.update(t.__dict__)
    h = t.trk3.shape[1]
    idx = (t.len - new_len).unsqueeze(1) + torch.arange(h).unsqueeze(0)          # shift the last rows to the front
    idx = idx.clamp(max=h - 1)
    c.trk3 = torch.gather(t.trk3, 1, idx.unsqueeze(2).expand(-1, -1, 8))
    c.trk2 = torch.gather(t.trk2, 1, idx.unsqueeze(2).expand(-1, -1, 4))
    c.len = new_len
    return c


def blind(t: T, gen: torch.Generator, p: float) -> T:
    """Augmentation: with probability p the selection heads of the frame see
    no tracklet (the frame head's max and the instance head's tracklet max
    over the detections only); the GNN still sees them. Training tracklets
    exist only for ground-truth objects, so without it the heads learn "a
    tracklet exists, hence the detections are true" and, with births gating,
    a tracker that holds no tracklet never starts one."""
    if p <= 0:
        return t
    u = float(torch.rand(1, generator=gen))
    if u >= p:
        return t
    c = object.__new__(T)
    c.__dict__.update(t.__dict__)
    c.blind = True
    return c


def wrap_angle(theta: torch.Tensor) -> torch.Tensor:
    return theta - 2 * math.pi * torch.round(theta / (2 * math.pi))


def project_2d(b3: torch.Tensor, p2: torch.Tensor) -> torch.Tensor:
    """[..., 4] 2D boxes of [..., 8] 3D boxes (MODEL.md section 7; data.box2d vectorised)."""
    b = b3.double()
    x, y, z, l, w, h, ry = (b[..., k] for k in range(7))
    c, s = torch.cos(ry), torch.sin(ry)
    us, vs = [], []
    for ox in (l / 2, -l / 2):
        for oy in (torch.zeros_like(h), -h):
            for oz in (w / 2, -w / 2):
                pt = torch.stack([x + c * ox + s * oz, y + oy, z - s * ox + c * oz, torch.ones_like(x)], -1)
                hom = pt @ p2.t()
                d = hom[..., 2].clamp(min=0.1)
                us.append(hom[..., 0] / d)
                vs.append(hom[..., 1] / d)
    u, v = torch.stack(us, -1), torch.stack(vs, -1)
    x1, x2, y1, y2 = u.min(-1).values, u.max(-1).values, v.min(-1).values, v.max(-1).values
    return torch.stack([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1], -1).float()


def bev_move(b3: torch.Tensor, mirror: bool, a: float, sx: float, sz: float) -> torch.Tensor:
    """One rigid bird's-eye-view transform of [..., 8] boxes: optional mirror
    x -> -x, theta -> pi - theta, rotation by a about the camera y axis
    (x' = c x + s z, z' = -s x + c z, theta' = theta + a), shift by (sx, sz)."""
    ca, sa = math.cos(a), math.sin(a)
    b = b3.double()
    x, z, th = b[..., 0], b[..., 2], b[..., 6]
    b = b.clone()
    if mirror:
        x, th = -x, math.pi - th
    b[..., 0] = ca * x + sa * z + sx
    b[..., 2] = -sa * x + ca * z + sz
    b[..., 6] = wrap_angle(th + a)
    return b.float()


def rigid(t: T, mirror: bool, a: float, sx: float, sz: float, p2: torch.Tensor = None) -> T:
    """A copy of the frame with every row (detections and tracklet histories
    alike) moved by ``bev_move``, 2D boxes re-projected with ``p2`` (default:
    the frame's own camera)."""
    c = object.__new__(T)
    c.__dict__.update(t.__dict__)
    c.det3, c.trk3 = bev_move(t.det3, mirror, a, sx, sz), bev_move(t.trk3, mirror, a, sx, sz)
    p2 = t.p2 if p2 is None else p2
    c.det2, c.trk2 = project_2d(c.det3, p2), project_2d(c.trk3, p2)
    return c


def augment(t: T, gen: torch.Generator, p: float, shift: float = 4.0) -> T:
    """With probability p, one rigid transform of the whole frame (``rigid``):
    mirror with p = 0.5, rotation by U(+-10 deg), shift of x and z by
    U(+-shift m)."""
    u = torch.rand(5, generator=gen, dtype=torch.float64)   # always 5 draws: the stream does not branch
    if p <= 0 or float(u[0]) >= p:
        return t
    return rigid(t, float(u[1]) < 0.5, (2 * float(u[2]) - 1) * math.radians(10.0),
                 (2 * float(u[3]) - 1) * shift, (2 * float(u[4]) - 1) * shift)


def centre(det3: torch.Tensor, trk3: torch.Tensor, lens: torch.Tensor) -> torch.Tensor:
    """Mean bird's-eye-view position (x, z) of detections and tracklets' last boxes."""
    rows = [det3[:, [0, 2]]]
    if lens.numel():
        rows.append(trk3[torch.arange(lens.shape[0]), lens - 1][:, [0, 2]])
    pts = torch.cat(rows)
    return pts.mean(0) if pts.shape[0] else torch.zeros(2)


def crowd(t: T, pool: List[T], gen: torch.Generator, p: float, guests: int, spread: float) -> T:
    """Augmentation: with probability p the frame also holds the objects of
    1..guests other training frames (their detections, labels and
    tracklets, ids kept apart), each moved rigidly (mirror, any rotation)
    so that its centre lies within U(+-spread m) of this frame's. Training
    tracklets are the ground truth's only, so the GNN otherwise rarely sees
    the dense graphs of a crowd, or of a tracker whose failed matches have
    started extra tracklets, and its sum aggregation grows with the number
    of gated neighbours (weights/README.md, "Pedestrian: crowds")."""
    if p <= 0:
        return t   # no draws: the random stream of a run without it is unchanged
    u = float(torch.rand(1, generator=gen, dtype=torch.float64))
    n = int(torch.randint(1, guests + 1, (1,), generator=gen))
    draws = torch.rand(n, 5, generator=gen, dtype=torch.float64)
    picks = torch.randint(len(pool), (n,), generator=gen).tolist()
    if u >= p or t.det3.shape[0] + t.len.numel() == 0:
        return t
    c = object.__new__(T)
    c.__dict__.update(t.__dict__)
    here = centre(t.det3, t.trk3, t.len)
    for d, k in zip(draws, picks):
        g = pool[k]
        if g.det3.shape[0] + g.len.numel() == 0:
            continue
        mirror, a = float(d[0]) < 0.5, (2 * float(d[1]) - 1) * math.pi
        turned = centre(bev_move(g.det3, mirror, a, 0.0, 0.0), bev_move(g.trk3, mirror, a, 0.0, 0.0), g.len)
        shift = here + (2 * d[2:4].float() - 1) * spread - turned
        # the guest's rows are seen through this frame's camera
        moved = rigid(g, mirror, a, float(shift[0]), float(shift[1]), t.p2)
        ids = [c.gid, c.tgid, torch.zeros(1, dtype=torch.int64)]
        off = 1 + int(max(int(x.max()) for x in ids if x.numel()))
        c.det3, c.det2 = torch.cat([c.det3, moved.det3]), torch.cat([c.det2, moved.det2])
        c.trk3, c.trk2 = torch.cat([c.trk3, moved.trk3]), torch.cat([c.trk2, moved.trk2])
        c.len = torch.cat([c.len, g.len])
        c.label = torch.cat([c.label, g.label])
        c.gid = torch.cat([c.gid, torch.where(g.gid >= 0, g.gid + off, g.gid)])
        c.tgid = torch.cat([c.tgid, torch.where(g.tgid >= 0, g.tgid + off, g.tgid)])
        c.tau = min(c.tau, g.tau)
    return c


def set_norm(model: M.AutoSelectMOT, frames: List[D.Frame]):
    b3 = np.concatenate([f.det3 for f in frames])
    b2 = np.concatenate([f.det2 for f in frames])
    with torch.no_grad():
        model.norm.box3d.mean.copy_(torch.tensor(b3.mean(0), dtype=torch.float32))
        model.norm.box3d.std.copy_(torch.tensor(b3.std(0), dtype=torch.float32))
        model.norm.box2d.mean.copy_(torch.tensor(b2.mean(0), dtype=torch.float32))
        model.norm.box2d.std.copy_(torch.tensor(b2.std(0), dtype=torch.float32))
        model.norm.image.mean.copy_(torch.tensor(IMAGENET_MEAN))
        model.norm.image.std.copy_(torch.tensor(IMAGENET_STD))


def lstm_feats(branch: M.MotionBranch, rows: torch.Tensor, lens: torch.Tensor) -> torch.Tensor:
    """rows [M, H, in] normalised; tracklets grouped by length."""
    m = rows.shape[0]
    out = torch.zeros(m, branch.width)
    for t in range(1, rows.shape[1] + 1):
        idx = torch.nonzero(lens == t).reshape(-1)
        if idx.numel() == 0:
            continue
        _, (h, _) = branch.lstm(rows[idx, :t])
        out = out.index_copy(0, idx, h[-1])
    return out


def batch_forward(model: M.AutoSelectMOT, batch: List[T], gate: float, det_keep: List[torch.Tensor] = None):
    """Returns dict with per-frame selection outputs and per-layer GNN outputs."""
    trk3 = torch.cat([b.trk3 for b in batch])
    trk2 = torch.cat([b.trk2 for b in batch])
    lens = torch.cat([b.len for b in batch])
    det3 = torch.cat([b.det3 for b in batch])
    det2 = torch.cat([b.det2 for b in batch])
    tf = torch.zeros(0, 8)
    nrm = model.norm
    ft = torch.cat([lstm_feats(model.motion3d, nrm.box3d(trk3), lens),
                    lstm_feats(model.motion2d, nrm.box2d(trk2), lens)], 1)
    fd = torch.cat([model.motion3d.mlp(nrm.box3d(det3)), model.motion2d.mlp(nrm.box2d(det2))], 1)
    mt = [b.len.shape[0] for b in batch]
    nd = [b.det3.shape[0] for b in batch]
    ot = np.concatenate([[0], np.cumsum(mt)]).astype(int)
    od = np.concatenate([[0], np.cumsum(nd)]).astype(int)
    out = {"ft": ft, "fd": fd, "ot": ot, "od": od}
    heads = model.select if hasattr(model, "select") else None
    if hasattr(heads, "frame"):
        taus = []
        for k in range(len(batch)):
            allf = fd[od[k]:od[k + 1]] if batch[k].blind else torch.cat([ft[ot[k]:ot[k + 1]], fd[od[k]:od[k + 1]]])
            g = allf.max(0).values if allf.shape[0] else torch.zeros(ft.shape[1])
            taus.append(model.select.frame(g.unsqueeze(0)).reshape(1))
        out["tau"] = torch.cat(taus)
    if hasattr(heads, "instance"):
        gs = []
        for k in range(len(batch)):
            f_d = fd[od[k]:od[k + 1]]
            tmax = ft[ot[k]:ot[k + 1]].max(0).values if ot[k + 1] > ot[k] and not batch[k].blind else None
            if model.cfg.instance_concat:
                second = tmax if tmax is not None else torch.zeros(ft.shape[1])
                f_d = torch.cat([f_d, second.unsqueeze(0).expand(f_d.shape[0], -1)], 1)
            elif tmax is not None:
                f_d = torch.maximum(f_d, tmax.unsqueeze(0))
            gs.append(f_d)
        g = torch.cat(gs)
        out["lambda_logit"] = model.select.instance(g).reshape(-1) if g.shape[0] else torch.zeros(0)
    # block-diagonal edge mask, BEV gate on the last tracklet box
    m, n = ft.shape[0], fd.shape[0]
    fid_t = torch.repeat_interleave(torch.arange(len(batch)), torch.tensor(mt, dtype=torch.int64))
    fid_d = torch.repeat_interleave(torch.arange(len(batch)), torch.tensor(nd, dtype=torch.int64))
    last = trk3[torch.arange(m), lens - 1] if m else torch.zeros(0, 8)
    dx = last[:, 0:1] - det3[:, 0].unsqueeze(0)
    dz = last[:, 2:3] - det3[:, 2].unsqueeze(0)
    edge = (fid_t.unsqueeze(1) == fid_d.unsqueeze(0)) & (torch.sqrt(dx * dx + dz * dz) <= gate)
    if det_keep is not None:
        edge = edge & torch.cat(det_keep).unsqueeze(0)
    out["edge"] = edge
    out["fid_t"], out["fid_d"] = fid_t, fid_d
    a = edge.float()
    ht, hd = ft, fd
    geo = M.geometry(trk3, lens, det3) if model.gnn.uses_geo else None
    layers = []
    for layer, emlp, with_geo in zip(model.gnn.layers, model.gnn.edges, model.gnn.edge_geo):
        lin_s = getattr(layer, "self")
        wt, wd = layer.neighbor(ht), layer.neighbor(hd)            # W h (no bias)
        msg_t = a @ wd - a.sum(1, keepdim=True) * wt               # sum_j A_ij W(h_j - h_i)
        msg_d = a.t() @ wt - a.sum(0).unsqueeze(1) * wd            # sum_i A_ij W(h_i - h_j)
        ht = F.relu(lin_s(ht) + msg_t)
        hd = F.relu(lin_s(hd) + msg_d)
        l0, l2 = emlp[0], emlp[2]
        w_h = l0.weight[:, :ht.shape[1]]
        e = (ht @ w_h.t()).unsqueeze(1) - (hd @ w_h.t()).unsqueeze(0) + l0.bias
        if with_geo:
            e = e + geo @ l0.weight[:, ht.shape[1]:].t()
        e = F.relu(e)
        z = (e @ l2.weight.t()).squeeze(2) + l2.bias               # [M, N] logits
        a = torch.sigmoid(z) * edge.float()
        layers.append((ht, hd, z))
    out["layers"] = layers
    return out


def triplet(ht, hd, same, frame_mask, margin=1.0):
    """same [M, N] bool positives; frame_mask [M, N] pairs in the same frame."""
    if ht.shape[0] == 0 or hd.shape[0] == 0:
        return ht.sum() * 0
    d = torch.cdist(ht, hd) if False else torch.sqrt(((ht.unsqueeze(1) - hd.unsqueeze(0)) ** 2).sum(2) + 1e-9)
    neg = frame_mask & ~same
    big = torch.full_like(d, 1e9)
    losses = []
    for dim in (1, 0):  # tracklet anchors, then detection anchors
        has_pos = same.any(dim)
        has_neg = neg.any(dim)
        ok = has_pos & has_neg
        if not bool(ok.any()):
            continue
        dpos = torch.where(same, d, -big).max(dim).values
        dneg = torch.where(neg, d, big).min(dim).values
        losses.append(F.relu(dpos - dneg + margin)[ok])
    if not losses:
        return ht.sum() * 0
    return torch.cat(losses).mean()


def batch_loss(model, batch: List[T], gate: float):
    out = batch_forward(model, batch, gate)
    heads = model.select if hasattr(model, "select") else None
    terms = {}
    if hasattr(heads, "frame"):
        keep = torch.tensor([b.det3.shape[0] > 0 for b in batch])
        target = torch.tensor([b.tau for b in batch], dtype=torch.float32)
        if bool(keep.any()):
            terms["tau"] = ((out["tau"][keep] - target[keep]) ** 2).mean()
    if hasattr(heads, "instance"):
        lab = torch.cat([b.label for b in batch])
        ok = lab >= 0
        if bool(ok.any()):
            terms["lambda"] = F.binary_cross_entropy_with_logits(out["lambda_logit"][ok], lab[ok].float())
    tg = torch.cat([b.tgid for b in batch])
    dg = torch.cat([b.gid for b in batch])
    same = (tg.unsqueeze(1) == dg.unsqueeze(0)) & (tg.unsqueeze(1) >= 0) & \
        (out["fid_t"].unsqueeze(1) == out["fid_d"].unsqueeze(0))
    frame_mask = out["fid_t"].unsqueeze(1) == out["fid_d"].unsqueeze(0)
    edge = out["edge"]
    aff, tri = 0.0, 0.0
    for ht, hd, z in out["layers"]:
        if bool(edge.any()):
            aff = aff + F.binary_cross_entropy_with_logits(z[edge], same[edge].float())
        tri = tri + triplet(ht, hd, same, frame_mask)
    terms["affinity"] = aff if torch.is_tensor(aff) else torch.zeros(())
    terms["triplet"] = tri if torch.is_tensor(tri) else torch.zeros(())
    return sum(terms.values()), {k: float(v.detach()) for k, v in terms.items()}


# --------------------------------------------------------------------------
# metadata / writing
# --------------------------------------------------------------------------

def metadata(cls: str, selection: str, tr: Dict, geo: bool) -> Dict[str, str]:
    v2 = geo or tr.get("selection_gates", "all") != "all" or tr.get("report_score", "detection") != "detection"
    md = {"format": "autoselect-mot", "version": "2" if v2 else "1", "class": cls, "selection": selection}
    for k in INT_KEYS:
        md[k] = str(int(tr[k]))
    for k in ("lambda_threshold", "score_threshold", "edge_gate_m", "affinity_threshold"):
        md[k] = repr(float(tr[k]))
    for k in STRING_KEYS:
        if k in tr:
            md[k] = tr[k]
    return md


def parse_setting(key: str, value: str):
    if key in STRING_KEYS:
        return value
    return int(value) if key in INT_KEYS else float(value)


def selection_state_dict(model: M.AutoSelectMOT, selection: str) -> Dict[str, torch.Tensor]:
    """The trained tensors of one selection's file: the other heads dropped."""
    return {k: v for k, v in model.state_dict().items()
            if not k.startswith("select.") or k.startswith(f"select.{selection}.")}


def write(sd: Dict[str, torch.Tensor], path: str, md: Dict[str, str]):
    import export as E
    sd = E.clean_state_dict(sd)
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    stwrite.save(sd, path, md)
    stwrite.check_roundtrip(sd, path, md)


# --------------------------------------------------------------------------

def batches(data: List[T], order: List[int], size: int):
    for s in range(0, len(order), size):
        yield [data[i] for i in order[s:s + size]]


def validation_loss(model: M.AutoSelectMOT, val: List[T], size: int) -> float:
    """Mean batch loss on the inner validation frames (no augmentation)."""
    total, count = 0.0, 0
    with torch.no_grad():
        for batch in batches(val, list(range(len(val))), size):
            loss, _ = batch_loss(model, batch, TRAIN_GATE_M)
            total += float(loss)
            count += 1
    return total / max(1, count)


def train(cls: str, heads: List[str], seed: int, epochs: int, args, tr: Dict, log=print) -> M.AutoSelectMOT:
    """Trains on the inner training part of the sequences ``args.fit``;
    returns the model at the epoch with the lowest inner validation loss."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    frames = D.load(cls, args.fit.split(","), tr["history"], TRAIN_MAX_AGE, bool(args.fp_tracklets))
    for other in [c for c in args.pool.split(",") if c and c != cls]:
        # pooled training: another class's frames (its own detections, labels and tracklets) as well
        frames = frames + D.load(other, args.fit.split(","), tr["history"], TRAIN_MAX_AGE, bool(args.fp_tracklets))
    frames = [f for f in frames if len(f.det3) + len(f.trk_len) > 0]
    fit, val = D.inner_split(frames, tr["history"])
    if args.max_frames:
        fit, val = fit[:args.max_frames], val[:args.max_frames]
    model = make_model(heads, args, tr)
    set_norm(model, fit)
    data = [T(f) for f in fit]
    val_data = [T(f) for f in val]
    log(f"{len(data)} training frames, {len(val_data)} inner validation frames")
    params = [p for n, p in model.named_parameters() if not n.startswith("norm.")]
    opt = torch.optim.Adam(params, lr=args.lr)
    steps_per_epoch = (len(data) + args.batch - 1) // args.batch
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs * steps_per_epoch))
    gen = torch.Generator().manual_seed(seed)
    best = (float("inf"), 0, None)
    t0 = time.time()
    def augmented(t: T) -> T:
        t = crowd(t, data, gen, args.crowd, args.crowd_guests, args.crowd_spread)
        t = truncate(augment(t, gen, args.augment, args.shift), gen, args.truncate)
        return blind(t, gen, args.sel_blind)

    for ep in range(epochs):
        model.train()
        perm = torch.randperm(len(data), generator=gen).tolist()
        agg: Dict[str, float] = {}
        for batch in batches(data, perm, args.batch):
            batch = [augmented(t) for t in batch]   # frame by frame: the random stream's order
            loss, terms = batch_loss(model, batch, TRAIN_GATE_M)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 5.0)
            opt.step()
            sched.step()
            for k, v in terms.items():
                agg[k] = agg.get(k, 0.0) + v / steps_per_epoch
        model.eval()
        vl = validation_loss(model, val_data, args.batch)
        if vl < best[0]:
            best = (vl, ep + 1, {k: v.clone() for k, v in model.state_dict().items()})
        log(f"epoch {ep + 1}/{epochs} " + " ".join(f"{k} {v:.4f}" for k, v in sorted(agg.items())) +
            f"  val {vl:.4f}  ({time.time() - t0:.0f} s)")
    model.load_state_dict(best[2])
    log(f"kept epoch {best[1]} (inner validation loss {best[0]:.4f})")
    model.eval()
    return model


def selfcheck(model: M.AutoSelectMOT, frames: List[D.Frame], gate: float) -> float:
    """Max abs difference between batch_forward and the reference forward
    (``python tools/train/train.py --selfcheck W`` runs it on hold-out frames)."""
    worst = 0.0
    with torch.no_grad():
        for fr in frames:
            t = T(fr)
            inp = {"trk.box3d": t.trk3, "trk.box2d": t.trk2, "trk.len": t.len, "det.box3d": t.det3,
                   "det.box2d": t.det2}
            ref = model(inp)
            keep = ref["out.keep"].bool()
            in_graph = None if model.tracker.selection_gates == "births" else [keep]
            out = batch_forward(model, [t], gate, in_graph)
            worst = max(worst, float((out["ft"] - ref["out.trk.feat"]).abs().max()) if out["ft"].numel() else 0)
            worst = max(worst, float((out["fd"] - ref["out.det.feat"]).abs().max()) if out["fd"].numel() else 0)
            if "tau" in out:
                worst = max(worst, float((out["tau"] - ref["out.tau"]).abs().max()))
            if "lambda_logit" in out and out["lambda_logit"].numel():
                worst = max(worst, float((torch.sigmoid(out["lambda_logit"]) - ref["out.lambda"]).abs().max()))
            a = torch.sigmoid(out["layers"][-1][2]) * out["edge"].float()
            if a.numel():
                worst = max(worst, float((a - ref["out.affinity"]).abs().max()))
    return worst


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--class", dest="cls", default="Car")
    ap.add_argument("--heads", default="frame,instance", help="selection heads trained together")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--fit", default=",".join(D.FIT), help="training sequences (cross-validation fold)")
    ap.add_argument("--truncate", type=float, default=0.3, help="probability of truncating a tracklet's history")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--lstm", type=int, default=32)
    ap.add_argument("--gnn", type=int, default=64)
    ap.add_argument("--edge", type=int, default=32)
    ap.add_argument("--layers", type=int, default=3)
    ap.add_argument("--augment", type=float, default=0.8, help="probability of the rigid BEV transform of a frame")
    ap.add_argument("--shift", type=float, default=4.0, help="half-range of the augmentation's x / z shift, metres")
    ap.add_argument("--geo", type=int, default=1, help="geometric edge features g_ij (contract v2)")
    ap.add_argument("--edge-geo-only", type=int, default=0,
                    help="edge MLPs see only g_ij (their h_i - h_j weights held at zero); needs --geo 1")
    ap.add_argument("--no-messages", type=int, default=0,
                    help="GNN without message passing (every neighbor Linear held at zero)")
    ap.add_argument("--instance-concat", type=int, default=0,
                    help="instance head input [f_j ; max_i f_i] (2D) instead of max(f_j, max_i f_i)")
    ap.add_argument("--fp-tracklets", type=int, default=0,
                    help="every FP detection of the previous frame is also a length-1 tracklet matching nothing")
    ap.add_argument("--sel-blind", type=float, default=0.0,
                    help="probability that a training frame's selection heads see no tracklet")
    ap.add_argument("--crowd", type=float, default=0.0,
                    help="probability that a training frame also holds other training frames' objects")
    ap.add_argument("--crowd-guests", type=int, default=1, help="most other frames merged into one (--crowd)")
    ap.add_argument("--crowd-spread", type=float, default=3.0,
                    help="half-range (m) of the offset between the frame's centre and each guest's (--crowd)")
    ap.add_argument("--pool", default="", help="comma-separated other classes whose frames are trained on too")
    ap.add_argument("--max-frames", type=int, default=0, help="debug: train on the first K frames only")
    ap.add_argument("--meta", action="append", default=[], help="key=value overriding a tracker setting")
    ap.add_argument("--out-dir", help="writes <class>_{frame,instance,none}.safetensors here")
    ap.add_argument("--selfcheck", metavar="W", help="compare the training forward with the reference on W and exit")
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    if args.selfcheck:
        model = M.load_contract_file(args.selfcheck)
        frames = D.load(args.cls, D.HELDOUT[:1], model.tracker.history)
        print(f"max abs difference {selfcheck(model, frames, model.tracker.edge_gate_m):.3g}")
        return
    if not args.out_dir:
        ap.error("--out-dir is required")
    heads = [h for h in args.heads.split(",") if h]
    assert all(h in ("frame", "instance") for h in heads), heads
    overrides = dict(kv.split("=", 1) for kv in args.meta)
    t0 = time.time()
    model = train(args.cls, heads, args.seed, args.epochs, args, tracker_settings(args.cls, "none"))
    import tune
    os.makedirs(args.out_dir, exist_ok=True)
    for sel in heads + ["none"]:
        tr = tracker_settings(args.cls, sel)
        tr.update({k: parse_setting(k, v) for k, v in overrides.items()})
        # frame-level calibration (tools/train/tune.py): tau' = tau + tau_offset
        sd = tune.with_tau_offset(selection_state_dict(model, sel), float(tr.get("tau_offset", 0.0)))
        path = os.path.join(args.out_dir, f"{args.cls.lower()}_{sel}.safetensors")
        write(sd, path, metadata(args.cls, sel, tr, bool(args.geo)))
        print(f"wrote {path} ({os.path.getsize(path)} bytes) after {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
