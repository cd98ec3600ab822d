"""Side-by-side latency of the engine and its peers on the same stages:
PyTorch eager, torch.compile and ONNX Runtime (modules and inputs from
torch_stages.py), then `autoselect bench --paper-size --json`, in one run
on one machine. Prints one table of medians (ms) with the ratio
project / best peer per stage (below 1: the project is faster) and the
range of that ratio over rounds.

Usage (from the repository root, after `cargo build --release`):
    tools/.venv-bench/bin/python tools/bench/compare.py --threads 2 1 [--rounds 3]

With several thread counts, each round runs every count in turn, and the
tables (one per count, then the ratios side by side) come from the same
run.

Each round takes the stages one at a time and times every peer and the
project on that stage back to back (`autoselect bench --stages <stage>`),
peers first in even rounds and the project first in odd ones, so load
that comes and goes on the machine falls on both sides of a ratio rather
than on one stage of one side. The table gives each side's median over
rounds of the per-round medians, and as the ratio the median over rounds
of each round's project / best peer (a paired comparison: a round whose
project and peers met the same load counts as one sample), so a burst of
load moves one round, not the result. The frame stages have no peer here
(the whole model in PyTorch is tools/reference), so their ratio is left
empty. Not run by CI.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

import onnxruntime
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from torch_stages import RESNET_CROPS, stages, timeit  # noqa: E402

PEERS = ("eager", "compile", "onnxruntime")


def export_onnx(module, inputs, path):
    """Exports with the default (dynamo) exporter, falling back to the
    TorchScript one where the former fails."""
    try:
        torch.onnx.export(module, inputs, path, dynamo=True)
    except Exception:  # noqa: BLE001 - any exporter failure means: try the other
        torch.onnx.export(module, inputs, path, dynamo=False, opset_version=17)


def peer_runners(threads, workdir, wanted=None):
    """`stage -> {peer: callable}` for the stages `wanted` (all if None); a
    peer that cannot run a stage is left out."""
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL
    runners = {}
    for name, (module, inputs, export_module, export_inputs) in stages().items():
        if wanted and name not in wanted:
            continue
        found = {"eager": lambda m=module, x=inputs: m(*x)}
        try:
            compiled = torch.compile(export_module)
            compiled(*export_inputs)
            found["compile"] = lambda m=compiled, x=export_inputs: m(*x)
        except Exception as error:  # noqa: BLE001
            print(f"{name}: torch.compile failed: {error}", file=sys.stderr)
        try:
            path = os.path.join(workdir, f"{name}.onnx")
            export_onnx(export_module, export_inputs, path)
            session = onnxruntime.InferenceSession(path, options, providers=["CPUExecutionProvider"])
            feed = {i.name: x.numpy() for i, x in zip(session.get_inputs(), export_inputs)}
            found["onnxruntime"] = lambda s=session, f=feed: s.run(None, f)
        except Exception as error:  # noqa: BLE001
            print(f"{name}: ONNX Runtime failed: {error}", file=sys.stderr)
        runners[name] = found
    return runners


PROJECT_ONLY = ("frame_paper", "frame_motion")

# Every stage name of the table, as `autoselect bench --stages` knows them.
STAGE_NAMES = ("lstm", "pointnet") + tuple(f"resnet_{n}" for n in RESNET_CROPS) + ("gnn",) + PROJECT_ONLY


def stage_list(text):
    """One `--stages` value: names separated by commas (as `autoselect
    bench --stages` takes them); an unknown name is an error naming it."""
    names = [name for name in text.split(",") if name]
    for name in names:
        if name not in STAGE_NAMES:
            raise argparse.ArgumentTypeError(f"unknown stage {name!r} (stages: {', '.join(STAGE_NAMES)})")
    return names


def project(binary, threads, runs, workdir, names):
    """Medians (ms) of the stages `names` in one `autoselect bench` run."""
    path = os.path.join(workdir, "bench.json")
    subprocess.run(
        [binary, "bench", "--paper-size", "--threads", str(threads), "--runs", str(runs),
         "--stages", ",".join(names), "--json", path],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    with open(path) as f:
        report = json.load(f)
    return {name: s["median_ms"] for name, s in report["stages"].items()}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--threads", type=int, nargs="+", default=[2])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--autoselect", default="target/release/autoselect")
    parser.add_argument("--stages", nargs="+", type=stage_list,
                        help="only these stages (names of the table, separated by commas or spaces); all by default")
    args = parser.parse_args()
    if args.stages:
        args.stages = [name for names in args.stages for name in names]
    samples = {}  # (threads, stage, who) -> per-round medians in ms
    with tempfile.TemporaryDirectory() as workdir, torch.inference_mode():
        runners = {}
        for threads in args.threads:
            torch.set_num_threads(threads)
            exports = os.path.join(workdir, str(threads))
            os.makedirs(exports)
            runners[threads] = peer_runners(threads, exports, args.stages)
        def time_project(threads, names):
            for name, median in project(args.autoselect, threads, args.runs, workdir, names).items():
                samples.setdefault((threads, name, "project"), []).append(median)

        def time_peers(threads, name, found):
            for peer, fn in found.items():
                _, median, _ = timeit(fn, runs=args.runs)
                samples.setdefault((threads, name, peer), []).append(median * 1e3)

        for round_index in range(args.rounds):
            for threads in args.threads:
                torch.set_num_threads(threads)
                for name, found in runners[threads].items():
                    sides = [lambda: time_peers(threads, name, found), lambda: time_project(threads, [name])]
                    for side in sides if round_index % 2 == 0 else reversed(sides):
                        side()
                project_only = [name for name in PROJECT_ONLY if not args.stages or name in args.stages]
                if project_only:
                    time_project(threads, project_only)

    stage_names = list(dict.fromkeys(name for _, name, _ in samples))
    ratios = {}
    for threads in args.threads:
        print(f"medians of {args.rounds} rounds, {threads} threads, ms; "
              "ratio = median over rounds of project / best peer (its range over rounds)")
        print("| stage | project | PyTorch eager | torch.compile | ONNX Runtime | project / best |")
        print("| --- | --- | --- | --- | --- | --- |")
        for name in stage_names:
            value = {
                who: statistics.median(samples[(threads, name, who)])
                for who in ("project",) + PEERS
                if (threads, name, who) in samples
            }
            peers = [value[p] for p in PEERS if p in value]
            cells = [f"{value[who]:.3f}" if who in value else "" for who in ("project",) + PEERS]
            ratio, spread = "", ""
            if peers and "project" in value:
                per_round = [
                    mine / min(samples[(threads, name, p)][r] for p in PEERS if (threads, name, p) in samples)
                    for r, mine in enumerate(samples[(threads, name, "project")])
                ]
                ratio = f"{statistics.median(per_round):.2f}"
                spread = f" ({min(per_round):.2f}-{max(per_round):.2f})"
            ratios[(threads, name)] = ratio
            print(f"| {name} | " + " | ".join(cells) + f" | {ratio}{spread} |")
        print()
    if len(args.threads) > 1:
        print("project / best peer, side by side")
        print("| stage | " + " | ".join(f"{t} threads" for t in args.threads) + " |")
        print("| --- |" + " --- |" * len(args.threads))
        for name in stage_names:
            print(f"| {name} | " + " | ".join(ratios[(t, name)] for t in args.threads) + " |")

if __name__ == "__main__":
    main()
