"""The old import path of :mod:`harness.completion.template` (issue 32 step 8), kept for one release:
importing it gives that module itself, private names and monkeypatching included. Import the new path."""
import sys

from harness.completion import template as _module

sys.modules[__name__] = _module
