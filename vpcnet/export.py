"""Export a training checkpoint as shipped weights (``vpcnet export``).

The weights are saved with floats in fp16 (:func:`vpcnet.weights.save_weights`), after "precise BN"
(:func:`vpcnet.train.recalibrate_batchnorm`) when the network has batch norm. A JSON of the same stem
beside them records where they came from: name, model, preset, steps, the training and model
configurations, the checkpoint's and the weights' sha256, the storage, the BN recalibration, the export
command and, from the run folder when there, the training command and versions (``run.json``), the
training seconds (``train_log.csv``) and the final validation (``val_log.csv``).
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pandas as pd
import torch

from kitti_io.atomic import atomic_write_json
from kitti_io.errors import DataError
from kitti_io.provenance import command_line, file_sha256

from .data import load_split
from .train import TrainConfig, load_checkpoint, recalibrate_batchnorm
from .weights import load_model, save_weights

BN_SEED = 777  # seed of the recalibration batches, recorded in the JSON


def export_weights(checkpoint: str | Path, out: str | Path, name: str | None = None,
                   bn_batches: int = 200, merge: str | None = None) -> tuple[Path, dict]:
    """Write the weights of a ``vpcnet train`` checkpoint to ``out`` and their JSON beside it.

    Args:
        checkpoint: ``RUN/checkpoint.pt``; its folder is read for ``run.json`` and the logs.
        name: stored in the weights (default ``<model>_<preset>``).
        bn_batches: training batches that re-estimate the batch-norm statistics, under the refiner input the
            network trained with (before ``merge`` switches it); 0 keeps them.
        merge: VPC-Net's refiner merge at inference, ``"fps"``, ``"thin"`` or ``"swap"``, or ``"dense"``: the
            dense points alone, no input point in the output (``refine_with_input=False``, the paper's KITTI
            setting) (default None: as trained).
            It has no weights of its own, so a network trained with one can be shipped with the other;
            the JSON records both (``train_config.refiner_input``, ``model_config.merge``).

    Returns:
        (the weights path, the metadata written to its ``.json``).

    Raises:
        DataError: ``out`` is the checkpoint itself, the checkpoint does not load or is a weights file
            (no training configuration), or ``out`` or its JSON cannot be written.
    """
    if Path(out).resolve() == Path(checkpoint).resolve():
        raise DataError(out, "is the checkpoint itself; write the weights to another file")
    model, info = load_model(checkpoint)
    state = load_checkpoint(checkpoint)
    if "train_config" not in state or "step" not in state:
        raise DataError(checkpoint, "a weights file, not a training checkpoint (no train_config); "
                                    "export reads RUN/checkpoint.pt of vpcnet train")
    cfg = TrainConfig.from_dict(json.loads(state["train_config"]))
    name = name or f"{cfg.model}_{cfg.preset}"
    if merge is not None and (not hasattr(model.config, "merge") or not model.config.refiner
                              or not model.config.refine_with_input):
        raise DataError(checkpoint, "--merge applies to a VPC-Net whose refiner samples from input + dense "
                                    "points; this network has no such merge")
    recalibrate = bn_batches > 0 and any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm)
                                         for m in model.modules())
    if recalibrate:
        # Under the refiner input the network trained with, before --merge switches it: the layers after each
        # BN learned that input's statistics. Re-estimated under the new merge instead, the fps-trained
        # weights lost 2.7-2.9% of validation CD-L1 with the dense points alone (12.59 against 12.24 at
        # 8,000 steps, 13.17 against 12.82 at 4,000; results/training/refiner_merge/dense_4k_bn_under_dense,
        # made at 7c15ae8 with the weights exported so, against refiner_merge/table.md).
        recalibrate_batchnorm(model, load_split(cfg.data, "train"), cfg, bn_batches, seed=BN_SEED)
    if merge is not None:
        model.config = (dataclasses.replace(model.config, refine_with_input=False) if merge == "dense"
                        else dataclasses.replace(model.config, merge=merge))
        info = {**info, "model_config": model.config.to_dict()}
    try:
        path = save_weights(model, out, name)
    except OSError as e:
        raise DataError(out, f"cannot write: {e.strerror or e}") from None
    meta = {"name": name, "model": cfg.model, "preset": cfg.preset, "steps": int(state["step"]),
            "train_config": cfg.to_dict(), "model_config": info["model_config"],
            "checkpoint_sha256": info["sha256"], "weights_sha256": file_sha256(path), "storage": "float16",
            "bn_recalibration": {"batches": bn_batches, "seed": BN_SEED, "split": "train"} if recalibrate else None,
            "export_command": command_line(), **training_record(Path(checkpoint).parent)}
    try:
        atomic_write_json(path.with_suffix(".json"), meta)
    except OSError as e:
        raise DataError(path.with_suffix(".json"), f"cannot write: {e.strerror or e}") from None
    return path, meta


def training_record(run: Path) -> dict:
    """What a run folder says about its training, for the weights' JSON: ``training_command`` and
    ``training_versions`` (``run.json``), ``training_seconds`` (last row of ``train_log.csv``) and
    ``final_validation`` (last row of ``val_log.csv``), each only when its file is there."""
    record = {}
    if (run / "run.json").is_file():
        r = json.loads((run / "run.json").read_text())
        record["training_command"] = r.get("command")
        record["training_versions"] = r.get("versions")
    if (run / "train_log.csv").is_file():
        record["training_seconds"] = float(pd.read_csv(run / "train_log.csv")["seconds"].iloc[-1])
    if (run / "val_log.csv").is_file():
        record["final_validation"] = pd.read_csv(run / "val_log.csv").iloc[-1].to_dict()
    return record
