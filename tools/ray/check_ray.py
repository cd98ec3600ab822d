"""Checks autoselect.ray against the serial CLI on a local Ray instance.

Tracks the train split with `autoselect.ray.track_kitti` on
`ray.init(num_cpus=2)`, every sequence's first worker killed after tracking
(so each sequence is retried once), and with `autoselect track`; the
results directories must be identical file for file, byte for byte, with
no attempt left behind, and evaluate to the same numbers.

    python -m venv target/rayenv
    target/rayenv/bin/pip install ray==2.61.0 ./python
    target/rayenv/bin/python tools/ray/check_ray.py [--cli target/release/autoselect]

Run from the repository root (not in CI: Ray is large).
"""

import argparse
import filecmp
import subprocess
import sys
import tempfile
from pathlib import Path

import ray

import autoselect
import autoselect.ray

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--cli", default="target/release/autoselect")
parser.add_argument("--data", default="../shared/data/kitti")
parser.add_argument("--weights", default="weights/car_frame.safetensors")
args = parser.parse_args()
seqmap = Path(args.data) / "splits" / "train.seqmap"

with tempfile.TemporaryDirectory() as tmp:
    tmp = Path(tmp)
    crashes = tmp / "crashes"
    crashes.mkdir()
    ray.init(num_cpus=2, runtime_env={"env_vars": {autoselect.ray.CRASH_ONCE_ENV: str(crashes)}})
    summary = autoselect.ray.track_kitti(args.data, seqmap, "Car", tmp / "ray", weights=args.weights)
    ray.shutdown()
    print(f"ray: {summary}")

    subprocess.run([args.cli, "track", "--data", args.data, "--seqmap", str(seqmap), "--class", "Car",
                    "--tracker", "autoselect", "--weights", args.weights, "--out", str(tmp / "serial")],
                   check=True)
    names = sorted(p.name for p in (tmp / "serial").iterdir())
    got = sorted(p.name for p in (tmp / "ray").iterdir())
    assert got == names, f"files differ: {got} vs {names}"
    _, mismatch, errors = filecmp.cmpfiles(tmp / "serial", tmp / "ray", names, shallow=False)
    assert not mismatch and not errors, f"contents differ: {mismatch} {errors}"
    retried = sorted(p.stem for p in crashes.iterdir())
    expected = [n[: -len(".txt")] for n in names]
    assert retried == expected, f"not every sequence was retried: {retried}"
    labels = Path(args.data) / "labels"
    assert autoselect.evaluate(tmp / "ray", labels, seqmap, "car") == autoselect.evaluate(
        tmp / "serial", labels, seqmap, "car")
    print(f"OK: {len(names)} sequences identical to the serial CLI, each retried once after a killed worker")
sys.exit(0)
