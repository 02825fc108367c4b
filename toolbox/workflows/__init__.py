"""Workflows: what a command does with a design, above every analysis.

``run`` (simulate a design), ``check`` (every requirement, with the data it was judged on),
``compare`` (polar+PID against the MPC). The report and the commands call these; nothing
below this layer imports them.
"""
