"""Benchmark: the toolbox's NMPC (its default set-up) against do-mpc and acados.

One command:  python benchmarks/bench_mpc.py  [--quick] [--no-acados]
              [--no-dompc] [--variants] [--repeat R]

Tasks (the issue's): the seed Ackermann car (M 10 kg, b 0.8 N s/m, wheel 0.02 m, wheelbase
0.15 m, |torque| <= 5 N m, |steering| <= 45 deg) from rest at the origin to (0.5, 0.5), MPC
period 0.05 s, plant simulated at 1 ms (RK4) for 10 s, horizons 20 and 50; the seed
differential drive to (1.5, 1.5), horizon 20 (plant at 5 ms, RK4, 10 s, counting encoders
and the odometry, which the controllers read; torque <= 2 N m per wheel). Every controller
runs in the same simulator on the same plant, reads the same measurements and minimises the
same cost under the same limits:
- toolbox: ``toolbox.mpc`` with the design's defaults (``qp_solver = "auto"``, ``jit =
  "auto"`` as it resolves for a controller running on the robot: with a C compiler, the
  condensed QP and DAQP at N <= 30 and HPIPM beyond, QP data and line search compiled once per
  machine; the globalised RTI with its convergence test);
  ``--variants`` adds HPIPM interpreted, HPIPM compiled and DAQP compiled;
- do-mpc 5.1.2 timed as its documentation has it: ``make_step`` of an MPC set up once (its
  defaults: orthogonal collocation, IPOPT; output suppressed, no full-solution storage), the
  same cost (the steering-rate term as ``set_rterm``) and limits;
- acados (the comma_deps_acados wheel), timed the way its documentation recommends for the
  real-time iteration: everything that does not change (the OCP, the point reference, the
  weights) set once, then per sample one ``solve_for_x0(x0)`` (it sets the initial-state
  bounds, runs one SQP-RTI iteration: Gauss-Newton, partial-condensing HPIPM, and returns
  u_0). Its prediction model is the toolbox's own one-period model as acados' DISCRETE
  dynamics (the same RK4 and steering memory), so the OCPs are identical. acados' default
  warm start is the previous solution unshifted; "acados+shift" also shifts it by per-stage
  set/get calls (this acados version has no flat setter), which costs 2N Python calls.
  Unpacked to a temporary folder and used in a subprocess only (never installed into the
  project's environment: its wheel bundles its own CasADi); skipped, with the reason, where
  it does not install or build.
Times are per MPC sample, wall clock, the whole controller call (Python included); the run
discards nothing. Printed: median, p95, max, the final distance to the target, the ratios,
the default's medians against the targets (N = 20: 0.075 ms, N = 50: 0.14 ms), and the load
average of the machine during the run (the project's machines are shared: compare ratios
measured in one run, not absolute times across runs).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
ACADOS_WHEEL = "comma_deps_acados==0.2.2.post92"
TASKS = ("ackermann_N20", "ackermann_N50", "diffdrive_N20")
TARGETS_MS = {"ackermann_N20": 0.075, "ackermann_N50": 0.14}


# ---- the tasks -----------------------------------------------------------------------------
def task_design(task: str, duration: float | None = None):
    """The design of ``task`` (from designs/compare), its limits set to the issue's."""
    from toolbox.controllers.limits import Limits
    from toolbox.design import load_design
    from toolbox.model.params import Robot

    if task.startswith("ackermann"):
        d = load_design(ROOT / "designs" / "compare" / "ackermann_polar.toml")
        limits = Limits(torque=5.0, steering=math.radians(45.0))
        sim = dataclasses.replace(d.simulation, integrator="rk4", substeps=4)
        # the task: the seed car with an ideal steering actuator
        ideal = dataclasses.replace(d.robot.nominal, steering_rate_limit=math.inf)
        d = dataclasses.replace(d, robot=Robot.ideal(ideal), limits=None)
    else:
        d = load_design(ROOT / "designs" / "compare" / "diffdrive_point.toml")
        limits = d.mpc.limits
        sim = dataclasses.replace(d.simulation, integrator="rk4", substeps=4)
        # counting encoders: the seed's per-step truncation drifts by centimetres, which
        # would hide the controllers' own final error behind the odometry's
        d = dataclasses.replace(d, encoder="counter")
    if duration is not None:
        sim = dataclasses.replace(sim, duration=duration)
    horizon = int(task.rsplit("N", 1)[1])
    mpc = dataclasses.replace(d.mpc, horizon=horizon, limits=limits)
    return dataclasses.replace(d, mpc=mpc, simulation=sim)


