"""Digital twin (plant simulator) for the virtual experiment.

A higher-fidelity plant than the controller's models, run in closed loop against a controller:

    params = load_twin_config("config/twin.example.yaml")
    twin = DigitalTwin(params, start_utc, load_inputs(...), load_ev_sessions(...), seed=1)
    meas = twin.measure()                       # noisy sensors (+ .truth)
    rec = twin.step(TwinCommand(phi_sh_kw={"272": 1.0}, dhw_on=True, p_bat_kw=-2.0))

Modules: ``params`` (frozen dataclasses), ``schema`` / ``config`` (YAML → params), ``rooms``
(two-node RC network, exact integration), ``heatpump`` (COP, supply temperature, PWM), ``tank``
(stratified tank), ``storage`` (battery, EV), ``solar`` (PV chain), ``schedules`` (occupancy,
windows), ``records`` (command / measurement / step record), ``twin`` (the simulator).
It never imports ``prosumer_daemon.models`` nor the controller's parameters.
"""

from prosumer_daemon.simulation.twin.config import load_twin_config, parse_twin_config
from prosumer_daemon.simulation.twin.params import InitialState, TwinParams
from prosumer_daemon.simulation.twin.records import (
    EnergyBalance,
    StepRecord,
    TwinCommand,
    TwinMeasurement,
    TwinState,
)
from prosumer_daemon.simulation.twin.twin import DigitalTwin

__all__ = [
    "DigitalTwin",
    "EnergyBalance",
    "InitialState",
    "StepRecord",
    "TwinCommand",
    "TwinMeasurement",
    "TwinParams",
    "TwinState",
    "load_twin_config",
    "parse_twin_config",
]
