"""Shared pieces of the model benchmarks (bench/inference.py, training_step.py, inference_scaling.py).

Timing: every number is the median (and the minimum, which a busy machine inflates least) of repeated
``time.perf_counter`` measurements after one warm-up call. The matmul peak is measured in the same
process with the same thread count as the model, so ratios of model time to the compute bound are
comparable across machines.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]

# Canonical frame (docs/design.md): car length 1 along x, y up, z across; half extents of a typical car box
# (l 4.2 m, h 1.5 m, w 1.8 m divided by l).
HALF_EXTENT = np.array([0.5, 1.5 / 4.2 / 2, 1.8 / 4.2 / 2])


@dataclass
class Timing:
    median: float
    minimum: float
    repeats: int


def timeit(fn, repeats: int, warmup: int = 1) -> Timing:
    """Median and minimum wall time (s) of ``fn()`` over ``repeats`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return Timing(float(np.median(ts)), float(np.min(ts)), len(ts))


def matmul_gflops(threads: int, size: int = 2048, repeats: int = 7) -> Timing:
    """Dense float32 matmul rate (GFLOP/s) of ``torch.mm`` on ``size`` x ``size`` matrices: the median and
    the best of ``repeats`` (``Timing.median`` / ``Timing.minimum`` hold GFLOP/s, not seconds)."""
    torch.set_num_threads(threads)
    g = torch.Generator().manual_seed(0)
    a = torch.randn(size, size, generator=g)
    b = torch.randn(size, size, generator=g)
    out = torch.empty(size, size)
    t = timeit(lambda: torch.mm(a, b, out=out), repeats, warmup=2)
    flops = 2.0 * size ** 3
    return Timing(flops / t.median / 1e9, flops / t.minimum / 1e9, t.repeats)


def random_crop(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` points uniform in a car-sized canonical box: the size and extent of a KITTI crop."""
    return (rng.uniform(-1.0, 1.0, (n, 3)) * HALF_EXTENT).astype(np.float32)


def crop_sizes(rng: np.random.Generator, batch: int, lo: int = 64, hi: int = 1024) -> list[int]:
    """Crop sizes log-uniform in [lo, hi] (KITTI car crops: a median of a few hundred points)."""
    return [int(round(v)) for v in np.exp(rng.uniform(np.log(lo), np.log(hi), batch))]


def model_flops(fn) -> dict[str, int]:
    """Matmul FLOPs that torch.utils.flop_counter.FlopCounterMode counts for one call of ``fn``, by op
    (mm, addmm, bmm, ...; one multiply-add = 2 FLOPs), and their total under 'total'."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        fn()
    counts = {str(k).replace("aten.", ""): int(v) for k, v in fc.get_flop_counts().get("Global", {}).items()}
    counts["total"] = int(fc.get_total_flops())
    return counts


def load_note() -> str:
    """A warning line when the machine is busier than its cores (multi-threaded rows then mislead)."""
    load, cores = os.getloadavg()[0], os.cpu_count() or 1
    if load > 0.75 * cores:
        return (f"**Machine busy: load average {load:.1f} on {cores} cores. Multi-threaded rows can come out slower "
                "than 1 thread when the cores are shared (OpenMP threads wait for each other); rerun on a quiet "
                "machine before reading them.**")
    return ""


def load_average() -> str:
    try:
        return ", ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def machine_note(threads: int, peak: Timing, peak_end: Timing | None = None) -> list[str]:
    lines = [f"- torch threads: {threads} (torch.set_num_threads); interop threads {torch.get_num_interop_threads()}; "
             f"{os.cpu_count()} logical CPUs",
             f"- dense float32 matmul (torch.mm 2048^3, out=, {peak.repeats} repeats): median {peak.median:.0f} "
             f"GFLOP/s, best {peak.minimum:.0f} GFLOP/s"
             + (f"; again at the end: median {peak_end.median:.0f}, best {peak_end.minimum:.0f}"
                if peak_end is not None else ""),
             f"- load average (1, 5, 15 min) at the end: {load_average()} (above the thread count means other work "
             "shared the cores and inflated the times)"]
    return lines


# ------------------------------------------------------------------------------ what a call dispatches

MATMUL_OPS = ("mm", "addmm", "bmm", "baddbmm")


class OpRecorder:
    """Records every aten op one call dispatches (a TorchDispatchMode): the matmuls with their operand
    shapes and strides (so that `replay_matmuls` can time them alone), and for the other ops the number
    of elements each writes (views excluded), the memory-bound work a matmul bound does not cover."""

    def __init__(self) -> None:
        self.matmuls: list[tuple[str, list]] = []
        self.other_ops: dict[str, list[int]] = {}  # name -> [calls, elements written]

    def record(self, fn):
        from torch.utils._python_dispatch import TorchDispatchMode

        rec = self

        class _Mode(TorchDispatchMode):
            def __torch_dispatch__(self, func, types, args=(), kwargs=None):
                kwargs = kwargs or {}
                out = func(*args, **kwargs)
                name = func._overloadpacket.__name__
                if name in MATMUL_OPS:
                    spec = [(tuple(a.shape), tuple(a.stride()), a.dtype) if isinstance(a, torch.Tensor) else a
                            for a in args]
                    rec.matmuls.append((name, spec))
                else:
                    rets = func._schema.returns
                    writes = not rets or rets[0].alias_info is None or rets[0].alias_info.is_write
                    writes = writes and name not in ("empty", "new_empty", "empty_like", "empty_strided")
                    if writes:
                        outs = out if isinstance(out, (tuple, list)) else [out]
                        n = sum(o.numel() for o in outs if isinstance(o, torch.Tensor))
                        c = rec.other_ops.setdefault(name, [0, 0])
                        c[0] += 1
                        c[1] += n
                return out

        with _Mode():
            fn()
        return self

    @property
    def n_other_calls(self) -> int:
        return sum(c for c, _ in self.other_ops.values())

    @property
    def n_other_elements(self) -> int:
        return sum(n for _, n in self.other_ops.values())


def replay_matmuls(matmuls: list[tuple[str, list]], repeats: int) -> Timing:
    """Time the recorded matmuls alone, at their shapes and strides, with preallocated outputs: what the
    call's matmul work costs at the efficiency this machine reaches on those shapes. Calls with the same
    operand specification share their tensors, as the chunks of one layer share their buffers in the
    call (distinct tensors for every call would turn cache-resident work into DRAM traffic)."""
    g = torch.Generator().manual_seed(0)
    made: dict = {}

    def tensor(spec):
        if spec not in made:
            shape, stride, dtype = spec
            size = 1 + sum((s - 1) * st for s, st in zip(shape, stride)) if all(shape) else 0
            made[spec] = torch.randn(max(size, 1), generator=g, dtype=dtype).as_strided(shape, stride)
        return made[spec]

    outs: dict = {}

    calls = []
    for name, spec in matmuls:
        ts = [tensor(s) if isinstance(s, tuple) and len(s) == 3 and isinstance(s[2], torch.dtype) else s for s in spec]
        fn = getattr(torch, name)
        tens = [t for t in ts if isinstance(t, torch.Tensor)]
        args = tens[:2] if name in ("mm", "bmm") else tens[:3]  # addmm / baddbmm(bias, a, b)
        key = (name, tuple(spec[:3]))
        if key not in outs:
            outs[key] = fn(*args).contiguous()
        calls.append((fn, args, outs[key]))

    def run():
        for fn, args, out in calls:
            fn(*args, out=out)

    return timeit(run, repeats)
