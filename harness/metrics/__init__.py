"""Pure numbers, no files and no runs: rotation and translation errors, box and shape metrics, the overlap
ratio's visible surfaces, track-resampled statistics, MMD, registration statistics over pairs tables, verdicts.
"""
