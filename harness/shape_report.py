"""The old import path of :mod:`harness.reports.shape_report` (issue 32 step 8), kept for one release:
importing it gives that module itself, private names and monkeypatching included. Import the new path."""
import sys

from harness.reports import shape_report as _module

sys.modules[__name__] = _module
