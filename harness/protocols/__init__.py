"""The measurements: registration (adjacent or ``--interval`` pairs; completed, scan-to-model and two-stage;
the pair task and the ICP back-ends), ``--compare``, several sequences, pose, shape, completeness,
robustness, follow, and the export of crops for other networks.
"""
