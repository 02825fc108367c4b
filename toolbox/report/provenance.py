"""Provenance of a report: what produced it, so that it can be reproduced.

Toolbox version and source hash, the git commit (where the toolbox sits in a git work tree),
the design file's SHA-256, package versions, platform and date (UTC).
"""

from __future__ import annotations

import hashlib
import platform
import subprocess
from datetime import UTC, datetime
from functools import cache
from importlib import metadata
from pathlib import Path

PACKAGES = ("numpy", "scipy", "matplotlib", "casadi", "control")


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def toolbox_root() -> Path:
    """The folder of the ``toolbox`` package."""
    import toolbox

    return Path(toolbox.__file__).resolve().parent


@cache
def source_hash() -> str:
    """SHA-256 over every ``.py`` file of the toolbox package (relative path and bytes).

    Any change in the code that computes a report changes it, so cached reports are redone.
    """
    root = toolbox_root()
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()


@cache
def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@cache
def git_commit() -> str | None:
    """``<sha>`` or ``<sha>+dirty`` of the work tree holding the toolbox; None outside git."""
    root = toolbox_root().parent
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10, check=True).stdout.strip()
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                 "--", "toolbox"],
                                capture_output=True, text=True, timeout=10, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    if not sha:
        return None
    return f"{sha}+dirty" if status.strip() else sha


def provenance(design_path: str | Path) -> dict[str, object]:
    """Everything needed to reproduce a report of the design at ``design_path``."""
    from toolbox import __version__

    path = Path(design_path)
    return {
        "toolbox_version": __version__,
        "toolbox_source_sha256": source_hash(),
        "git_commit": git_commit(),
        "design_file": str(path),
        "design_sha256": file_sha256(path) if path.is_file() else None,
        "packages": package_versions(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "date_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
