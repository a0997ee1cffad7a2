"""Completion of crops: the methods (networks, ``NAME@WEIGHTS``, plugins, ``files:``, the templates and
``NAME+fit``), the batched and cached completer, the fixed template car, and the fit of a completion to its points.
"""
