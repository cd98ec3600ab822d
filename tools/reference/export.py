"""Export your own trained model and one frame's inputs as a weights/case pair.

This is the `verify` workflow: export with this script, then run

    autoselect verify --weights W --case C

Usage (command line):

    python tools/reference/export.py \
        --state-dict my_model.pt [--key model_state] \
        --selection frame|instance|none \
        [--meta edge_gate_m=5.0 --meta score_threshold=2.0 ...] \
        --inputs frame.pt \
        --weights out/weights.safetensors --case out/frame.case.safetensors

* ``--state-dict``: a ``torch.save``d state_dict (or a checkpoint dict holding one
  under ``--key``) whose names follow MODEL.md, e.g. ``AutoSelectMOT.state_dict()``
  from model.py or any module tree with the same names. Floating tensors are
  written as F32; int64 ``num_batches_tracked`` buffers are kept; any other
  dtype is an error.
* ``--inputs``: a ``torch.save``d dict (or a .safetensors file) with the case
  input tensors of MODEL.md section 8 (``trk.box3d``, ``trk.len``, ``det.box3d``
  and the inputs of the present branches). Extra keys are ignored.
* ``--meta key=value``: tracker settings written to ``__metadata__``; the
  defaults are the contract's (history from the inputs' H, lambda_threshold 0.1,
  affinity_threshold 0.5, min_hits 3, max_age 2; crop_size / num_points from the
  inputs; no score_threshold, no edge_gate_m unless given). ``version`` is "2"
  when the state_dict has geometric edge columns or a v2 key
  (``selection_gates``, ``report_score``) is given, else "1".

The expected outputs are computed by the reference forward in model.py, which
is built from the tensor shapes alone (the same rule the engine follows); the
case therefore also checks that your weights follow the contract.

From Python:

    from export import export
    export(my_module, inputs, "weights.safetensors", "frame.case.safetensors",
           selection="frame", edge_gate_m="5.0")
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Dict, Optional

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import model as M  # noqa: E402
import stwrite  # noqa: E402

INPUT_KEYS = ("trk.box3d", "trk.box2d", "trk.len", "trk.points", "trk.crop",
              "det.box3d", "det.box2d", "det.points", "det.crop")
BRANCH_INPUTS = {"motion3d": (), "motion2d": ("trk.box2d", "det.box2d"),
                 "appearance3d": ("trk.points", "det.points"), "appearance2d": ("trk.crop", "det.crop")}


def clean_state_dict(sd: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
    out = {}
    for k, v in sd.items():
        if not isinstance(v, torch.Tensor):
            raise TypeError(f"{k}: not a tensor")
        if v.is_floating_point():
            out[k] = v.detach().to(torch.float32).contiguous()
        elif v.dtype == torch.int64 and k.endswith("num_batches_tracked"):
            out[k] = v.detach().contiguous()
        else:
            raise TypeError(f"{k}: dtype {v.dtype} is not allowed (F32 tensors, I64 num_batches_tracked)")
    return out


def export(module_or_sd, inputs: Dict[str, torch.Tensor], weights_path: str, case_path: Optional[str],
           selection: str, **meta: str) -> Dict[str, torch.Tensor]:
    sd = module_or_sd.state_dict() if isinstance(module_or_sd, torch.nn.Module) else module_or_sd
    sd = clean_state_dict(sd)
    inp = {}
    for k in INPUT_KEYS:
        if k in inputs:
            v = torch.as_tensor(inputs[k])
            inp[k] = (v.to(torch.int64) if k == "trk.len" else v.to(torch.float32)).contiguous()
    for k in ("trk.box3d", "trk.len", "det.box3d"):
        if k not in inp:
            raise KeyError(f"inputs: missing {k}")
    md = {"format": "autoselect-mot", "class": "Car", "selection": selection,
          "history": str(inp["trk.box3d"].shape[1]), "lambda_threshold": "0.1",
          "affinity_threshold": "0.5", "min_hits": "3", "max_age": "2"}
    if "trk.crop" in inp or "det.crop" in inp:
        md["crop_size"] = str((inp.get("det.crop", inp.get("trk.crop"))).shape[-1])
    if "trk.points" in inp or "det.points" in inp:
        md["num_points"] = str((inp.get("det.points", inp.get("trk.points"))).shape[1])
    for k, v in meta.items():
        md[k] = str(v)
    # Version 2 when the file uses a v2 feature (geometric edge columns, a v2 key).
    uses_v2 = any(M.config_from_state_dict(sd, md).edge_geo) or any(k in md for k in M.V2_KEYS)
    md.setdefault("version", "2" if uses_v2 else "1")
    model = M.from_state_dict(sd, md)
    for b in model.branches():
        for k in BRANCH_INPUTS[b]:
            if k not in inp:
                raise KeyError(f"inputs: branch {b} needs {k}")
    # the inputs of an absent branch are absent in a case file
    used = {"trk.box3d", "trk.len", "det.box3d"}
    for b in model.branches():
        used.update(BRANCH_INPUTS[b])
    inp = {k: v for k, v in inp.items() if k in used}
    os.makedirs(os.path.dirname(os.path.abspath(weights_path)), exist_ok=True)
    stwrite.save(sd, weights_path, md)
    stwrite.check_roundtrip(sd, weights_path, md)
    out = model(inp)
    if case_path is not None:
        os.makedirs(os.path.dirname(os.path.abspath(case_path)), exist_ok=True)
        tensors = dict(inp)
        tensors.update({k: v.contiguous() for k, v in out.items()})
        stwrite.save(tensors, case_path, None)
        stwrite.check_roundtrip(tensors, case_path, None)
    return out


def _load_tensors(path: str, key: Optional[str] = None) -> Dict[str, torch.Tensor]:
    if path.endswith(".safetensors"):
        from safetensors.torch import load_file
        return load_file(path)
    obj = torch.load(path, map_location="cpu", weights_only=True)
    if key is not None:
        obj = obj[key]
    if isinstance(obj, torch.nn.Module):
        obj = obj.state_dict()
    return dict(obj)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--state-dict", required=True)
    ap.add_argument("--key", default=None, help="key of the state_dict inside a checkpoint dict")
    ap.add_argument("--selection", required=True, choices=("frame", "instance", "none"))
    ap.add_argument("--meta", action="append", default=[], help="key=value written to __metadata__")
    ap.add_argument("--inputs", required=True)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--case", required=True)
    args = ap.parse_args()
    meta = {}
    for kv in args.meta:
        k, _, v = kv.partition("=")
        if not k or not _:
            raise SystemExit(f"--meta {kv!r}: expected key=value")
        meta[k] = v
    torch.set_num_threads(1)
    out = export(_load_tensors(args.state_dict, args.key), _load_tensors(args.inputs), args.weights, args.case,
                 args.selection, **meta)
    print(f"wrote {args.weights} and {args.case}: keep {out['out.keep'].tolist()}, "
          f"match {out['out.match'].tolist()}")


if __name__ == "__main__":
    main()
