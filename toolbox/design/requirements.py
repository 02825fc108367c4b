"""The ``[requirements]`` section of a design file (checked by ``toolbox check``).

Layout (every key optional; see docs/requirements.md):

    [requirements.loops.<loop>]   # speed | wheels | wheel_left | wheel_right | v | omega
    basis = "implemented"              # which margins are checked: implemented | continuous | both
    gain_margin_db = 6.0               # minimum gain margin [dB]
    phase_margin_deg = 45.0            # minimum phase margin [deg]
    delay_margin_s = 0.005             # minimum delay margin [s]
    delay_margin_samples = 1.0         # minimum delay margin [control periods] (implemented)
    disk_margin = 0.5                  # minimum balanced disk margin alpha (0 < alpha <= 2)
    modulus_margin = 0.5               # minimum min |1 + L|
    damping_min = 0.7                  # every closed-loop pole: damping ratio zeta >= this
    natural_frequency_min_rad_s = 20.0 # every closed-loop pole: |s| >= this [rad/s]
                                       # (implemented: s = ln(z) / dT); the root-locus goal region
    # loop "wheels" only: both wheels perturbed together by one factor (the keys above on
    # "wheels" are loop-at-a-time: one wheel perturbed, the other loop closed)
    common_gain_margin_db = 6.0        # the same gain error on both wheels [dB]
    common_phase_margin_deg = 45.0     # the same phase lag on both wheels [deg]
    common_delay_margin_s = 0.005      # the same extra delay on both wheels [s]
    common_delay_margin_samples = 1.0  # the same, in control periods (implemented)

    [requirements.scenario]            # from a simulation of the design's scenario
    max_overshoot_pct = 10.0           # speed scenarios: peak over the reference [% of it]
    settling_time_s = 0.5              # speed scenarios: time to stay within the band
    settling_band_pct = 2.0            # the band [% of the reference] (default 2)
    steady_state_error = 0.01          # speed scenarios: |reference - speed| at the end [m/s]
    final_position_error_m = 0.05      # position scenarios: distance to the final target [m]
    odometry_error_m = 0.02            # differential drive: |true - odometry| position at the end
    chatter_max_per_s = 1.0            # the run's command chatter figure (toolbox.compare) [1/s]
    converged_min_pct = 95.0           # MPC runs: samples whose iterations converged [%]
    max_oscillation_per_s = 0.5        # the outer loop: swings (>= 10 % of the range) per
                                       # second of the steering / yaw rate / omega command,
                                       # worst 2 s window (analysis/oscillation.py) [1/s]
    limit_excess_max_pct = 2.0         # the plant's worst excess over any limit the running
                                       # controller is bound by ([control.limits]; the MPC's
                                       # control.mpc.limits), in % of that limit, judged at
                                       # every simulation step (analysis/limit_excess.py);
                                       # refused where the design declares no limit

Without ``limit_excess_max_pct`` (or ``chatter_max_per_s``), ``toolbox check`` still prints one
warning line when the run breaks a declared limit by more than 2 % (or its chatter figure is
above ``toolbox.compare.CHATTER_LIMIT``, 1 reversal per second; or, without
``max_oscillation_per_s``, its oscillation figure is above ``OSCILLATION_LIMIT``, 1 swing per
second).
"""

from __future__ import annotations

from dataclasses import dataclass

from toolbox.design.tomlread import Table

LOOP_NAMES = {
    "ackermann": ("speed",),
    "diffdrive": ("wheels", "wheel_left", "wheel_right", "v", "omega"),
}
BASES = ("implemented", "continuous", "both")
COMMON_KEYS = ("common_gain_margin_db", "common_phase_margin_deg", "common_delay_margin_s",
               "common_delay_margin_samples")
SPEED_SCENARIOS = ("wheel_speed", "body_speed", "speed")


@dataclass(frozen=True)
class LoopRequirement:
    """Minimum margins of one loop; None: not required."""

    loop: str
    basis: str = "implemented"
    gain_margin_db: float | None = None
    phase_margin_deg: float | None = None
    delay_margin_s: float | None = None
    delay_margin_samples: float | None = None
    disk_margin: float | None = None
    modulus_margin: float | None = None
    damping_min: float | None = None
    natural_frequency_min_rad_s: float | None = None
    common_gain_margin_db: float | None = None
    common_phase_margin_deg: float | None = None
    common_delay_margin_s: float | None = None
    common_delay_margin_samples: float | None = None


@dataclass(frozen=True)
class ScenarioRequirement:
    """Limits on the simulated run; None: not required."""

    max_overshoot_pct: float | None = None
    settling_time_s: float | None = None
    settling_band_pct: float = 2.0
    steady_state_error: float | None = None
    final_position_error_m: float | None = None
    odometry_error_m: float | None = None
    chatter_max_per_s: float | None = None
    converged_min_pct: float | None = None
    limit_excess_max_pct: float | None = None
    max_oscillation_per_s: float | None = None


@dataclass(frozen=True)
class Requirements:
    loops: tuple[LoopRequirement, ...] = ()
    scenario: ScenarioRequirement | None = None

    @property
    def count(self) -> int:
        return len(self.loops) + (self.scenario is not None)


