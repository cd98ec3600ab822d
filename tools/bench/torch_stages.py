"""The engine's benchmarked network stages as PyTorch modules (CPU, eval
mode) at the sizes of `autoselect bench`, with their inputs; run alone it
times them in eager mode. Usage: python tools/bench/torch_stages.py [--threads 2]

Each stage is the idiomatic batched PyTorch form (one packed LSTM call, one
Conv1d PointNet call over all objects, one ResNet-34 call over all crops,
GNN layers as dense tensor ops), which is the fastest way a PyTorch user
would run this model. `tools/bench/compare.py` runs the same modules under
torch.compile and ONNX Runtime.
"""
import argparse
import time

import torch
from torch import nn
import torchvision

LSTM_TRACKLETS, LSTM_HISTORY = 30, 5
POINTNET_OBJECTS, POINTNET_POINTS = 20, 512
CROP, RESNET_CROPS = 84, (1, 8, 24)
GNN_NODES, GNN_WIDTH, GNN_HIDDEN, GNN_LAYERS = 20, 128, 64, 4


class PackedLstm(nn.Module):
    """motion3d: 2-layer LSTM 8 -> 32 over tracklets of lengths 1..5,
    packed (no padded steps are computed); the top layer's last state."""

    def __init__(self):
        super().__init__()
        self.lstm = nn.LSTM(8, 32, num_layers=2, batch_first=True)

    def forward(self, boxes, lengths):
        packed = nn.utils.rnn.pack_padded_sequence(boxes, lengths, batch_first=True, enforce_sorted=False)
        _, (h, _) = self.lstm(packed)
        return h[-1]


class PaddedLstm(PackedLstm):
    """The same LSTM run on all 5 steps of every tracklet: packed sequences
    do not export to ONNX, so exporters see this (more work) form."""

    def forward(self, boxes):
        _, (h, _) = self.lstm(boxes)
        return h[-1]


class PointNetStage(nn.Module):
    """appearance3d: shared per-point MLP 4-16-32-64-128 (Conv1d + BN +
    ReLU), max pool over points, head 128-64 (BN, ReLU)-32."""

    def __init__(self):
        super().__init__()
        widths = [4, 16, 32, 64, 128]
        layers = []
        for a, b in zip(widths, widths[1:]):
            layers += [nn.Conv1d(a, b, 1), nn.BatchNorm1d(b), nn.ReLU()]
        self.point = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(128, 64), nn.BatchNorm1d(64), nn.ReLU(), nn.Linear(64, 32))

    def forward(self, points):
        return self.head(self.point(points).amax(dim=2))


class GnnStage(nn.Module):
    """The GNN at D = 128, L = 4, edge MLP hidden 64, every pair an edge."""

    def __init__(self):
        super().__init__()
        d, hidden = GNN_WIDTH, GNN_HIDDEN
        self.own = nn.ModuleList(nn.Linear(d, d) for _ in range(GNN_LAYERS))
        self.neighbor = nn.ModuleList(nn.Linear(d, d, bias=False) for _ in range(GNN_LAYERS))
        self.edge0 = nn.ModuleList(nn.Linear(d, hidden) for _ in range(GNN_LAYERS))
        self.edge2 = nn.ModuleList(nn.Linear(hidden, 1) for _ in range(GNN_LAYERS))

    def forward(self, t, q):
        a = torch.ones(t.shape[0], q.shape[0])
        for own, nb, e0, e2 in zip(self.own, self.neighbor, self.edge0, self.edge2):
            diff = q.unsqueeze(0) - t.unsqueeze(1)  # [M, N, D]: h_j - h_i
            t_new = torch.relu(own(t) + (a.unsqueeze(2) * nb(diff)).sum(1))
            q_new = torch.relu(own(q) + (a.t().unsqueeze(2) * nb(-diff.transpose(0, 1))).sum(1))
            t, q = t_new, q_new
            a = torch.sigmoid(e2(torch.relu(e0(t.unsqueeze(1) - q.unsqueeze(0))))).squeeze(2)
        return a


def resnet34():
    """appearance2d: torchvision ResNet-34 with a 512 -> 32 head."""
    net = torchvision.models.resnet34()
    net.fc = nn.Linear(512, 32)
    return net


def stages():
    """`name -> (module, inputs, export_module, export_inputs)` in eval mode;
    the export pair is what graph compilers and exporters get (the padded
    LSTM, else the module itself)."""
    torch.manual_seed(0)
    boxes = torch.randn(LSTM_TRACKLETS, LSTM_HISTORY, 8)
    lengths = torch.tensor([1 + i % LSTM_HISTORY for i in range(LSTM_TRACKLETS)])
    lstm = PackedLstm().eval()
    padded = PaddedLstm().eval()
    padded.load_state_dict(lstm.state_dict())
    result = {"lstm": (lstm, (boxes, lengths), padded, (boxes,))}
    pointnet = PointNetStage().eval()
    points = (torch.randn(POINTNET_OBJECTS, 4, POINTNET_POINTS),)
    result["pointnet"] = (pointnet, points, pointnet, points)
    resnet = resnet34().eval()
    for count in RESNET_CROPS:
        crops = (torch.rand(count, 3, CROP, CROP),)
        result[f"resnet_{count}"] = (resnet, crops, resnet, crops)
    gnn = GnnStage().eval()
    nodes = (torch.randn(GNN_NODES, GNN_WIDTH), torch.randn(GNN_NODES, GNN_WIDTH))
    result["gnn"] = (gnn, nodes, gnn, nodes)
    return result


def timeit(fn, runs=20, warmup=3):
    """(min, median, max) seconds of `fn()` over `runs` after `warmup`."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    samples.sort()
    return samples[0], samples[len(samples) // 2], samples[-1]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with torch.inference_mode():
        for name, (module, inputs, _, _) in stages().items():
            _, median, _ = timeit(lambda: module(*inputs), runs=args.runs)
            print(f"{name:12s} {median * 1e3:9.3f} ms (median, {args.threads} threads, eager)")


if __name__ == "__main__":
    main()
