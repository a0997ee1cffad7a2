"""The old import path of :mod:`harness.protocols.scan_to_model` (issue 32 step 8), kept for one release:
importing it gives that module itself, private names and monkeypatching included. Import the new path."""
import sys

from harness.protocols import scan_to_model as _module

sys.modules[__name__] = _module
