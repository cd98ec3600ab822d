"""Type stubs of the Rust extension module (see the package docstring)."""

from os import PathLike
from typing import Any, Dict, List, Literal, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

_Path = Union[str, PathLike]
__version__: str

class AutoselectError(Exception):
    """An engine error; the message names the file, line, tensor or field at fault."""

class Model:
    """Validated weights (a safetensors file following the model contract)."""

    def __init__(self, path: _Path) -> None: ...
    @staticmethod
    def from_bytes(data: bytes, origin: str = "<bytes>") -> "Model": ...
    @property
    def config(self) -> Dict[str, Any]:
        """history, lambda_threshold, score_threshold, edge_gate_m,
        affinity_threshold, min_hits, max_age, crop_size, num_points,
        selection_gates ("all" or "births"), report_score ("detection" or
        "lambda")."""
    @property
    def class_name(self) -> str: ...
    @property
    def selection(self) -> str:
        """"frame", "instance" or "none"."""
    @property
    def branches(self) -> List[str]: ...
    @property
    def sha256(self) -> str: ...
    @property
    def origin(self) -> str: ...

class Calib:
    """KITTI calibration matrices."""

    def __init__(self, p2: npt.ArrayLike, r0_rect: npt.ArrayLike, tr_velo_to_cam: npt.ArrayLike) -> None: ...
    @property
    def p2(self) -> npt.NDArray[np.float64]: ...
    @property
    def r0_rect(self) -> npt.NDArray[np.float64]: ...
    @property
    def tr_velo_to_cam(self) -> npt.NDArray[np.float64]: ...

class StepResult:
    """The outputs of one Tracker.step."""

    ids: npt.NDArray[np.uint64]
    """[K] ids of the reported tracks."""
    boxes: npt.NDArray[np.float64]
    """[K, 7] x, y, z, l, w, h, rot_y of the reported tracks."""
    scores: npt.NDArray[np.float64]
    """[K] scores of the reported tracks."""
    detections: npt.NDArray[np.int64]
    """[K] the input row each reported track is."""
    kept: npt.NDArray[np.bool_]
    """[N] detections kept by the selection."""
    tau: Optional[float]
    """The frame threshold (frame-level selection), else None."""
    lambda_: Optional[npt.NDArray[np.float32]]
    """[N] lambda (instance-level selection), else None."""
    tracklet_ids: npt.NDArray[np.uint64]
    """[M] the tracklets of the association: rows of affinity."""
    affinity: npt.NDArray[np.float32]
    """[M, N] GNN affinity (0 for dropped detections and non-edges)."""
    matches: npt.NDArray[np.int64]
    """[P, 2] accepted (tracklet id, detection row) pairs."""

class Tracker:
    """The learned tracker of the model's class over one sequence."""

    def __init__(
        self,
        model: Model,
        *,
        threads: int = 0,
        min_hits: Optional[int] = None,
        max_age: Optional[int] = None,
        history: Optional[int] = None,
        lambda_threshold: Optional[float] = None,
        edge_gate_m: Optional[float] = None,
        affinity_threshold: Optional[float] = None,
        score_threshold: Optional[float] = None,
        selection_gates: Optional[Literal["all", "births"]] = None,
        report_score: Optional[Literal["detection", "lambda"]] = None,
    ) -> None: ...
    def step(
        self,
        boxes: npt.ArrayLike,
        calib: Optional[Calib] = None,
        image: Optional[npt.ArrayLike] = None,
        points: Optional[npt.ArrayLike] = None,
    ) -> StepResult:
        """boxes: float [N, 8] = x, y, z, l, w, h, rot_y, score (KITTI camera
        coordinates, bottom centre); image: uint8 [H, W, 3]; points: float32
        [P, 4]. Releases the GIL while the frame runs."""
    @property
    def config(self) -> Dict[str, Any]: ...
    @property
    def tracklets(self) -> int: ...

def read_calib(path: _Path) -> Calib: ...
def read_seqmap(path: _Path) -> List[Tuple[str, int]]: ...
def default_weights(cls: str) -> str:
    """The learned tracker's weights when none are given: weights/car_instance.safetensors for Car,
    weights/<class>_none.safetensors for Pedestrian and Cyclist."""
def verify(weights: _Path, case: _Path) -> Dict[str, Any]:
    """{"outputs": [{"name", "shape", "max_abs_error", "tolerance", "passed"}], "passed": bool}"""
def evaluate(
    results_dir: _Path,
    labels_dir: _Path,
    seqmap: _Path,
    classes: List[str],
    ious: List[float],
    criterion: str = "3d",
    stable_means: bool = False,
) -> Dict[str, Dict[str, Dict[str, Any]]]: ...
def track_kitti(
    data: _Path,
    seqmap: Optional[_Path],
    cls: str,
    out: _Path,
    tracker: str = "autoselect",
    weights: Optional[_Path] = None,
    dump_selection: Optional[_Path] = None,
    record: Optional[_Path] = None,
    sequences: Optional[List[str]] = None,
    **overrides: Any,
) -> Dict[str, Any]: ...