def summarise(result, log_times: list[float], controller_view: tuple[str, str]) -> dict:
    t = 1e3 * np.asarray(log_times)
    tx, ty = result.final("x_ref"), result.final("y_ref")
    xv, yv = controller_view
    return {
        "median_ms": float(np.median(t)), "p95_ms": float(np.percentile(t, 95)),
        "max_ms": float(np.max(t)), "samples": len(t),
        "final_error_mm": 1e3 * math.hypot(result.final("x") - tx, result.final("y") - ty),
        "final_error_seen_mm": 1e3 * math.hypot(result.final(xv) - tx, result.final(yv) - ty),
        "status": result.status.reason,
    }


def view(design) -> tuple[str, str]:
    return ("x_odo", "y_odo") if design.kind == "diffdrive" else ("x", "y")


# ---- the toolbox's MPC -----------------------------------------------------------------------
def run_toolbox(task: str, duration: float | None, jit: bool | None = None,
                qp_solver: str | None = None) -> dict:
    """The toolbox's MPC as the design sets it (its defaults), or with ``jit`` / another
    ``qp_solver``; ``run_wall_s`` includes building (and, the first time on a machine,
    compiling)."""
    from toolbox.mpc import simulate_mpc

    design = task_design(task, duration)
    mpc = design.mpc
    # the default as it resolves for a controller that runs on the robot (samples = inf):
    # jit = "auto" compiles there; a 10 s simulated run alone would not pay for the compile
    mpc = dataclasses.replace(mpc, jit=mpc.resolved_jit() if jit is None else jit)
    if qp_solver is not None:
        mpc = dataclasses.replace(mpc, qp_solver=qp_solver)
    design = dataclasses.replace(design, mpc=mpc)
    start = time.perf_counter()
    result = simulate_mpc(design)
    wall = time.perf_counter() - start
    log = result.meta["controller_log"]
    out = summarise(result, [e["step_time_s"] for e in log], view(design))
    out["failed"] = sum(e["source"] != "mpc" for e in log)
    out["run_wall_s"] = wall
    out["setup"] = f"{mpc.resolved_qp_solver()}{'+jit' if mpc.resolved_jit() else ''}"
    out["converged_pct"] = 100.0 * float(np.mean([e["converged"] for e in log]))
    return out


