"""One design of a report run, as the index shows it (read back from its ``results.json``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Entry:
    """One design of a run, as the index shows it."""

    name: str
    slug: str
    design_file: str
    status: str
    status_reason: str
    kind: str | None
    date_utc: str
    skipped: bool = False
    in_run: bool = True
    seconds: float = 0.0
    stages: tuple[tuple[str, float], ...] = ()  # (stage, seconds) of this run, in order
    worst_margin: str = ""
    final_error: str = ""
    # (stage, message, internal): internal when the stage ended in a traceback (a bug), else
    # a user error (the one-line message every command gives for this design)
    failures: tuple[tuple[str, str, bool], ...] = ()
    warnings: tuple[str, ...] = ()

    @classmethod
    def from_results(cls, data: dict, *, skipped: bool, in_run: bool = True,
                     seconds: float = 0.0, stages: tuple[tuple[str, float], ...] = ()
                     ) -> Entry:
        failures = data.get("failures")
        failures = failures if isinstance(failures, dict) else {}
        headline = data.get("headline") or {}
        return cls(name=str(data.get("name", data.get("slug", "?"))),
                   slug=str(data.get("slug", "?")),
                   design_file=str(data.get("design_file", "")),
                   status=str(data.get("status", "error")),
                   status_reason=str(data.get("status_reason", "")),
                   kind=data.get("kind"),
                   date_utc=str(data.get("provenance", {}).get("date_utc", "")),
                   skipped=skipped, in_run=in_run, seconds=seconds, stages=stages,
                   failures=tuple((str(stage), str(f.get("message", "")),
                                   bool(f.get("detail")))
                                  for stage, f in failures.items()
                                  if isinstance(f, dict) and not f.get("unavailable")),
                   warnings=tuple(str(w) for w in data.get("warnings", ()) or ()),
                   worst_margin=str(headline.get("worst_margin", "")),
                   final_error=str(headline.get("final_error", "")))

    @property
    def exit_code(self) -> int:
        """This design's part of the run's exit status (``toolbox.errors.ExitCode``): 3 an
        internal error in a stage, 2 a user error, 1 a failing requirement or run, else 0."""
        from toolbox.errors import ExitCode

        if any(internal for _, _, internal in self.failures):
            return ExitCode.INTERNAL
        if self.status == "error":
            return ExitCode.BAD_INPUT
        if self.status == "pass":
            return ExitCode.OK
        return ExitCode.FAILED
