"""harness: what completion buys a downstream task, measured as in the VPC-Net paper.

Modules (library first; :mod:`harness.cli` is the thin ``harness`` command):

- :mod:`harness.registration`: adjacent-frame pairs registered on partial and on completed crops
  (``run_registration``), pairs.csv / summary.json / summary.md / figures; resumable, parallel ICP.
- :mod:`harness.compare`: the same with completions in gt, noisy, estimated and detected boxes, and the template.
- :mod:`harness.multi`: several sequences in one run (``--seq a,b`` / ``sim_00..sim_03``), pooled summary.
- :mod:`harness.executor`: the one interface the pair ICP runs through (local pool or Dask ``--scheduler``).
- :mod:`harness.timing`: wall time and peak memory per stage (``timings.json``, ``read_timings``).
- :mod:`harness.pair_task`: one pair's ICP on both inputs, the light entry point of the ICP workers.
- :mod:`harness.completeness`: the overlap ratio R_o = S_p / S_c of each crop (``run_completeness``).
- :mod:`harness.rotations`: rotation / translation errors and the ground-truth motion from two boxes.
- :mod:`harness.icp`: centred point-to-point ICP (Open3D) under the published protocol.
- :mod:`harness.box_sources`: the boxes completions are made in, one class per source in a registry (gt, noisy,
  estimated, detected).
- :mod:`harness.template`: the fixed template car of the ``template`` baseline.
- :mod:`harness.completions`: completion of crops, batched and cached on disk.
- :mod:`harness.inputs`, :mod:`harness.report`, :mod:`harness.figures`: crops and pairs, Markdown, plots.
"""