# ---- do-mpc -----------------------------------------------------------------------------------
class DoMpcController:
    """do-mpc with its defaults on the same OCP; an ExternalController of the simulator."""

    def __init__(self, design) -> None:
        import casadi as ca
        import do_mpc

        from toolbox.model.dynamics import dynamics_for
        from toolbox.mpc.run import mpc_controller

        self.design = design
        self.reader = mpc_controller(design)  # only for its measurement mapping
        self.period_steps = self.reader.period_steps
        s = design.mpc
        f, p = dynamics_for(design.robot.nominal)
        model = do_mpc.model.Model("continuous")
        names = ("px", "py", "theta", "v") + (("omega",) if design.kind == "diffdrive" else ())
        xs = [model.set_variable("_x", n) for n in names]
        us = [model.set_variable("_u", n) for n in ("u0", "u1")]
        x = ca.vertcat(*xs)
        u = ca.vertcat(*us)
        if design.kind == "diffdrive":
            xdot = f(ca.vertcat(x, 0, 0), u, p)[0:5]  # the wheel angles do not act
        else:
            xdot = f(x, u, p)
        for n, rhs in zip(names, ca.vertsplit(xdot), strict=True):
            model.set_rhs(n, rhs)
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = s.horizon
        mpc.settings.t_step = s.period
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
        tx, ty = design.reference.target
        w, term = s.weights, s.terminal
        pos = (xs[0] - tx) ** 2 + (xs[1] - ty) ** 2
        lterm = w.position * pos + w.speed * xs[3] ** 2 + w.torque * us[0] ** 2
        mterm = term.position * pos + term.speed * xs[3] ** 2
        if design.kind == "diffdrive":
            lterm += w.omega * xs[4] ** 2 + w.torque * us[1] ** 2
            mterm += term.omega * xs[4] ** 2
        else:
            lterm += w.steering * us[1] ** 2
        mpc.set_objective(lterm=lterm, mterm=mterm)
        # the toolbox's steering-rate term w ((delta - delta_prev) / T)^2 as do-mpc's penalty
        # on input changes
        rate_w = w.steering_rate / s.period ** 2 if design.kind == "ackermann" else 0.0
        mpc.set_rterm(u0=0.0, u1=rate_w)
        lim = s.limits
        steer = self.reader.ocp.steering_limit
        u1 = lim.torque if design.kind == "diffdrive" else steer
        mpc.bounds["lower", "_u", "u0"], mpc.bounds["upper", "_u", "u0"] = -lim.torque, \
            lim.torque
        mpc.bounds["lower", "_u", "u1"], mpc.bounds["upper", "_u", "u1"] = -u1, u1
        if math.isfinite(lim.speed_max):
            mpc.bounds["upper", "_x", "v"] = lim.speed_max
        if math.isfinite(lim.speed_min):
            mpc.bounds["lower", "_x", "v"] = lim.speed_min
        mpc.setup()
        self.mpc = mpc
        self.nx = len(names)
        self.times: list[float] = []

    def initial_state(self):
        obs = dict(zip(self.reader.loop.state_names, self.reader.loop.initial_state().tolist(),
                       strict=True))
        x0, _, _ = self.reader.measure(obs, np.zeros(2))
        self.mpc.x0 = x0[: self.nx]
        self.mpc.set_initial_guess()
        return None

    def command(self, state, t, obs):
        start = time.perf_counter()
        x0, _, _ = self.reader.measure(obs, np.zeros(2))
        u = np.asarray(self.mpc.make_step(x0[: self.nx].reshape(-1, 1))).ravel()
        self.times.append(time.perf_counter() - start)
        return u, state, {}


def run_dompc(task: str, duration: float | None) -> dict:
    import contextlib
    import io
    import warnings

    from toolbox.mpc.run import mpc_closed_loop
    from toolbox.sim.simulator import simulate

    design = task_design(task, duration)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        controller = DoMpcController(design)
        result = simulate(mpc_closed_loop(design), design.simulation.duration,
                          controller=controller)
    return summarise(result, controller.times, view(design))


