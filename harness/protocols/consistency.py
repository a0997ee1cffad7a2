"""Do the completions of one vehicle agree across views? The bias a pair of completions puts into registration.

The follow score (:mod:`harness.protocols.follow`) asks whether a completion moves with its own crop's points. A
registration of two completions of one car needs something else: that they agree with each other once the true
motion is applied. Here each pair of crops of a track (frames a, b) is scored with the labelled motion
``T_gt`` (:func:`harness.metrics.rotations.gt_motion`; the labels serve as the truth of the measurement, as in
every error of the harness, never as an input of a method):

- ``cd_truth``: the symmetric Chamfer distance CD-L1 (metres; :func:`vpcnet.metrics.chamfer_l1`, the mean of the
  two one-sided mean nearest-neighbour distances) between ``T_gt`` applied to cloud a and cloud b: 0 when the two
  clouds are one shape placed where the car is in both frames;
- ``bias_deg`` / ``bias_m``: the rotation (deg) and translation (m) errors of the yaw-only ICP that the fine stage
  of the two-stage protocol runs (:func:`harness.protocols.scan_to_model.refine_from`, gates ``GATES``,
  point-to-point), started **at the truth**: how far the two clouds pull a solver away from the right answer when
  no basin has to be found. A registration error above it came from the solver's start (a wrong basin, a flip);
  an error that the bias already holds comes from the completions themselves.

The same numbers for the partial crops (``model = partial``) give the baseline: two partial views of one car
see different sides, so their best overlap is not at the truth either.
"""
from __future__ import annotations

import numpy as np

from harness.metrics.rotations import rotation_error_deg, translation_error
from vpcnet.metrics import chamfer_l1

__all__ = ["GATES", "pair_consistency", "chamfer_l1"]

#: the correspondence gates (metres) of the ICP from the truth: the two-stage protocol's fine schedule
GATES = (0.5, 0.2, 0.1, 0.05)


def pair_consistency(cloud_a: np.ndarray, cloud_b: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray,
                     gates: tuple[float, ...] = GATES, max_iter: int = 100) -> dict:
    """The consistency numbers of one pair (module docstring).

    Args:
        cloud_a: (N, >=3) the cloud of frame a, velodyne frame a; cloud_b: (M, >=3) of frame b, velodyne frame b.
        R_gt, t_gt: (3, 3), (3,) the labelled motion a -> b.

    Returns:
        ``{"cd_truth": m, "bias_deg": deg, "bias_m": m}``.
    """
    from harness.protocols.scan_to_model import refine_from

    a = np.asarray(cloud_a, dtype=np.float64)[:, :3]
    b = np.asarray(cloud_b, dtype=np.float64)[:, :3]
    R_gt = np.asarray(R_gt, dtype=np.float64)
    t_gt = np.asarray(t_gt, dtype=np.float64).reshape(3)
    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = R_gt, t_gt
    res = refine_from(a, b, T0, tuple(gates), max_iter)
    return {"cd_truth": chamfer_l1(a @ R_gt.T + t_gt, b), "bias_deg": rotation_error_deg(res.R, R_gt),
            "bias_m": translation_error(res.t, t_gt)}
