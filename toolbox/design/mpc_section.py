"""The ``[control.mpc]`` section of a design file."""

from __future__ import annotations

from toolbox.design.tomlread import Table


def parse_mpc(table: Table, kind: str, dt: float) -> None:
    """Not available yet: any key in ``[control.mpc]`` is reported as unknown."""
    table.finish()
    return None