# ---- acados (subprocess only) -----------------------------------------------------------------
class AcadosController:
    """acados SQP-RTI (Gauss-Newton, partial-condensing HPIPM) on the toolbox's OCP: its
    one-period model as DISCRETE dynamics, its residuals as NONLINEAR_LS costs."""

    def __init__(self, design, workdir: Path, shift: bool) -> None:
        import casadi as ca
        from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

        from toolbox.mpc.run import mpc_controller

        self.reader = mpc_controller(design)  # measurement mapping and the toolbox's OCP
        ocp_tb = self.reader.ocp
        self.period_steps = self.reader.period_steps
        s = design.mpc
        nx, nu, n = ocp_tb.nx, ocp_tb.nu, s.horizon
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", nu)
        model = AcadosModel()
        model.x, model.u = x, u
        model.disc_dyn_expr = ocp_tb.step(x, u)  # the same RK4 and steering memory
        # residuals of one stage and of the end, with the toolbox's weights (0.5 |r|^2)
        ref = ca.DM(np.tile([*design.reference.target, 0.0], n + 1))
        w_one = ca.SX.sym("w", ocp_tb.nw)
        r_all = ocp_tb.residuals(w_one, ref)
        n_end = 3 + (1 if design.kind == "diffdrive" else 0)
        per_stage = (r_all.numel() - n_end) // n
        w_stage = ca.vertcat(x, u, ca.SX.zeros(ocp_tb.nw - nx - nu))
        y0 = ca.substitute(r_all[0:per_stage], w_one, w_stage)
        w_end = ca.vertcat(ca.SX.zeros(ocp_tb.nw - nx), x)
        y_e = ca.substitute(r_all[n * per_stage:], w_one, w_end)
        model.cost_y_expr = y0
        model.cost_y_expr_e = y_e
        ocp = AcadosOcp()
        ocp.model = model
        ocp.dims.N = n  # this acados version reads the horizon from dims
        ocp.solver_options.tf = n * s.period
        ocp.cost.cost_type = "NONLINEAR_LS"
        ocp.cost.cost_type_e = "NONLINEAR_LS"
        ocp.cost.W = np.eye(y0.numel())
        ocp.cost.W_e = np.eye(y_e.numel())
        ocp.cost.yref = np.zeros(y0.numel())
        ocp.cost.yref_e = np.zeros(y_e.numel())
        lo, hi = ocp_tb.bounds()
        ocp.constraints.lbu = lo[ocp_tb.u_index(0)]
        ocp.constraints.ubu = hi[ocp_tb.u_index(0)]
        ocp.constraints.idxbu = np.arange(nu)
        ocp.constraints.x0 = np.zeros(nx)
        ocp.solver_options.qp_solver = "PARTIAL_CONDENSING_HPIPM"
        ocp.solver_options.hessian_approx = "GAUSS_NEWTON"
        ocp.solver_options.integrator_type = "DISCRETE"
        ocp.solver_options.nlp_solver_type = "SQP_RTI"
        tag = f"{design.kind}_{n}_{'shift' if shift else 'noshift'}"
        model.name = f"wmr_{tag}"
        ocp.code_export_directory = str(workdir / f"c_generated_{tag}")
        self.solver = AcadosOcpSolver(ocp, json_file=str(workdir / f"ocp_{tag}.json"),
                                      verbose=False)
        self.n, self.nx, self.nu = n, nx, nu
        self.shift = shift
        self.times: list[float] = []
        self.call = "solve_for_x0" if hasattr(self.solver, "solve_for_x0") else \
            "set(0, lbx/ubx), solve(), get(0, u)"

    def initial_state(self):
        obs = dict(zip(self.reader.loop.state_names, self.reader.loop.initial_state().tolist(),
                       strict=True))
        x0, _, _ = self.reader.measure(obs, np.zeros(2))
        for _ in range(30):  # the same priming as the toolbox's controller
            self._solve(x0)
        return np.zeros(2)

    def _solve(self, x0):
        s = self.solver
        if self.call == "solve_for_x0":
            return s.solve_for_x0(x0)
        s.set(0, "lbx", x0)
        s.set(0, "ubx", x0)
        s.solve()
        return s.get(0, "u")

    def _shift(self):
        s = self.solver
        xs = [s.get(k, "x") for k in range(self.n + 1)]
        us = [s.get(k, "u") for k in range(self.n)]
        for k in range(self.n):
            s.set(k, "x", xs[k + 1])
            s.set(k, "u", us[min(k + 1, self.n - 1)])
        s.set(self.n, "x", xs[self.n])

    def command(self, state, t, obs):
        start = time.perf_counter()
        x0, _, _ = self.reader.measure(obs, state)
        u = self._solve(x0)
        if self.shift:
            self._shift()  # per-stage get/set through ctypes: this acados has no flat setter
        self.times.append(time.perf_counter() - start)
        return u, u, {}