def parse_requirements(table: Table, kind: str, scenario_kind: str | None = None
                       ) -> Requirements:
    """Read ``[requirements]``; unknown loops, keys, and impossible limits are DesignErrors."""
    loops: list[LoopRequirement] = []
    loops_t = table.table("loops")
    if loops_t is not None:
        names = LOOP_NAMES[kind]
        for name in list(loops_t.data):
            if name not in names:
                raise loops_t.error(name, f"is not a loop of the {kind} design; loops: "
                                    f"{', '.join(names)}")
            loops.append(_loop(loops_t.required_table(name), name))
        loops_t.finish()
    scenario = None
    scen_t = table.table("scenario")
    if scen_t is not None:
        scenario = _scenario(scen_t, kind, scenario_kind)
    table.finish()
    return Requirements(tuple(loops), scenario)


def _loop(t: Table, name: str) -> LoopRequirement:
    req = LoopRequirement(
        loop=name,
        basis=t.string("basis", "implemented", BASES),
        gain_margin_db=t.number("gain_margin_db", None, nonnegative=True, allow_inf=False),
        phase_margin_deg=t.number("phase_margin_deg", None, nonnegative=True, maximum=180.0),
        delay_margin_s=t.number("delay_margin_s", None, nonnegative=True),
        delay_margin_samples=t.number("delay_margin_samples", None, nonnegative=True),
        disk_margin=t.number("disk_margin", None, positive=True, maximum=2.0),
        modulus_margin=t.number("modulus_margin", None, positive=True, maximum=1.0),
        damping_min=t.number("damping_min", None, positive=True, maximum=1.0),
        natural_frequency_min_rad_s=t.number("natural_frequency_min_rad_s", None,
                                             positive=True),
        common_gain_margin_db=t.number("common_gain_margin_db", None, nonnegative=True,
                                       allow_inf=False),
        common_phase_margin_deg=t.number("common_phase_margin_deg", None, nonnegative=True,
                                         maximum=180.0),
        common_delay_margin_s=t.number("common_delay_margin_s", None, nonnegative=True),
        common_delay_margin_samples=t.number("common_delay_margin_samples", None,
                                             nonnegative=True),
    )
    for key in COMMON_KEYS:
        if getattr(req, key) is not None and name != "wheels":
            raise t.error(key, "applies to the 2x2 loop \"wheels\" (both wheels perturbed "
                          f"together), not to loop {name!r}")
    if req.common_phase_margin_deg is not None and req.common_phase_margin_deg >= 180:
        raise t.error("common_phase_margin_deg", "must be below 180 (no loop can have more)",
                      req.common_phase_margin_deg)
    if req.common_delay_margin_samples is not None and req.basis == "continuous":
        raise t.error("common_delay_margin_samples", "needs basis = \"implemented\" or "
                      "\"both\" (a continuous loop has no samples)")
    if req.phase_margin_deg is not None and req.phase_margin_deg >= 180:
        raise t.error("phase_margin_deg", "must be below 180 (no loop can have more)",
                      req.phase_margin_deg)
    if req.delay_margin_samples is not None and req.basis == "continuous":
        raise t.error("delay_margin_samples", "needs basis = \"implemented\" or \"both\" "
                      "(a continuous loop has no samples)")
    t.finish()
    return req


def _scenario(t: Table, kind: str, scenario_kind: str | None) -> ScenarioRequirement:
    req = ScenarioRequirement(
        max_overshoot_pct=t.number("max_overshoot_pct", None, nonnegative=True),
        settling_time_s=t.number("settling_time_s", None, positive=True),
        settling_band_pct=t.number("settling_band_pct", 2.0, positive=True, maximum=100.0),
        steady_state_error=t.number("steady_state_error", None, nonnegative=True),
        final_position_error_m=t.number("final_position_error_m", None, nonnegative=True),
        odometry_error_m=t.number("odometry_error_m", None, nonnegative=True),
        chatter_max_per_s=t.number("chatter_max_per_s", None, nonnegative=True),
        converged_min_pct=t.number("converged_min_pct", None, nonnegative=True,
                                   maximum=100.0),
        limit_excess_max_pct=t.number("limit_excess_max_pct", None, nonnegative=True),
        max_oscillation_per_s=t.number("max_oscillation_per_s", None, nonnegative=True,
                                       allow_inf=False),
    )
    if req.settling_band_pct >= 100:
        raise t.error("settling_band_pct", "must be below 100", req.settling_band_pct)
    if scenario_kind is not None:
        speed = scenario_kind in SPEED_SCENARIOS
        for key in ("max_overshoot_pct", "settling_time_s", "steady_state_error"):
            if getattr(req, key) is not None and not speed:
                raise t.error(key, f"applies to speed scenarios ({', '.join(SPEED_SCENARIOS)}), "
                              f"not to scenario.kind = {scenario_kind!r}")
        if req.final_position_error_m is not None and speed:
            raise t.error("final_position_error_m", "applies to position scenarios (point, "
                          f"line, path), not to scenario.kind = {scenario_kind!r}")
    if req.odometry_error_m is not None and kind != "diffdrive":
        raise t.error("odometry_error_m", "applies to the differential drive (the Ackermann car "
                      "has no odometry)")
    t.finish()
    return req
