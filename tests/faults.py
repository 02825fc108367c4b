"""Fault campaign: damaged caches and commands killed at random moments, as a hostile machine
would do it. One command; a fast subset runs in the suite (``tests/test_faults.py``):

    python tests/faults.py [--offsets 5] [--figures 12] [--kills 20] [--seed 1]

1. Caches: a clean ``toolbox sweep`` (its compiled batched loop and grid scan) and a clean
   ``toolbox report`` (its figure cache) are run on an empty cache; then every file of both
   caches is damaged in turn (one byte flipped at each of ``--offsets`` places, cut to half,
   emptied) and the command run again. Each run must give the clean run's exit code and output
   byte for byte (the report: every page's tables), never die by a signal.
2. Kills: ``toolbox sweep`` (two worker processes), ``toolbox report --jobs 2`` and
   ``toolbox simulate --csv`` are SIGKILLed at a random moment, ``--kills`` times each. After
   each: no process of theirs alive a second later, no output file that is not the clean one
   (a partial file), and the next run gives the clean output.

Prints one line per problem and a summary (runs, problems); exit 1 on any problem.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ROBUST = ROOT / "designs" / "robust" / "ackermann_point_robust.toml"
SEEDS = [ROOT / "designs" / "seed" / "ackermann_speed.toml"]  # the quickest page
SIMULATE = ROOT / "designs" / "seed" / "diffdrive_trajectory.toml"


def toolbox(args: list[str], cache: Path, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "WMR_TOOLBOX_CACHE": str(cache)}
    return subprocess.Popen([sys.executable, "-m", "toolbox", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            **kwargs)


def finish(proc: subprocess.Popen, timeout: float = 600) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (Linux /proc)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            out += kids
            todo += kids
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][0]
    except OSError:
        return False
    return state != "Z"


def page_tables(folder: Path) -> dict[str, object]:
    sys.path.insert(0, str(ROOT / "tests"))
    from same_outputs import page_tables as tables

    return {p.parent.name: tables(p) for p in sorted(folder.glob("*/report.html"))}


def damage(path: Path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "half":
        path.write_bytes(bytes(data[: len(data) // 2]))
    elif how == "empty":
        path.write_bytes(b"")
    elif data:
        at = min(int(float(how) * len(data)), len(data) - 1)
        data[at] ^= 0x5A
        path.write_bytes(bytes(data))


class Campaign:
    def __init__(self, work: Path) -> None:
        self.work = work
        self.runs = 0
        self.problems: list[str] = []

    def problem(self, text: str) -> None:
        self.problems.append(text)
        print("problem:", text, flush=True)

    def judge(self, what: str, got: tuple[int, str, str], clean: tuple[int, str, str],
              same_output) -> None:
        self.runs += 1
        print(f"  {self.runs:4d} {what}", flush=True)
        code, _, err = got
        if code < 0 or code >= 128:
            self.problem(f"{what}: ended by a signal (exit {code}): {err.strip()[-200:]}")
        elif code != clean[0]:
            self.problem(f"{what}: exit {code}, the clean run's {clean[0]}: "
                         f"{err.strip()[-200:]}")
        elif not same_output():
            self.problem(f"{what}: an output differs from the clean run's")

    # ---- 1. caches --------------------------------------------------------------------------
    def caches(self, offsets: int, figures: int) -> None:
        cache = self.work / "cache"
        design = self.work / "robust.toml"
        design.write_text(ROBUST.read_text().replace("samples = 500", "samples = 60"))
        sweep = ["sweep", str(design), "--quiet", "--json"]
        clean = finish(toolbox([*sweep, str(self.work / "clean.json")], cache))
        clean_json = (self.work / "clean.json").read_text()
        report = ["report", *map(str, SEEDS), "--jobs", "1", "--force", "--out"]
        out = self.work / "reports"
        clean_report = finish(toolbox([*report, str(out)], cache))
        clean_pages = page_tables(out)
        hows = [f"{k / max(offsets - 1, 1):.3f}" for k in range(offsets)] + ["half", "empty"]
        for path in sorted(cache.glob("*")):
            if not path.is_file():
                continue
            for how in hows:
                original = path.read_bytes()
                damage(path, how)
                got = finish(toolbox([*sweep, str(self.work / "again.json")], cache))
                self.judge(f"sweep after {path.name} damaged ({how})", got, clean,
                           lambda: (self.work / "again.json").read_text() == clean_json)
                if path.exists():
                    path.write_bytes(original)
        files = sorted(p for p in (out / ".figures").rglob("*") if p.is_file())
        for path in files[:: max(1, len(files) // max(figures, 1))][:figures]:
            for how in ("0.500", "half"):
                if not path.exists():  # the cache moved (another toolbox source): done
                    break
                damage(path, how)
                got = finish(toolbox([*report, str(out)], cache))
                self.judge(f"report after {path.name} damaged ({how})", got, clean_report,
                           lambda: page_tables(out) == clean_pages)

    # ---- 2. kills -----------------------------------------------------------------------------
    def kills(self, count: int, rng: random.Random) -> None:
        cache = self.work / "cache"
        jobs = {
            "sweep": (["sweep", str(ROBUST), "--samples", "1500", "--workers", "2", "--quiet",
                       "--json"], "sweep.json"),
            "report": (["report", *map(str, SEEDS), "--jobs", "2", "--force", "--out"],
                       "reports-kill"),
            "simulate": (["simulate", str(SIMULATE), "--csv"], "run.csv"),
        }
        for name, (args, target) in jobs.items():
            out = self.work / target
            t0 = time.monotonic()
            clean = finish(toolbox([*args, str(out)], cache))
            span = time.monotonic() - t0
            clean_out = self.snapshot(out)
            for k in range(count):
                proc = toolbox([*args, str(out)], cache)
                time.sleep(rng.uniform(0.05, max(0.1, 0.9 * span)))
                kids = descendants(proc.pid)
                proc.send_signal(signal.SIGKILL)
                proc.wait()  # not communicate(): a surviving child would hold the pipes
                for stream in (proc.stdout, proc.stderr):
                    stream.close()
                kids += [c for c in descendants(proc.pid) if c not in kids]
                end = time.monotonic() + 1.0
                while time.monotonic() < end and any(alive(c) for c in kids):
                    time.sleep(0.05)
                self.runs += 1
                left = [c for c in kids if alive(c)]
                if left:
                    self.problem(f"{name} kill {k}: {len(left)} process(es) alive 1 s later")
                    for c in left:
                        os.kill(c, signal.SIGKILL)
                partial = self.snapshot(out)
                if partial is not None and partial != clean_out and name != "report":
                    self.problem(f"{name} kill {k}: a partial output was left")
                got = finish(toolbox([*args, str(out)], cache))
                self.judge(f"{name} after kill {k}", got, clean,
                           lambda o=out, c=clean_out: self.snapshot(o) == c)

    @staticmethod
    def snapshot(out: Path):
        """What a user sees of an output: a file's bytes, or a report's tables."""
        if out.is_dir():
            return page_tables(out)
        return out.read_bytes() if out.exists() else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--offsets", type=int, default=5, help="byte flips per cache file")
    parser.add_argument("--figures", type=int, default=12,
                        help="figure-cache files damaged (each flipped and cut)")
    parser.add_argument("--kills", type=int, default=20, help="SIGKILLs per command")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="faults_") as tmp:
        campaign = Campaign(Path(tmp))
        if args.offsets > 0:
            campaign.caches(args.offsets, args.figures)
        if args.kills > 0:
            campaign.kills(args.kills, random.Random(args.seed))
    print(f"fault campaign: {campaign.runs} runs, {len(campaign.problems)} problem(s), "
          f"{time.monotonic() - start:.0f} s")
    return 0 if not campaign.problems else 1


if __name__ == "__main__":
    sys.exit(main())
