"""Skipping unchanged designs: a report is redone only when its inputs' content hash changes.

The inputs of a report are the design file's bytes, the toolbox version and source, the versions
of the packages that compute and draw it, and the report format. Computing the key needs no heavy
import, so that a rerun with nothing changed takes a fraction of a second per design.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from toolbox.report.provenance import file_sha256, package_versions, source_hash

FORMAT = 2  # bump when the page or results.json layout changes
PAGE_NAME = "report.html"
RESULTS_NAME = "results.json"


def input_key(design_path: str | Path) -> str:
    """SHA-256 of everything a report of ``design_path`` depends on."""
    from toolbox import __version__

    parts = {
        "format": FORMAT,
        "design_sha256": file_sha256(design_path),
        "toolbox_version": __version__,
        "toolbox_source_sha256": source_hash(),
        "packages": package_versions(),
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def read_results(results_path: Path) -> dict | None:
    """The ``results.json`` of an earlier run, or None when missing or unreadable."""
    try:
        data = json.loads(results_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def is_current(page_path: Path, results_path: Path, key: str) -> dict | None:
    """The earlier results when the page and results exist and were made from ``key``."""
    if not page_path.is_file():
        return None
    data = read_results(results_path)
    if data is None or data.get("input_key") != key:
        return None
    return data


def fingerprint(obj: object) -> str:
    """A text that changes whenever any number of ``obj`` changes (dataclasses, arrays, ...).

    Floats by ``repr`` (exact), arrays by dtype, shape and bytes; used to share the figures of
    identical loops between designs.
    """
    import dataclasses

    import numpy as np

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        inner = ",".join(f"{f.name}={fingerprint(getattr(obj, f.name))}"
                         for f in dataclasses.fields(obj))
        return f"{type(obj).__name__}({inner})"
    if isinstance(obj, np.ndarray):
        digest = hashlib.sha256(np.ascontiguousarray(obj).tobytes()).hexdigest()
        return f"array({obj.dtype},{obj.shape},{digest})"
    if isinstance(obj, (list, tuple)):
        return "[" + ",".join(fingerprint(v) for v in obj) + "]"
    if isinstance(obj, dict):
        return "{" + ",".join(f"{k!r}:{fingerprint(v)}" for k, v in sorted(obj.items())) + "}"
    return repr(obj)


class FigureCache:
    """PNGs of figures that depend only on their fingerprint, shared by the designs of a run.

    Kept under ``<out>/.figures/<source hash>/``: a change of the toolbox source starts a new
    folder (older ones are removed), so a figure is never reused across code that draws it
    differently. Writes are atomic: parallel workers may race, never corrupt. Each PNG's
    SHA-256 is kept beside it and checked before it is used: a damaged file (truncated, a
    flipped byte) is drawn again and replaced, never embedded.
    """

    def __init__(self, out: str | Path) -> None:
        from importlib import metadata

        self.root = Path(out) / ".figures"
        self.folder = self.root / source_hash()[:20]
        self.salt = f"{FORMAT}:{metadata.version('matplotlib')}"

    def prune(self) -> None:
        """Remove the folders of other toolbox sources."""
        import shutil

        if self.root.is_dir():
            for old in self.root.iterdir():
                if old != self.folder:
                    shutil.rmtree(old, ignore_errors=True)

    def png(self, what: str, make) -> tuple[bytes, list[str]]:
        """(PNG, layout problems) of ``what`` (a fingerprint), made by ``make()`` when not
        cached yet; the problems are kept beside the PNG (the page records them)."""
        from toolbox.outputs import atomic_write_bytes, atomic_write_text

        key = hashlib.sha256(f"{self.salt}:{what}".encode()).hexdigest()
        path = self.folder / f"{key}.png"
        notes = path.with_suffix(".json")
        try:
            data, meta = path.read_bytes(), json.loads(notes.read_text(encoding="utf-8"))
            if isinstance(meta, dict) and meta.get("sha256") == hashlib.sha256(data).hexdigest():
                return data, [str(p) for p in meta.get("problems", [])]
        except (OSError, ValueError):
            pass
        data, problems = make()
        self.folder.mkdir(parents=True, exist_ok=True)
        # the PNG first, then its notes: a notes file never vouches for a PNG not yet written
        atomic_write_bytes(path, data)
        atomic_write_text(notes, json.dumps({"sha256": hashlib.sha256(data).hexdigest(),
                                             "problems": list(problems)}))
        return data, list(problems)
