"""Analysis of a design's feedback loops: loops, margins, self-checks, tuning, plots, check.

Every module here imports python-control lazily (inside functions): ``toolbox --help`` and the
simulator never pay for it.
"""
