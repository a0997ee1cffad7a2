"""What a protocol reads: crops of a sequence (:mod:`harness.inputs.crops`), the boxes they are completed in
(:mod:`harness.inputs.box_sources`: gt, noisy, estimated, detected; :mod:`harness.inputs.detection`,
:mod:`harness.inputs.box_fit`), and the MMD reference shapes (:mod:`harness.inputs.references`).

``harness.inputs`` was the crops module before the wings (issue 32): its names stay importable from here for
one release; import them from :mod:`harness.inputs.crops`.
"""
from harness.inputs.crops import CropSet, load_crops, parse_frames, require_pairs, require_tracks

__all__ = ["CropSet", "load_crops", "parse_frames", "require_pairs", "require_tracks"]
