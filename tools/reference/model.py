"""PyTorch reference of the AutoSelect / GNN3DMOT model contract.

Written from ../shared/spec/MODEL.md (the model contract). The module tree
is laid out so that ``state_dict()`` names are exactly the contract's tensor
names. Everything runs in eval mode on CPU in float32.

Decisions where the contract is silent are listed in README.md next to this
file; the comments below point at them as [D#].
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch
from torch import nn
import torch.nn.functional as F

BRANCH_ORDER = ("motion3d", "appearance3d", "motion2d", "appearance2d")
BN_EPS = 1e-5
GEO_WIDTH = 10                       # g_ij, MODEL.md section 5 (v2)
SELECTION_GATES = ("all", "births")  # MODEL.md section 6 (v2)
REPORT_SCORES = ("detection", "lambda")
V2_KEYS = ("selection_gates", "report_score")   # metadata keys a version-1 file may not have
PI32 = torch.tensor(math.pi, dtype=torch.float32)
TWO_PI32 = torch.tensor(2 * math.pi, dtype=torch.float32)


# --------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------

@dataclass
class MotionCfg:
    hidden: int                 # LSTM hidden size = branch width
    mlp_hidden: int             # detection MLP hidden width
    num_layers: int = 2


@dataclass
class PointNetCfg:
    widths: Sequence[int]       # output widths of point.0..point.3 (input is 4)
    head_hidden: int
    out: int


@dataclass
class ResNetCfg:
    stem: int                   # conv1 / bn1 output channels
    widths: Sequence[int]       # layer1..layer4 channels
    blocks: Sequence[int]       # BasicBlocks per stage
    out: int                    # appearance2d.fc output = branch width


@dataclass
class ModelCfg:
    motion3d: Optional[MotionCfg] = None
    appearance3d: Optional[PointNetCfg] = None
    motion2d: Optional[MotionCfg] = None
    appearance2d: Optional[ResNetCfg] = None
    selection: str = "frame"            # frame | instance | none
    select_hidden: Sequence[int] = (32, 8)
    instance_concat: bool = False        # instance head input 2D = [f_j ; max_i f_i]
    gnn_widths: Sequence[int] = ()       # widths after each GNN layer (L entries)
    edge_hidden: Sequence[int] = ()      # hidden width of each edge MLP (L entries)
    edge_geo: Sequence[bool] = ()        # (v2) per layer: edge MLP also takes g_ij; () = none


@dataclass
class TrackerCfg:
    history: int = 5
    lambda_threshold: float = 0.1
    score_threshold: Optional[float] = None
    edge_gate_m: Optional[float] = None
    affinity_threshold: float = 0.5
    min_hits: int = 3
    max_age: int = 2
    crop_size: int = 32
    num_points: int = 32
    selection_gates: str = "all"         # (v2) all | births
    report_score: str = "detection"      # (v2) detection | lambda

    @staticmethod
    def from_metadata(md: Dict[str, str]) -> "TrackerCfg":
        def opt(k):
            return float(md[k]) if k in md else None

        def choice(k, allowed):
            v = md.get(k, allowed[0])
            assert v in allowed, f"metadata {k}={v!r}: expected one of {allowed}"
            return v
        return TrackerCfg(
            history=int(md.get("history", "5")),
            lambda_threshold=float(md.get("lambda_threshold", "0.1")),
            score_threshold=opt("score_threshold"),
            edge_gate_m=opt("edge_gate_m"),
            affinity_threshold=float(md.get("affinity_threshold", "0.5")),
            min_hits=int(md.get("min_hits", "3")),
            max_age=int(md.get("max_age", "2")),
            crop_size=int(md.get("crop_size", "32")),
            num_points=int(md.get("num_points", "32")),
            selection_gates=choice("selection_gates", SELECTION_GATES),
            report_score=choice("report_score", REPORT_SCORES),
        )


def wrap_theta(theta: torch.Tensor) -> torch.Tensor:
    """MODEL.md section 2 in f32: |theta| > pi (f32 pi) becomes
    theta - 2 pi k, k = theta / (2 pi) rounded half away from zero (as
    Rust's f32::round), a multiplication then a subtraction; values inside
    are returned bit for bit."""
    q = theta / TWO_PI32
    k = torch.round(q)                      # half to even; fix the exact halves
    half = (q - torch.trunc(q)).abs() == 0.5
    k = torch.where(half, torch.trunc(q) + torch.sign(q), k)
    return torch.where(theta.abs() > PI32, theta - TWO_PI32 * k, theta)


def wrap_boxes(inp: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
    """The inputs with theta (column 6) of trk.box3d and det.box3d wrapped."""
    out = dict(inp)
    for key in ("trk.box3d", "det.box3d"):
        b = inp[key].clone()
        b[..., 6] = wrap_theta(b[..., 6])
        out[key] = b
    return out


def geometry(trk_box3d, lens, det_box3d) -> torch.Tensor:
    """g_ij of MODEL.md section 5 for every pair, [M, N, 10], f32, from raw
    (wrapped) boxes; only rows T_i - 1 and T_i - 2 (when T_i >= 2) are read."""
    m, n = trk_box3d.shape[0], det_box3d.shape[0]
    if m == 0 or n == 0:
        return torch.zeros(m, n, GEO_WIDTH)
    ar = torch.arange(m)
    idx = (lens - 1).long()
    last = trk_box3d[ar, idx]                                   # L
    prev = trk_box3d[ar, (idx - 1).clamp(min=0)]                # Q (row 0 = L when T_i = 1)
    has_prev = (idx >= 1).unsqueeze(1)
    px = torch.where(has_prev, 2 * last[:, 0:1] - prev[:, 0:1], last[:, 0:1])   # [M, 1]
    pz = torch.where(has_prev, 2 * last[:, 2:3] - prev[:, 2:3], last[:, 2:3])
    d = det_box3d.unsqueeze(0)                                  # [1, N, 8]
    dx, dz = d[..., 0] - last[:, 0:1], d[..., 2] - last[:, 2:3]   # [M, N]
    qx, qz = d[..., 0] - px, d[..., 2] - pz
    cols = [dx / 2, dz / 2, torch.sqrt(dx * dx + dz * dz) / 2,
            qx / 2, qz / 2, torch.sqrt(qx * qx + qz * qz) / 2,
            d[..., 3] - last[:, 3:4], d[..., 4] - last[:, 4:5], d[..., 5] - last[:, 5:6],
            1 - torch.cos(2 * (d[..., 6] - last[:, 6:7]))]
    return torch.stack(cols, 2)


# --------------------------------------------------------------------------
# modules
# --------------------------------------------------------------------------

class Norm(nn.Module):
    def __init__(self, n: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(n))
        self.register_buffer("std", torch.ones(n))

    def forward(self, x):
        return (x - self.mean) / self.std


class NormSet(nn.Module):
    def __init__(self):
        super().__init__()
        self.box3d = Norm(8)
        self.box2d = Norm(4)
        self.image = Norm(3)

    def image_norm(self, crops):  # [B, 3, S, S]
        return (crops - self.image.mean.view(1, 3, 1, 1)) / self.image.std.view(1, 3, 1, 1)


class MotionBranch(nn.Module):
    """Tracklet: nn.LSTM over the first T_i rows; detection: 2-layer MLP."""

    def __init__(self, in_dim: int, cfg: MotionCfg):
        super().__init__()
        self.lstm = nn.LSTM(in_dim, cfg.hidden, num_layers=cfg.num_layers, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(in_dim, cfg.mlp_hidden), nn.ReLU(),
                                 nn.Linear(cfg.mlp_hidden, cfg.hidden))
        self.width = cfg.hidden

    def tracklets(self, boxes_norm_rows: List[torch.Tensor]) -> torch.Tensor:
        # [D3] each tracklet runs alone over exactly its T_i valid rows,
        # zero initial state; feature = h_n of the top layer.
        feats = []
        for rows in boxes_norm_rows:
            _, (h_n, _) = self.lstm(rows.unsqueeze(0))
            feats.append(h_n[-1, 0])
        if not feats:
            return torch.zeros(0, self.width)
        return torch.stack(feats, 0)

    def detections(self, boxes_norm: torch.Tensor) -> torch.Tensor:
        if boxes_norm.shape[0] == 0:
            return torch.zeros(0, self.width)
        return self.mlp(boxes_norm)


class PointLayer(nn.Module):
    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = nn.Conv1d(cin, cout, kernel_size=1, bias=True)
        self.bn = nn.BatchNorm1d(cout, eps=BN_EPS)

    def forward(self, x):
        return F.relu(self.bn(self.conv(x)))


class PointNet(nn.Module):
    def __init__(self, cfg: PointNetCfg):
        super().__init__()
        chans = [4] + list(cfg.widths)
        self.point = nn.ModuleList([PointLayer(chans[k], chans[k + 1]) for k in range(len(cfg.widths))])
        self.head = nn.Sequential(nn.Linear(chans[-1], cfg.head_hidden),
                                  nn.BatchNorm1d(cfg.head_hidden, eps=BN_EPS), nn.ReLU(),
                                  nn.Linear(cfg.head_hidden, cfg.out))
        self.width = cfg.out

    def forward(self, points):  # [B, P, 4] raw (not normalised)
        if points.shape[0] == 0:
            return torch.zeros(0, self.width)
        x = points.transpose(1, 2)  # [B, 4, P]  [D4]
        for layer in self.point:
            x = layer(x)
        x = x.max(dim=2).values
        return self.head(x)


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout, eps=BN_EPS)
        self.relu = nn.ReLU()
        self.conv2 = nn.Conv2d(cout, cout, 3, stride=1, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout, eps=BN_EPS)
        if stride != 1 or cin != cout:  # torchvision's rule
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride, bias=False),
                                            nn.BatchNorm2d(cout, eps=BN_EPS))
        else:
            self.downsample = None

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNetBackbone(nn.Module):
    """torchvision ResNet (BasicBlock) without fc; any widths / block counts."""

    def __init__(self, cfg: ResNetCfg):
        super().__init__()
        self.conv1 = nn.Conv2d(3, cfg.stem, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(cfg.stem, eps=BN_EPS)
        self.relu = nn.ReLU()
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        cin = cfg.stem
        for s, (w, nb) in enumerate(zip(cfg.widths, cfg.blocks)):
            blocks = []
            for b in range(nb):
                stride = 2 if (s > 0 and b == 0) else 1
                blocks.append(BasicBlock(cin, w, stride))
                cin = w
            setattr(self, f"layer{s + 1}", nn.Sequential(*blocks))
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.out_channels = cin

    def forward(self, x):
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return torch.flatten(self.avgpool(x), 1)


class Appearance2d(nn.Module):
    def __init__(self, cfg: ResNetCfg):
        super().__init__()
        self.backbone = ResNetBackbone(cfg)
        self.fc = nn.Linear(self.backbone.out_channels, cfg.out)
        self.width = cfg.out

    def forward(self, crops_norm):  # [B, 3, S, S], already normalised
        if crops_norm.shape[0] == 0:
            return torch.zeros(0, self.width)
        return self.fc(self.backbone(crops_norm))


def _mlp(dims: Sequence[int]) -> nn.Sequential:
    mods = []
    for k in range(len(dims) - 1):
        mods.append(nn.Linear(dims[k], dims[k + 1]))
        if k < len(dims) - 2:
            mods.append(nn.ReLU())
    return nn.Sequential(*mods)


class Select(nn.Module):
    def __init__(self, cfg: ModelCfg, d: int):
        super().__init__()
        if cfg.selection == "frame":
            self.frame = _mlp([d] + list(cfg.select_hidden) + [1])
        elif cfg.selection == "instance":
            din = 2 * d if cfg.instance_concat else d
            self.instance = _mlp([din] + list(cfg.select_hidden) + [1])


class GNNLayer(nn.Module):
    def __init__(self, din: int, dout: int):
        super().__init__()
        # attribute named "self" so that the tensor names are gnn.layers.{l}.self.*
        setattr(self, "self", nn.Linear(din, dout, bias=True))
        self.neighbor = nn.Linear(din, dout, bias=False)


class GNN(nn.Module):
    def __init__(self, d: int, widths: Sequence[int], edge_hidden: Sequence[int],
                 edge_geo: Sequence[bool] = ()):
        super().__init__()
        assert len(widths) == len(edge_hidden) and len(widths) >= 1
        geo = list(edge_geo) or [False] * len(widths)
        assert len(geo) == len(widths)
        dims = [d] + list(widths)
        self.layers = nn.ModuleList([GNNLayer(dims[l], dims[l + 1]) for l in range(len(widths))])
        self.edges = nn.ModuleList([nn.Sequential(
            nn.Linear(dims[l + 1] + (GEO_WIDTH if geo[l] else 0), edge_hidden[l]), nn.ReLU(),
            nn.Linear(edge_hidden[l], 1)) for l in range(len(widths))])
        self.edge_geo = geo

    @property
    def uses_geo(self) -> bool:
        return any(self.edge_geo)

    def forward(self, ht, hd, edge_mask, geo=None):
        """ht [M, D], hd [N', D] (the graph's detections), edge_mask [M, N'] bool,
        geo [M, N', 10] (needed when a layer uses g_ij).

        Returns A^L on [M, N'] (0 on non-edges) and the last layer's edge
        logits (before the sigmoid; used by the fixture generator)."""
        m, n = ht.shape[0], hd.shape[0]
        a = edge_mask.to(ht.dtype)  # A^0 = 1 on edges
        z = torch.zeros(m, n)
        for layer, edge, with_geo in zip(self.layers, self.edges, self.edge_geo):
            self_lin = getattr(layer, "self")
            # [D8] neighbour message W (h_neighbour - h_self), summed with A^{l-1}
            diff = hd.unsqueeze(0) - ht.unsqueeze(1)          # [M, N', Din]  h_j - h_i
            msg = layer.neighbor(diff.reshape(m * n, -1)).reshape(m, n, -1) if m * n > 0 else \
                torch.zeros(m, n, self_lin.out_features)
            msg_t = (a.unsqueeze(2) * msg).sum(dim=1)         # tracklet i: sum_j A_ij W(h_j - h_i)
            msg_d = (a.unsqueeze(2) * (-msg)).sum(dim=0)      # detection j: sum_i A_ij W(h_i - h_j)
            ht_new = F.relu(self_lin(ht) + msg_t) if m > 0 else torch.zeros(0, self_lin.out_features)
            hd_new = F.relu(self_lin(hd) + msg_d) if n > 0 else torch.zeros(0, self_lin.out_features)
            ht, hd = ht_new, hd_new
            if m * n > 0:
                e = (ht.unsqueeze(1) - hd.unsqueeze(0)).reshape(m * n, -1)  # tracklet minus detection
                if with_geo:
                    e = torch.cat([e, geo.reshape(m * n, GEO_WIDTH)], 1)
                z = edge(e).reshape(m, n)
                a = torch.sigmoid(z) * edge_mask.to(ht.dtype)
            else:
                a = torch.zeros(m, n)
        return a, z


class AutoSelectMOT(nn.Module):
    def __init__(self, cfg: ModelCfg, tracker: TrackerCfg):
        super().__init__()
        self.cfg = cfg
        self.tracker = tracker
        self.norm = NormSet()
        d = 0
        if cfg.motion3d is not None:
            self.motion3d = MotionBranch(8, cfg.motion3d)
            d += cfg.motion3d.hidden
        if cfg.appearance3d is not None:
            self.appearance3d = PointNet(cfg.appearance3d)
            d += cfg.appearance3d.out
        if cfg.motion2d is not None:
            self.motion2d = MotionBranch(4, cfg.motion2d)
            d += cfg.motion2d.hidden
        if cfg.appearance2d is not None:
            self.appearance2d = Appearance2d(cfg.appearance2d)
            d += cfg.appearance2d.out
        assert d > 0, "at least one branch"
        self.feat_dim = d
        if cfg.selection in ("frame", "instance"):
            self.select = Select(cfg, d)
        else:
            assert cfg.selection == "none"
        self.gnn = GNN(d, cfg.gnn_widths, cfg.edge_hidden, cfg.edge_geo)
        assert tracker.report_score != "lambda" or cfg.selection == "instance", \
            "report_score=lambda needs selection=instance"
        self.debug: Dict[str, torch.Tensor] = {}   # intermediates of the last forward (not part of the contract)
        self.eval()

    def branches(self) -> List[str]:
        return [b for b in BRANCH_ORDER if hasattr(self, b)]

    # ------------------------------------------------------------------
    def uses_v2(self) -> bool:
        """Whether the model needs a version-2 file (MODEL.md section 1)."""
        return (self.gnn.uses_geo or self.tracker.selection_gates != "all"
                or self.tracker.report_score != "detection")

    def features(self, inp: Dict[str, torch.Tensor]):
        """Per-branch features and fused features of tracklets and detections."""
        inp = wrap_boxes(inp)
        lens = inp["trk.len"]
        m = lens.shape[0]
        lens_list = [int(v) for v in lens.tolist()]
        h = inp["trk.box3d"].shape[1]
        for t in lens_list:
            assert 1 <= t <= h, f"trk.len {t} outside 1..{h}"
        out = {}
        for b in self.branches():
            if b == "motion3d":
                rows = [self.norm.box3d(inp["trk.box3d"][i, :t]) for i, t in enumerate(lens_list)]
                ft = self.motion3d.tracklets(rows)
                fd = self.motion3d.detections(self.norm.box3d(inp["det.box3d"]))
            elif b == "motion2d":
                rows = [self.norm.box2d(inp["trk.box2d"][i, :t]) for i, t in enumerate(lens_list)]
                ft = self.motion2d.tracklets(rows)
                fd = self.motion2d.detections(self.norm.box2d(inp["det.box2d"]))
            elif b == "appearance3d":
                ft = self.appearance3d(inp["trk.points"])
                fd = self.appearance3d(inp["det.points"])
            else:
                ft = self.appearance2d(self.norm.image_norm(inp["trk.crop"]))
                fd = self.appearance2d(self.norm.image_norm(inp["det.crop"]))
            out[f"out.trk.{b}"] = ft
            out[f"out.det.{b}"] = fd
        names = self.branches()
        out["out.trk.feat"] = torch.cat([out[f"out.trk.{b}"] for b in names], 1)
        out["out.det.feat"] = torch.cat([out[f"out.det.{b}"] for b in names], 1)
        assert out["out.trk.feat"].shape == (m, self.feat_dim)
        return out

    def selection(self, ft, fd, scores):
        """Returns (keep bool [N], extra outputs dict)."""
        n = fd.shape[0]
        sel = self.cfg.selection
        extra = {}
        if sel == "frame":
            allf = torch.cat([ft, fd], 0)
            g = allf.max(dim=0).values if allf.shape[0] > 0 else torch.zeros(self.feat_dim)
            tau = self.select.frame(g.unsqueeze(0)).reshape(1)
            extra["out.tau"] = tau
            keep = scores >= tau
        elif sel == "instance":
            tmax = ft.max(dim=0).values if ft.shape[0] > 0 else None
            if self.cfg.instance_concat:
                second = tmax if tmax is not None else torch.zeros(self.feat_dim)
                g = torch.cat([fd, second.unsqueeze(0).expand(n, -1)], 1)
            else:
                g = fd if tmax is None else torch.maximum(fd, tmax.unsqueeze(0))
            z = self.select.instance(g).reshape(n) if n > 0 else torch.zeros(0)
            lam = torch.sigmoid(z)
            self.debug["lambda_logits"] = z
            extra["out.lambda"] = lam
            keep = lam > self.tracker.lambda_threshold
        else:
            thr = self.tracker.score_threshold
            keep = torch.ones(n, dtype=torch.bool) if thr is None else scores >= thr
        return keep, extra

    def gate(self, trk_box3d, lens, det_box3d):
        """Edge mask [M, N] from the BEV distance of the last tracklet box."""
        m, n = trk_box3d.shape[0], det_box3d.shape[0]
        if m == 0 or n == 0:
            return torch.zeros(m, n, dtype=torch.bool), torch.zeros(m, n)
        idx = (lens - 1).long()
        last = trk_box3d[torch.arange(m), idx]             # [M, 8] row T_i - 1
        dx = last[:, 0:1] - det_box3d[:, 0].unsqueeze(0)
        dz = last[:, 2:3] - det_box3d[:, 2].unsqueeze(0)
        dist = torch.sqrt(dx * dx + dz * dz)
        gate = self.tracker.edge_gate_m
        if gate is None:
            return torch.ones(m, n, dtype=torch.bool), dist
        return dist <= gate, dist

    @torch.no_grad()
    def forward(self, inp: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        out = self.features(inp)
        inp = wrap_boxes(inp)
        ft, fd = out["out.trk.feat"], out["out.det.feat"]
        m, n = ft.shape[0], fd.shape[0]
        scores = inp["det.box3d"][:, 7]
        keep, extra = self.selection(ft, fd, scores)
        out.update(extra)
        out["out.keep"] = keep.to(torch.int64)
        edge_all, _ = self.gate(inp["trk.box3d"], inp["trk.len"], inp["det.box3d"])
        # (v2) births gating: every detection is a graph node and can be matched
        in_graph = torch.ones(n, dtype=torch.bool) if self.tracker.selection_gates == "births" else keep
        graph_idx = torch.nonzero(in_graph, as_tuple=False).reshape(-1)
        edge_graph = edge_all[:, graph_idx]
        geo = None
        if self.gnn.uses_geo:
            geo_all = geometry(inp["trk.box3d"], inp["trk.len"], inp["det.box3d"])
            out["out.geo"] = geo_all
            geo = geo_all[:, graph_idx]
        a_graph, z_graph = self.gnn(ft, fd[graph_idx], edge_graph, geo)
        aff = torch.zeros(m, n)
        logits = torch.zeros(m, n)
        if graph_idx.numel() > 0 and m > 0:
            aff[:, graph_idx] = a_graph
            logits[:, graph_idx] = z_graph
        out["out.affinity"] = aff
        edges = torch.zeros(m, n, dtype=torch.bool)
        if graph_idx.numel() > 0 and m > 0:
            edges[:, graph_idx] = edge_graph
        out["out.match"] = match(aff, edges, self.tracker.affinity_threshold)
        self.debug["edges"] = edges
        self.debug["edge_logits"] = logits
        return out


def match(aff: torch.Tensor, edges: torch.Tensor, thr: float) -> torch.Tensor:
    """Hungarian over the full M x N affinity (zeros included), then accept
    only edges with A_ij >= thr. Returns [K, 2] int64 sorted by i."""
    from scipy.optimize import linear_sum_assignment
    m, n = aff.shape
    if m == 0 or n == 0:
        return torch.zeros(0, 2, dtype=torch.int64)
    a = aff.numpy().astype(np.float64)
    rows, cols = linear_sum_assignment(a, maximize=True)
    pairs = [(int(i), int(j)) for i, j in zip(rows, cols)
             if bool(edges[i, j]) and aff[i, j].item() >= np.float32(thr)]
    pairs.sort()
    if not pairs:
        return torch.zeros(0, 2, dtype=torch.int64)
    return torch.tensor(pairs, dtype=torch.int64)


# --------------------------------------------------------------------------
# building a module from a contract weights file (shape-driven)
# --------------------------------------------------------------------------

def _count(sd, fmt):
    k = 0
    while fmt.format(k) in sd:
        k += 1
    return k


def config_from_state_dict(sd: Dict[str, torch.Tensor], metadata: Dict[str, str]) -> ModelCfg:
    """Reads every width, block count and layer count from the tensor shapes."""
    cfg = ModelCfg(selection=metadata["selection"])
    for br, din in (("motion3d", 8), ("motion2d", 4)):
        if f"{br}.lstm.weight_ih_l0" in sd:
            assert sd[f"{br}.lstm.weight_ih_l0"].shape[1] == din, f"{br}.lstm.weight_ih_l0: input must be {din}"
            setattr(cfg, br, MotionCfg(hidden=sd[f"{br}.lstm.weight_hh_l0"].shape[1],
                                       mlp_hidden=sd[f"{br}.mlp.0.weight"].shape[0],
                                       num_layers=_count(sd, br + ".lstm.weight_ih_l{}")))
    if "appearance3d.head.0.weight" in sd:
        n = _count(sd, "appearance3d.point.{}.conv.weight")
        cfg.appearance3d = PointNetCfg(
            widths=[sd[f"appearance3d.point.{k}.conv.weight"].shape[0] for k in range(n)],
            head_hidden=sd["appearance3d.head.0.weight"].shape[0],
            out=sd["appearance3d.head.3.weight"].shape[0])
    if "appearance2d.fc.weight" in sd:
        p = "appearance2d.backbone."
        cfg.appearance2d = ResNetCfg(
            stem=sd[p + "conv1.weight"].shape[0],
            widths=[sd[f"{p}layer{s}.0.conv1.weight"].shape[0] for s in range(1, 5)],
            blocks=[_count(sd, p + f"layer{s}" + ".{}.conv1.weight") for s in range(1, 5)],
            out=sd["appearance2d.fc.weight"].shape[0])
    if cfg.selection in ("frame", "instance"):
        p = f"select.{cfg.selection}"
        lins = []  # Linear indices are 0, 2, 4, ...
        k = 0
        while f"{p}.{k}.weight" in sd:
            lins.append(sd[f"{p}.{k}.weight"])
            k += 2
        assert lins, f"missing {p}.0.weight"
        cfg.select_hidden = [w.shape[0] for w in lins[:-1]]
        if cfg.selection == "instance":
            d = sum(w for w in (
                sd["motion3d.lstm.weight_hh_l0"].shape[1] if "motion3d.lstm.weight_hh_l0" in sd else 0,
                sd["appearance3d.head.3.weight"].shape[0] if "appearance3d.head.3.weight" in sd else 0,
                sd["motion2d.lstm.weight_hh_l0"].shape[1] if "motion2d.lstm.weight_hh_l0" in sd else 0,
                sd["appearance2d.fc.weight"].shape[0] if "appearance2d.fc.weight" in sd else 0))
            cfg.instance_concat = lins[0].shape[1] == 2 * d
    nl = _count(sd, "gnn.layers.{}.self.weight")
    cfg.gnn_widths = [sd[f"gnn.layers.{l}.self.weight"].shape[0] for l in range(nl)]
    cfg.edge_hidden = [sd[f"gnn.edges.{l}.0.weight"].shape[0] for l in range(nl)]
    cfg.edge_geo = []
    for l, width in enumerate(cfg.gnn_widths):
        cols = sd[f"gnn.edges.{l}.0.weight"].shape[1]
        assert cols in (width, width + GEO_WIDTH), \
            f"gnn.edges.{l}.0.weight: {cols} input columns, expected {width} or {width + GEO_WIDTH}"
        cfg.edge_geo.append(cols == width + GEO_WIDTH)
    return cfg


def load_contract_file(path: str) -> AutoSelectMOT:
    """Builds and loads an AutoSelectMOT from a contract weights file."""
    from safetensors import safe_open
    from safetensors.torch import load_file
    sd = load_file(path)
    with safe_open(path, "pt") as f:
        md = f.metadata() or {}
    return from_state_dict(sd, md)


def from_state_dict(sd: Dict[str, torch.Tensor], md: Dict[str, str]) -> AutoSelectMOT:
    assert md.get("format") == "autoselect-mot" and md.get("version") in ("1", "2"), \
        "not an autoselect-mot v1/v2 file"
    cfg = config_from_state_dict(sd, md)
    if md["version"] == "1":
        for key in V2_KEYS:
            assert key not in md, f"metadata {key}: a version-2 key in a version-1 file"
        for l, geo in enumerate(cfg.edge_geo):
            assert not geo, f"gnn.edges.{l}.0.weight: geometric edge features (version 2) in a version-1 file"
    model = AutoSelectMOT(cfg, TrackerCfg.from_metadata(md))
    sd = {k: (v.float() if v.is_floating_point() else v) for k, v in sd.items()}
    missing, unexpected = model.load_state_dict(sd, strict=False)
    missing = [k for k in missing if not k.endswith("num_batches_tracked")]
    assert not missing and not unexpected, (missing, unexpected)
    model.eval()
    return model
