"""One exception tree for the toolbox; the CLI maps its branches to exit codes."""

from __future__ import annotations


class ToolboxError(Exception):
    """Root of every error the toolbox raises on purpose."""


class DesignError(ToolboxError, ValueError):
    """A design file, or a value given in place of one, is not what is expected.

    The message reads ``<file>: <dotted.key> must <rule>, got <value>``.
    """

    def __init__(self, where: str, key: str, rule: str, got: object = None) -> None:
        self.where = where
        self.key = key
        self.rule = rule
        self.got = got
        text = f"{where}: {key} {rule}" if key else f"{where}: {rule}"
        if got is not None:
            text += f", got {got!r}"
        super().__init__(text)


class ParameterError(ToolboxError, ValueError):
    """A physical parameter is out of range (e.g. a negative mass)."""


class SimulationError(ToolboxError, RuntimeError):
    """A simulation could not be carried out (not a divergence: that is a result)."""


class SolverError(ToolboxError, RuntimeError):
    """A numerical solver (CasADi, IPOPT, a QP solver) failed; chained from the backend error."""
