"""`oavat bench dinov3-latency`: how fast the DINOv3 descriptor is, by architecture, crop size,
candidate count, device and precision (issue 4's GPU figure: ViT-L/16 at 384 px).

    oavat bench dinov3-latency --arch l16 --size 384 --device cuda --json
    oavat bench dinov3-latency --arch s16,b16 --size 224 --repeats 5      # the CPU, for scale

Random weights with the official architectures' shapes (`ARCHS`): the cost does not depend on the
weights, so no checkpoint is needed (a user's own, `--weights F`, is timed instead when given).
Two rows per architecture, median over ``--repeats`` after ``--warmup`` untimed calls, the device
synchronised around each call:

* ``forward``: `DinoV3ViT.forward_features` on a batch of ``--candidates`` crops already on the
  device (the network alone);
* ``describe``: `Dinov3Descriptor.describe` on one 640x480 frame with that many masked candidates:
  crops, resizes and normalisation on the CPU, the transfer, the network and the masked average
  pooling (what detection pays per frame).

``--dtype fp16`` / ``bf16`` run both under `torch.autocast` on the device. ``--json`` prints, last,
``{"device": .., "device_name": .., "dtype": .., "torch": .., "rows": {ARCH: {"params_m", "size",
"candidates", "forward_ms", "forward_p90_ms", "describe_ms", "describe_p90_ms", "describe_hz"}}}``.
Blocking: seconds on a GPU; ViT-L at 384 px takes ~2-4 s a call on this project's CPU.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from typing import Any, Callable, Optional

import numpy as np

# official DINOv3 shapes (patch 16, 4 storage tokens; Meta's dinov3_vit{s,b,l}16 checkpoints)
ARCHS: dict[str, dict[str, Any]] = {
    "s16": {"embed_dim": 384, "depth": 12, "num_heads": 6, "ffn_hidden": 1536},
    "b16": {"embed_dim": 768, "depth": 12, "num_heads": 12, "ffn_hidden": 3072},
    "l16": {"embed_dim": 1024, "depth": 24, "num_heads": 16, "ffn_hidden": 4096},
}
DTYPES = ("fp32", "fp16", "bf16")


def _timed(fn: Callable[[], Any], repeats: int, warmup: int, sync: Callable[[], None]) -> tuple[float, float]:
    """(median ms, p90 ms) of ``fn()`` over ``repeats`` calls, the device synchronised around each."""
    for _ in range(warmup):
        fn()
    sync()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts)), float(np.percentile(ts, 90))


def _candidates(k: int, width: int = 640, height: int = 480) -> list:
    """``k`` person-shaped masked candidates spread over a frame (1:2.5 boxes, elliptic masks)."""
    from algorithms.types import Candidate

    out = []
    yy, xx = np.mgrid[0:height, 0:width]
    for i in range(k):
        cx, cy, w, h = width * (i + 1) / (k + 1), height * 0.55, 60.0, 150.0
        mask = ((xx - cx) / (w / 2)) ** 2 + ((yy - cy) / (h / 2)) ** 2 <= 1.0
        out.append(Candidate(np.array([cx, cy, w, h]), mask))
    return out


def _measure(model, size: int, cands: list, frame: np.ndarray, device: str, cast: Callable[[], Any],
             repeats: int, warmup: int, sync: Callable[[], None]) -> dict[str, Any]:
    """One architecture's row: the network on a staged batch, then the whole ``describe``."""
    import torch

    from algorithms.perception.descriptor import Dinov3Descriptor

    desc = Dinov3Descriptor(model, input_size=size, device=device)
    batch = torch.randn(len(cands), 3, size, size, device=device)

    def forward() -> None:
        with torch.inference_mode(), cast():
            model.forward_features(batch)

    def describe() -> None:
        with cast():
            desc.describe(frame, cands)

    f_ms, f_p90 = _timed(forward, repeats, warmup, sync)
    d_ms, d_p90 = _timed(describe, repeats, warmup, sync)
    return {"params_m": round(sum(p.numel() for p in model.parameters()) / 1e6, 1), "size": size,
            "candidates": len(cands), "forward_ms": round(f_ms, 2), "forward_p90_ms": round(f_p90, 2),
            "describe_ms": round(d_ms, 2), "describe_p90_ms": round(d_p90, 2),
            "describe_hz": round(1000.0 / d_ms, 1) if d_ms > 0 else None}


