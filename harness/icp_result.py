"""The old import path of :mod:`harness.protocols.icp_result` (issue 32 step 8), kept for one release:
importing it gives that module itself, private names and monkeypatching included. Import the new path."""
import sys

from harness.protocols import icp_result as _module

sys.modules[__name__] = _module
