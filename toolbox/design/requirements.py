"""The ``[requirements]`` section of a design file (checked by ``toolbox check``)."""

from __future__ import annotations

from toolbox.design.tomlread import Table


def parse_requirements(table: Table, kind: str) -> None:
    """Not available yet: any key in ``[requirements]`` is reported as unknown."""
    table.finish()
    return None
