"""The old import path of :mod:`harness.metrics.mmd_bounds` (issue 32 step 8), kept for one release:
importing it gives that module itself, private names and monkeypatching included. Import the new path."""
import sys

from harness.metrics import mmd_bounds as _module

sys.modules[__name__] = _module
