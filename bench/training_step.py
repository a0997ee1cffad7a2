"""One training step of batch 8, split into forward, loss, backward and optimizer step (not a test).

For each preset and model: the medians over repeated steps of ``model(points, mask)`` in training mode,
``completion_loss`` (exact-assignment EMD on the coarse cloud + CD-L1 on the dense and, with a refiner,
the refined cloud, weight 0.5), ``zero_grad`` + ``backward`` and ``Adam.step``, each timed with
``time.perf_counter``, as `vpcnet.train.train` runs them. The loss is further split (timed apart, on the
same outputs) into its EMD and Chamfer terms. Matmul FLOPs of forward and backward (FlopCounterMode)
over the dense float32 matmul rate of this machine give a compute bound for the step's network part.

Inputs: 8 random clouds in a car-sized canonical box, sizes log-uniform in 64-1024 (training caps its
inputs at 1024 points); ground truth random in the same box, at the output and coarse sizes.

    python bench/training_step.py [--threads 2] [--presets cpu,paper] [--repeats 5] [--quick]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from _common import REPO, crop_sizes, machine_note, matmul_gflops, random_crop
from kitti_io.provenance import write_report
from vpcnet.losses import chamfer_l1, completion_loss, emd_assignment
from vpcnet.model import pad_batch
from vpcnet.zoo import build_model, config_for

PARTS = ("forward", "loss", "backward", "optimizer")


def flops_of_step(model, pts, mask, gt, gtc) -> dict[str, int]:
    from torch.utils.flop_counter import FlopCounterMode

    out = {}
    with FlopCounterMode(display=False) as fc:
        res = model(pts, mask)
    out["forward"] = fc.get_total_flops()
    with FlopCounterMode(display=False) as fc:
        loss = completion_loss(res, gt, gtc, 0.5)["total"]
    out["loss"] = fc.get_total_flops()
    with FlopCounterMode(display=False) as fc:
        loss.backward()
    out["backward"] = fc.get_total_flops()
    model.zero_grad(set_to_none=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default 2, the project machine's cores)")
    ap.add_argument("--presets", default="cpu,paper")
    ap.add_argument("--models", default="vpcnet,pcn")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5, help="timed steps per configuration (paper preset: 2)")
    ap.add_argument("--quick", action="store_true", help="2 timed steps, for a smoke run")
    ap.add_argument("--out", default=str(REPO / "results/bench/training_step.md"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    peak = matmul_gflops(args.threads, repeats=3 if args.quick else 9)
    print(f"matmul: {peak.median:.0f} GFLOP/s (median)", flush=True)

    rows = ["| preset | model | step s | forward s | loss s (EMD / CD) | backward s | optimizer s | "
            "fwd+bwd GFLOP | fwd+bwd bound s | (forward+backward) / bound |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for preset in args.presets.split(","):
        reps = 2 if (args.quick or preset == "paper") else args.repeats
        for name in args.models.split(","):
            torch.manual_seed(0)
            cfg = config_for(name, preset)
            model = build_model(cfg).train()
            opt = torch.optim.Adam(model.parameters(), 1e-4)
            rng = np.random.default_rng(5)
            pts, mask = pad_batch([random_crop(rng, k) for k in crop_sizes(rng, args.batch)])
            gt = torch.from_numpy(np.stack([random_crop(rng, cfg.num_output) for _ in range(args.batch)]))
            gtc = torch.from_numpy(np.stack([random_crop(rng, cfg.num_coarse) for _ in range(args.batch)]))
            times = {p: [] for p in PARTS}
            for i in range(reps + 1):  # the first step warms up and is not kept
                t0 = time.perf_counter()
                out = model(pts, mask)
                t1 = time.perf_counter()
                loss = completion_loss(out, gt, gtc, 0.5)["total"]
                t2 = time.perf_counter()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                t3 = time.perf_counter()
                opt.step()
                t4 = time.perf_counter()
                if i:
                    for p, t in zip(PARTS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                        times[p].append(t)
                print(f"  {preset} {name} step {i}: {t4 - t0:.3f} s", flush=True)
            med = {p: float(np.median(v)) for p, v in times.items()}
            # the loss's two terms, timed apart on the last outputs (with autograd, as in the step)
            t0 = time.perf_counter()
            emd_assignment(out.coarse, gtc).mean()
            t_emd = time.perf_counter() - t0
            t0 = time.perf_counter()
            chamfer_l1(out.dense, gt).mean()
            if out.refined is not None:
                chamfer_l1(out.refined, gt).mean()
            t_cd = time.perf_counter() - t0
            fl = flops_of_step(model, pts, mask, gt, gtc)
            net = fl["forward"] + fl["backward"]
            row_peak = matmul_gflops(args.threads, repeats=5)
            bound = net / (max(peak.median, row_peak.median) * 1e9)
            total = sum(med.values())
            rows.append(f"| {preset} | {name} | {total:.3f} | {med['forward']:.3f} | {med['loss']:.3f} ({t_emd:.3f} / "
                        f"{t_cd:.3f}) | "
                        f"{med['backward']:.3f} | {med['optimizer']:.4f} | {net / 1e9:.1f} | {bound:.3f} | "
                        f"{(med['forward'] + med['backward']) / bound:.1f} |")
            print(rows[-1], flush=True)
    md = ["# One training step (batch %d): forward, loss, backward, optimizer" % args.batch, "",
          *machine_note(args.threads, peak),
          "- inputs: sizes log-uniform in 64-1024 points; ground truth random in the car box; Adam; loss weight 0.5; "
          "seeded random initialisation", "",
          "Medians over the timed steps (one warm-up step first). 'loss' is `completion_loss`: exact-assignment EMD "
          "(scipy linear_sum_assignment, O(Nc^3), sequential) on the coarse cloud plus CD-L1 on the dense (and "
          "refined) cloud; its EMD / CD split is timed apart on the same outputs. The forward includes the refiner's "
          "FPS (fpsample, sequential). The bound covers only the matmul FLOPs of forward and backward "
          "(FlopCounterMode) at the better of the matmul rate above and one measured after the configuration's steps; "
          "training-mode BN, max-pool backward, elementwise work, the loss and the optimizer are outside it.", "",
          *rows]
    write_report(args.out, md, vars(args), [sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
