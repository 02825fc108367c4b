"""Design reports: each design becomes one self-contained HTML page and a ``results.json``.

``build_reports(paths, out)`` (in ``build.py``) is the entry point behind ``toolbox report``.
Kept import-light: importing this package costs nothing; the heavy work happens per design.
"""
