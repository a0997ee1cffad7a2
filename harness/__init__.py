"""harness: what completion buys a downstream task, measured as in the VPC-Net paper.

The package is in wings, each a subpackage, in the order the pipeline runs (crops -> boxes -> completion ->
protocol -> metrics -> report); a wing imports only the wings below it (tests/test_import_contract.py):

- :mod:`harness.cli`: the thin ``harness`` command (``options``: the checks of its values; ``pose``).
- :mod:`harness.protocols`: the measurements: ``registration`` (with ``pair_task``, the ICP back-ends ``icp``
  and ``scan_to_model``), ``compare``, ``multi`` (several sequences), ``pose``, ``shape``, ``completeness``,
  ``robustness``, ``follow``, ``export_pcn``.
- :mod:`harness.reports`: summaries, figures and the tables of ``harness tables``, from what the protocols wrote.
- :mod:`harness.completion`: the completion methods, the batched and cached completer, the template car, the fit
  of a completion to its points; :mod:`harness.inputs`: the crops, the box sources (gt, noisy, estimated,
  detected), the detection pipeline, the MMD reference shapes.
- :mod:`harness.runs`: run context, run folder, ICP executor, timings, pair log, sequence list;
  :mod:`harness.geometry`: the one yaw-constrained ICP (``yaw_icp``) the registration and every fit use.
- :mod:`harness.metrics`: pure numbers: rotations, box and shape metrics, overlap, statistics, MMD, verdicts.

The flat module paths of before (``harness.registration``, ``harness.stats``, ...) still import, as the same
modules, for one release.
"""
