"""KITTI tracking scaled out on Ray: one task per sequence.

Each task runs :func:`autoselect.track_kitti` on one sequence of the seqmap
into a private attempt directory, then renames the finished file into the
output directory. A worker that dies is retried by Ray (``max_retries``);
its partial attempt never reaches the output, and a retried sequence
replaces its file whole, so every sequence ends as exactly one file,
byte-identical to the serial ``autoselect track``. The evaluation, which
needs every sequence at once (the confidence sweep is global), is the
reduce step on the driver.

Ray is imported only here (``pip install ray``); the rest of the package
does not need it::

    import ray, autoselect.ray
    ray.init(num_cpus=2)
    autoselect.ray.track_kitti(data, seqmap, "Car", "results/run",
                               weights="weights/car_frame.safetensors")
"""

import os
import shutil
import sys
import time
import uuid
from pathlib import Path
from typing import Callable, Optional

import ray

import autoselect

# Failure injection for the retry test (tools/ray/check_ray.py): a task of a
# sequence with no marker file in this directory writes the marker, then
# kills its own worker after tracking and before publishing its file.
CRASH_ONCE_ENV = "AUTOSELECT_RAY_CRASH_ONCE"

ATTEMPT_PREFIX = ".attempt-"


def _track_one(data, seqmap, cls, out, sequence, tracker, weights, overrides):
    out = Path(out)
    attempt = out / f"{ATTEMPT_PREFIX}{sequence}-{uuid.uuid4().hex}"
    attempt.mkdir(parents=True)
    # The worker's own thread count: Ray gives a task one CPU.
    summary = autoselect.track_kitti(
        data, seqmap, cls, attempt, tracker=tracker, weights=weights,
        sequences=[sequence], **overrides)
    crash_dir = os.environ.get(CRASH_ONCE_ENV)
    if crash_dir:
        marker = Path(crash_dir) / f"{sequence}.crashed"
        if not marker.exists():
            marker.touch()
            os._exit(1)  # a dead worker, as a machine failure would leave it
    os.replace(attempt / f"{sequence}.txt", out / f"{sequence}.txt")
    shutil.rmtree(attempt)
    return {"sequence": sequence, "frames": summary["frames"], "objects": summary["objects"],
            "tracking_seconds": summary["tracking_seconds"]}


def _print_progress(done: int, total: int, frames: int, seconds: float, last: str) -> None:
    rate = frames / seconds if seconds > 0 else 0.0
    print(f"[{done}/{total}] sequences, {frames} frames, {rate:.0f} frames/s (last: {last})",
          file=sys.stderr, flush=True)


def track_kitti(
    data,
    seqmap,
    cls: str,
    out,
    tracker: str = "autoselect",
    weights=None,
    max_retries: int = 3,
    progress: Optional[Callable[[int, int, int, float, str], None]] = _print_progress,
    **overrides,
) -> dict:
    """Tracks every sequence of ``seqmap`` as one Ray task each and writes
    ``out/NNNN.txt`` a sequence: the files of ``autoselect track`` with the
    same arguments. Paths must be visible to every worker (a shared file
    system; see docs/scale.md for object storage). ``progress(done, total,
    frames, seconds, sequence)`` is called as tasks finish (``None``: quiet).
    Returns ``{"sequences", "frames", "objects", "seconds"}``.
    """
    data = os.path.abspath(data)
    seqmap = os.path.abspath(seqmap if seqmap is not None else Path(data) / "splits" / "train.seqmap")
    out = Path(os.path.abspath(out))
    if weights is None and tracker == "autoselect":
        # The CLI's default, resolved here: workers run elsewhere.
        weights = autoselect.default_weights(cls)
    if weights is not None:
        weights = os.path.abspath(weights)
    out.mkdir(parents=True, exist_ok=True)
    sequences = [name for name, _ in autoselect.read_seqmap(seqmap)]
    task = ray.remote(num_cpus=1, max_retries=max_retries)(_track_one)
    pending = [task.remote(data, seqmap, cls, str(out), s, tracker, weights, overrides)
               for s in sequences]
    start = time.monotonic()
    frames = objects = 0
    done = 0
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        result = ray.get(ready[0])
        done += 1
        frames += result["frames"]
        objects += result["objects"]
        if progress is not None:
            progress(done, len(sequences), frames, time.monotonic() - start, result["sequence"])
    # Attempts of workers that died before publishing.
    for stale in out.glob(f"{ATTEMPT_PREFIX}*"):
        shutil.rmtree(stale, ignore_errors=True)
    return {"sequences": len(sequences), "frames": frames, "objects": objects,
            "seconds": time.monotonic() - start}
