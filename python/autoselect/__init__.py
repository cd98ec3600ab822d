"""autoselect: AutoSelect detection selection inside a GNN3DMOT-style 3D
multi-object tracker, on the CPU, from Python.

The engine is Rust (the ``autoselect`` crate); this package is numpy in and
out over it. Every error of the engine is raised as :class:`AutoselectError`
with the engine's message, which names the file, line, tensor or field at
fault.

Streaming, one frame at a time::

    model = autoselect.Model("weights/car_frame.safetensors")
    tracker = autoselect.Tracker(model, max_age=3)
    calib = autoselect.read_calib("calib/0000.txt")
    out = tracker.step(boxes, calib=calib)   # boxes: float [N, 8]
    out.ids, out.boxes, out.scores, out.kept, out.tau, out.affinity

Whole KITTI sequences, exactly as ``autoselect track`` / ``autoselect eval``::

    autoselect.track_kitti(data, seqmap, "Car", "results/run")
    autoselect.evaluate("results/run", labels, seqmap, "car", [0.25, 0.5])

``autoselect.ray`` runs ``track_kitti`` one Ray task per sequence.
"""

from os import PathLike
from typing import Iterable, Optional, Union

from ._native import (
    AutoselectError,
    Calib,
    Model,
    StepResult,
    Tracker,
    __version__,
    default_weights,
    read_calib,
    read_seqmap,
    verify,
)
from . import _native

Path = Union[str, PathLike]

__all__ = [
    "AutoselectError",
    "Calib",
    "Model",
    "StepResult",
    "Tracker",
    "__version__",
    "default_weights",
    "evaluate",
    "read_calib",
    "read_seqmap",
    "track_kitti",
    "verify",
]


def evaluate(
    results_dir: Path,
    labels_dir: Path,
    seqmap: Path,
    cls: Union[str, Iterable[str]],
    ious: Iterable[float] = (0.25, 0.5, 0.7),
    criterion: str = "3d",
    stable_means: bool = False,
) -> dict:
    """Evaluates KITTI tracking results with the AB3DMOT 3D-MOT protocol.

    Returns ``{class: {iou: {"sAMOTA": ..., "AMOTA": ..., "MOTA": ...}}}``,
    the same keys and numbers as ``autoselect eval --json`` (fractions, not
    percent; ``iou`` keys formatted as there, e.g. ``"0.25"``, ``"0.5"``).

    ``cls`` is one class name (``"car"``, ``"pedestrian"``, ``"cyclist"``)
    or several; ``criterion`` is ``"3d"`` (3D IoU) or ``"2d"`` (image-box
    IoU); ``stable_means`` as ``eval --stable-means``.
    """
    classes = [cls] if isinstance(cls, str) else list(cls)
    return _native.evaluate(
        results_dir, labels_dir, seqmap, classes, [float(t) for t in ious], criterion, stable_means
    )


def track_kitti(
    data: Path,
    seqmap: Optional[Path],
    cls: str,
    out: Path,
    tracker: str = "autoselect",
    weights: Optional[Path] = None,
    dump_selection: Optional[Path] = None,
    record: Optional[Path] = None,
    sequences: Optional[Iterable[str]] = None,
    **overrides,
) -> dict:
    """Tracks KITTI sequences and writes ``out/NNNN.txt`` a sequence.

    The same run and the same files as ``autoselect track --data DATA
    --seqmap SEQMAP --class CLS --tracker TRACKER --out OUT``: ``seqmap``
    ``None`` is ``DATA/splits/train.seqmap``; ``weights`` ``None`` is
    ``default_weights(cls)`` (``weights/car_instance.safetensors`` for
    Car, ``weights/<class>_none.safetensors`` for Pedestrian and Cyclist,
    relative to the working directory) for the learned tracker;
    ``dump_selection`` and ``record`` as ``--dump-selection`` and
    ``--record``; ``sequences`` restricts the
    run to those names of the seqmap. Keyword ``overrides`` are the CLI's
    flags (``min_hits``, ``max_age``, ``history``, ``lambda_threshold``,
    ``edge_gate_m``, ``affinity_threshold``, ``score_threshold``,
    ``selection_gates`` ``"all"``/``"births"``, ``report_score``
    ``"detection"``/``"lambda"``, ``threads``, and for the kalman tracker
    ``report`` ``"raw"``/``"filtered"``).

    Returns ``{"sequences", "frames", "objects", "tracking_seconds"}``.
    The GIL is released while tracking.
    """
    return _native.track_kitti(
        data,
        seqmap,
        cls,
        out,
        tracker=tracker,
        weights=weights,
        dump_selection=dump_selection,
        record=record,
        sequences=None if sequences is None else list(sequences),
        **overrides,
    )