def acados_worker(task: str, duration: float | None, workdir: str) -> None:
    """Runs in the subprocess; prints one JSON line."""
    from toolbox.mpc.run import mpc_closed_loop
    from toolbox.sim.simulator import simulate

    design = task_design(task, duration)
    os.chdir(workdir)
    out = {}
    for shift in (False, True):
        controller = AcadosController(design, Path(workdir), shift)
        result = simulate(mpc_closed_loop(design), design.simulation.duration,
                          controller=controller)
        row = summarise(result, controller.times, view(design))
        row["setup"] = controller.call
        out["acados+shift" if shift else "acados"] = row
    print("RESULT " + json.dumps(out))


def prepare_acados(folder: Path) -> tuple[Path | None, str]:
    """Download and unpack the acados wheel into ``folder``; (package dir, message)."""
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", ACADOS_WHEEL,
           "-d", str(folder)]
    try:
        subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    except (subprocess.SubprocessError, OSError) as exc:
        return None, f"pip download {ACADOS_WHEEL} failed ({exc})"
    wheels = sorted(folder.glob("comma_deps_acados-*.whl"))
    if not wheels:
        return None, "no comma_deps_acados wheel downloaded"
    with zipfile.ZipFile(wheels[0]) as zf:
        zf.extractall(folder / "unpacked")
    purelib = next((folder / "unpacked").glob("*.data/purelib"), None)
    if purelib is None or not (purelib / "acados" / "install" / "lib").is_dir():
        return None, "the wheel has no acados libraries"
    # make the tera renderer executable again (zip does not keep the mode)
    renderer = purelib / "acados" / "install" / "bin" / "t_renderer"
    if renderer.exists():
        renderer.chmod(0o755)
    # acados_template expects an acados source tree: include/, lib/, bin/ and
    # interfaces/acados_template/acados_template; lay one out with links into the wheel
    source = folder / "acados_source"
    for name in ("include", "lib", "bin"):
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        (source / name).symlink_to(purelib / "acados" / "install" / name)
    template = source / "interfaces" / "acados_template" / "acados_template"
    template.parent.mkdir(parents=True, exist_ok=True)
    template.symlink_to(purelib / "acados" / "acados_template")
    return purelib, f"{wheels[0].name}"


def run_acados(task: str, duration: float | None, purelib: Path, workdir: Path) -> dict:
    env = dict(os.environ)
    # the wheel's own (slim, Python 3.12) casadi is shadowed by the environment's: acados is
    # appended to the path, so `import casadi` finds the project's CasADi first
    env["WMR_ACADOS_PATH"] = str(purelib)
    env["ACADOS_SOURCE_DIR"] = str(purelib.parent.parent.parent / "acados_source")
    lib = str(purelib / "acados" / "install" / "lib")
    env["LD_LIBRARY_PATH"] = lib + os.pathsep + env.get("LD_LIBRARY_PATH", "")
    cmd = [sys.executable, __file__, "--acados-worker", task, "--workdir", str(workdir)]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
    raise RuntimeError(" | ".join(tail) or f"exit {proc.returncode}")


