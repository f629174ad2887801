"""The application layer: the composition root and the commands (``cli`` calls these).

* ``wiring`` — builds the daemon (``build_daemon``), the testbed's in-process field devices
  (``memory_field``) and the envelope stage with its state files; with ``preflight``, the only
  code of ``prosumer_daemon`` that imports ``adapters``;
* ``service`` — the running daemon: ``once`` and ``serve``;
* ``offline`` — ``plan``, ``identify``, ``simulate``, ``envelope``, ``dso-emulator``;
* ``demo`` / ``chaos`` / ``faults`` — the daemon against the twin over real protocols, the
  soak, and its fault injection;
* ``reports`` — the commands' text output;
* ``status_page`` / ``metrics`` — the operator's page and ``/metrics`` of ``run`` (the board in
  ``runtime.status``, the routes in ``adapters.http_status``).
"""

from prosumer_daemon.app.chaos import run_chaos
from prosumer_daemon.app.demo import plain_opcua, run_demo
from prosumer_daemon.app.offline import (
    dso_emulator,
    envelope_from_scenario,
    identify_from_csv,
    plan_from_scenario,
    simulate,
)
from prosumer_daemon.app.reports import comparison_table, flex_line, once_summary, plan_summary
from prosumer_daemon.app.service import once, serve
from prosumer_daemon.app.wiring import (
    build_controller,
    build_daemon,
    flex_stage,
    http_api_for,
    load_site,
    memory_field,
)

__all__ = ["build_controller", "build_daemon", "comparison_table", "dso_emulator",
           "envelope_from_scenario", "flex_line", "flex_stage", "http_api_for",
           "identify_from_csv", "load_site", "memory_field", "once", "once_summary",
           "plain_opcua", "plan_from_scenario", "plan_summary", "run_chaos", "run_demo", "serve",
           "simulate"]
