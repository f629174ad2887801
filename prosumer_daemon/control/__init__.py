"""Controllers with the ``make_step(state, forecasts) -> Plan`` interface: the MPC and the
paper's rule-based benchmark (also the daemon's fallback)."""

from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.optimization.mpc import MpcController

__all__ = ["MpcController", "RuleBasedController"]