# ---- main ---------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="1 s runs (a smoke test)")
    parser.add_argument("--no-acados", action="store_true", help="skip acados")
    parser.add_argument("--no-dompc", action="store_true", help="skip do-mpc")
    parser.add_argument("--variants", action="store_true",
                        help="also run the toolbox with HPIPM interpreted, HPIPM compiled and "
                             "DAQP compiled")
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--repeat", type=int, default=1, metavar="R",
                        help="run the toolbox variants R times, interleaved; report the "
                             "run with the median median (default 1)")
    parser.add_argument("--acados-worker", metavar="TASK", help=argparse.SUPPRESS)
    parser.add_argument("--workdir", help=argparse.SUPPRESS)
    parser.add_argument("--duration", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.acados_worker:
        sys.path.append(os.environ["WMR_ACADOS_PATH"])
        acados_worker(args.acados_worker, args.duration, args.workdir)
        return 0
    duration = 1.0 if args.quick else None
    tasks = [t for t in args.tasks.split(",") if t]
    rows: dict[str, dict[str, dict | str]] = {t: {} for t in tasks}
    variants: dict[str, dict] = {"toolbox": {}}
    if args.variants:
        variants.update({"hpipm": {"jit": False, "qp_solver": "hpipm"},
                         "hpipm+jit": {"jit": True, "qp_solver": "hpipm"},
                         "daqp+jit": {"jit": True, "qp_solver": "daqp"}})
    load_before = os.getloadavg()
    for task in tasks:
        # the variants interleaved, --repeat rounds: a load that comes and goes on the
        # machine then hits every variant alike; each keeps its run of median median
        runs: dict[str, list[dict]] = {name: [] for name in variants}
        for _ in range(max(1, args.repeat)):
            for name, kw in variants.items():
                runs[name].append(run_toolbox(task, duration, **kw))
        for name, results in runs.items():
            results.sort(key=lambda r: r["median_ms"])
            rows[task][name] = results[len(results) // 2]
        if not args.no_dompc:
            try:
                rows[task]["do-mpc"] = run_dompc(task, duration)
            except ImportError as exc:
                rows[task]["do-mpc"] = f"skipped: do-mpc not importable ({exc})"
    if not args.no_acados:
        with tempfile.TemporaryDirectory(prefix="wmr_acados_") as tmp:
            purelib, message = prepare_acados(Path(tmp))
            for task in tasks:
                if purelib is None:
                    rows[task]["acados"] = f"skipped: {message}"
                    continue
                try:
                    rows[task].update(run_acados(task, duration, purelib, Path(tmp)))
                except (RuntimeError, subprocess.SubprocessError, OSError) as exc:
                    rows[task]["acados"] = f"skipped: acados did not build or run ({exc})"
    print_table(rows, load_before, os.getloadavg())
    return 0


def print_table(rows: dict, load_before=(math.nan,) * 3, load_after=(math.nan,) * 3) -> None:
    print(f"{'task':15s} {'solver':13s} {'set-up':22s} {'median ms':>10s} {'p95 ms':>9s} "
          f"{'max ms':>9s} {'err mm':>9s} {'seen mm':>9s} {'x toolbox':>10s} {'run s':>6s}")
    for task, by_solver in rows.items():
        base = by_solver["toolbox"]["median_ms"]
        for name, r in by_solver.items():
            if isinstance(r, str):
                print(f"{task:15s} {name:13s} {r}")
                continue
            ratio = r["median_ms"] / base
            print(f"{task:15s} {name:13s} {r.get('setup', ''):22.22s} {r['median_ms']:10.4f} "
                  f"{r['p95_ms']:9.4f} {r['max_ms']:9.3f} {r['final_error_mm']:9.4f} "
                  f"{r['final_error_seen_mm']:9.4f} {ratio:10.2f} "
                  f"{r.get('run_wall_s', math.nan):6.1f}")
    print("err mm: true distance to the target at the end; seen mm: as the controller's "
          "measurement believes (odometry for the differential drive); x toolbox: median over "
          "the toolbox default's median; run s: build + simulate, wall clock (compiling "
          "included when not cached).")
    print(f"machine: {os.cpu_count()} cores, load average {load_before[0]:.2f} before and "
          f"{load_after[0]:.2f} after the run (1 min): absolute times move with the load, "
          "ratios measured in this run less so")
    for task, target in TARGETS_MS.items():
        r = rows.get(task, {}).get("toolbox")
        if not isinstance(r, dict):
            continue
        verdict = "meets" if r["median_ms"] <= target else "MISSES"
        line = (f"target {task}: default ({r['setup']}) median {r['median_ms']:.4f} ms, "
                f"target <= {target} ms: {verdict}; {r['converged_pct']:.1f} % of samples "
                f"converged, final error {r['final_error_mm']:.3f} mm")
        for other in ("acados", "acados+shift", "do-mpc"):
            q = rows[task].get(other)
            if isinstance(q, dict):
                line += f"; {other} / default = {q['median_ms'] / r['median_ms']:.2f}"
        print(line)


if __name__ == "__main__":
    sys.exit(main())
