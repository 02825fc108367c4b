"""Nonlinear MPC in the polar controller's place (real-time iteration by default)."""

from toolbox.mpc.controller import MpcController, MpcState
from toolbox.mpc.ocp import Ocp
from toolbox.mpc.run import (
    check_mpc,
    mpc_closed_loop,
    mpc_controller,
    simulate_mpc,
    uses_mpc,
)
from toolbox.mpc.settings import MpcSettings, MpcTerminal, MpcWeights

__all__ = [
    "MpcController", "MpcSettings", "MpcState", "MpcTerminal", "MpcWeights",
    "Ocp", "check_mpc", "mpc_closed_loop", "mpc_controller", "simulate_mpc", "uses_mpc",
]