def run(archs: list[str], size: int = 384, candidates: int = 4, device: str = "cpu", dtype: str = "fp32",
        repeats: int = 10, warmup: int = 2, weights: Optional[str] = None, seed: int = 0) -> dict[str, Any]:
    """Time each architecture (blocking); returns the ``--json`` object."""
    import torch

    from algorithms.perception.dinov3 import DinoV3Spec, DinoV3ViT, load_dinov3

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"--device {device}: torch sees no CUDA device (torch {torch.__version__})")
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {DTYPES}, got {dtype!r}")
    sync = (lambda: torch.cuda.synchronize(device)) if device.startswith("cuda") else (lambda: None)
    dev_type = device.split(":")[0]
    cast = (contextlib.nullcontext if dtype == "fp32" else
            (lambda: torch.autocast(dev_type, dtype=torch.float16 if dtype == "fp16" else torch.bfloat16)))
    rng = np.random.default_rng(seed)
    frame = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    cands = _candidates(candidates)
    rows: dict[str, Any] = {}
    for name in archs:
        torch.manual_seed(seed)
        if weights:
            model, name = load_dinov3(weights, device=device), f"{name}:{weights}"
        else:
            if name not in ARCHS:
                raise ValueError(f"unknown architecture {name!r}; choose from {sorted(ARCHS)}")
            model = DinoV3ViT(DinoV3Spec(**ARCHS[name])).to(device).eval()
        rows[name] = _measure(model, size, cands, frame, device, cast, repeats, warmup, sync)
        r = rows[name]
        print(f"dinov3 {name} {size}px x{candidates} on {device} ({dtype}): forward {r['forward_ms']:.1f} ms "
              f"(p90 {r['forward_p90_ms']:.1f}), describe {r['describe_ms']:.1f} ms", file=sys.stderr)
        model = None   # freed before the next, larger, one
        if device.startswith("cuda"):
            torch.cuda.empty_cache()
    name = torch.cuda.get_device_name(device) if device.startswith("cuda") else "cpu"
    return {"device": device, "device_name": name, "dtype": dtype, "torch": torch.__version__, "rows": rows}


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="oavat bench dinov3-latency", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", default="l16", help=f"comma-separated, of {', '.join(ARCHS)}")
    p.add_argument("--weights", default=None, help="time this official checkpoint instead (one --arch label)")
    p.add_argument("--size", type=int, default=384, help="crop side, px (a multiple of 16; paper 384)")
    p.add_argument("--candidates", type=int, default=4, help="crops per call (candidates in a frame)")
    p.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, ...")
    p.add_argument("--dtype", default="fp32", choices=DTYPES)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default torch's)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    if a.size <= 0 or a.size % 16 or a.candidates < 1 or a.repeats < 1 or a.warmup < 0:
        p.error("--size a positive multiple of 16, --candidates >= 1, --repeats >= 1, --warmup >= 0")
    if a.threads:
        import torch
        torch.set_num_threads(a.threads)
    try:
        res = run([s.strip() for s in a.arch.split(",") if s.strip()], a.size, a.candidates, a.device, a.dtype,
                  a.repeats, a.warmup, a.weights)
    except (RuntimeError, ValueError, FileNotFoundError) as exc:
        print(f"oavat bench dinov3-latency: {exc}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(res))
    else:
        for name, r in res["rows"].items():
            print(f"{name}: {r['params_m']} M params, {r['size']} px x {r['candidates']}: forward "
                  f"{r['forward_ms']} ms, describe {r['describe_ms']} ms ({r['describe_hz']} Hz) on {res['device_name']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
