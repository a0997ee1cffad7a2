"""Markdown, figures and the tables of ``harness tables``, from what the protocols wrote: no registration,
completion or ICP runs here.
"""
