"""The old import path of :mod:`harness.runs.run_context` (issue 32 step 8), kept for one release:
importing it gives that module itself, private names and monkeypatching included. Import the new path."""
import sys

from harness.runs import run_context as _module

sys.modules[__name__] = _module
