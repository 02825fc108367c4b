"""Benchmark: the seed-mode simulation of ``diffdrive_wheel_speed`` against a plain Python loop.

The baseline is a per-step Python loop of the same equations (the seed's difference equations,
written out here with floats, logging nothing), measured in the same run on the same machine.
The simulator logs every signal (23 per step). Prints medians and the ratio baseline / simulator
(> 1 means the simulator is faster).

Run: python benchmarks/bench_simulate.py [--repeat N]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def plain_loop(steps: int = 600, dt: float = 0.005) -> float:
    """The seed equations of diffdrive_wheel_speed, one Python iteration per step."""
    mass, radius, b, beta = 1.0, 0.3, 0.9, 0.8
    iz = 0.5 * mass * radius * radius
    eps = 2 * math.pi / 4096
    v = w = x = y = th = 0.0
    vl_m = vr_m = 0.0
    i_l = i_r = e_l_prev = e_r_prev = 0.0
    xr = yr = thr = 0.0
    for _ in range(steps):
        e_l = -1.0 - vl_m
        d_l = (e_l - e_l_prev) / dt
        e_l_prev = e_l
        i_l = i_l + 5.0 * e_l * dt
        t_l = 1.0 * e_l + i_l + d_l * 0.0
        e_r = 1.0 - vr_m
        d_r = (e_r - e_r_prev) / dt
        e_r_prev = e_r
        i_r = i_r + 5.0 * e_r * dt
        t_r = 1.0 * e_r + i_r + d_r * 0.0
        f_l = t_l / 0.04
        f_r = t_r / 0.04
        force = f_l + f_r
        torque = 0.4 * (f_r - f_l)
        nv = v * (1 - b * dt / mass) + dt * force / mass
        nw = w * (1 - beta * dt / iz) + dt * torque / iz
        x = x + v * dt * math.cos(th)
        y = y + v * dt * math.sin(th)
        th = th + dt * w
        v, w = nv, nw
        vl = v - w * 0.5 / 2
        vr = v + w * 0.5 / 2
        p_l = int((vl / 0.03) * (dt / eps)) * eps * 0.03
        p_r = int((vr / 0.03) * (dt / eps)) * eps * 0.03
        vl_m = p_l / dt
        vr_m = p_r / dt
        dp = (p_l + p_r) / 2
        dth = (p_r - p_l) / 0.5
        xr = xr + dp * math.cos(thr + dth / 2)
        yr = yr + dp * math.sin(thr + dth / 2)
        thr = thr + dth
        while thr > math.pi:
            thr -= 2 * math.pi
        while thr < -math.pi:
            thr += 2 * math.pi
    return th


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=30)
    args = parser.parse_args()

    from toolbox.design import load_design
    from toolbox.sim.simulator import COMPILE_MIN_STEPS, simulate

    design = load_design(ROOT / "designs" / "seed" / "diffdrive_wheel_speed.toml")
    duration = design.simulation.duration

    t0 = time.perf_counter()
    loop = design.closed_loop()
    # compiled as a long run compiles it (a short one loads it only once it is cached)
    result = simulate(loop, duration, expected_steps=COMPILE_MIN_STEPS)
    first = time.perf_counter() - t0
    assert result.status.ok and result.data.shape == (601, len(result.names))
    plain = design.closed_loop()
    interpreted = simulate(plain, duration, compiled=False)
    assert (interpreted.data == result.data)[1:].all()  # bit for bit

    baseline = _median_time(plain_loop, args.repeat)
    warm = _median_time(lambda: simulate(loop, duration), args.repeat)
    vm = _median_time(lambda: simulate(plain, duration, compiled=False), args.repeat)
    print("diffdrive_wheel_speed, seed mode, 600 steps of 5 ms")
    print(f"  plain Python loop (baseline, no logging): {baseline * 1e3:8.3f} ms")
    print(f"  toolbox simulate, compiled C, reused:     {warm * 1e3:8.3f} ms "
          f"({len(result.names)} signals logged per step; {result.meta['engine']})")
    print(f"  toolbox simulate, CasADi VM, reused:      {vm * 1e3:8.3f} ms "
          "(a short run on a machine without the chunk cached)")
    print(f"  toolbox simulate, first run incl. build:  {first * 1e3:8.3f} ms")
    print(f"  ratio baseline / simulate (compiled):  {baseline / warm:6.2f}x")
    print(f"  ratio baseline / simulate (VM):        {baseline / vm:6.2f}x")
    print(f"  ratio baseline / simulate (first):     {baseline / first:6.2f}x")

if __name__ == "__main__":
    main()
