"""``/metrics``: the daemon's ``StatusBoard`` in the Prometheus text format (prometheus-client).

One ``CollectorRegistry`` per daemon (never the process-global one, so two daemons in a process,
e.g. tests, do not share series); its collector reads the board at scrape time, so the numbers
are the page's numbers. Families (units in the names, times in seconds, energy in kWh)::

    prosumer_info{version,site_id}                       1
    prosumer_cycles_total{level}                         cycles run, by fallback level
    prosumer_fallback_level                              rank of the last cycle's level
                                                         (0 mpc, 1 previous_plan, 2 rules,
                                                         3 release)
    prosumer_fallback_level_info{level}                  1 for the last cycle's level
    prosumer_last_cycle_timestamp_seconds                t0 of the last cycle (epoch)
    prosumer_cycle_duration_seconds                      histogram, whole cycle
    prosumer_phase_duration_seconds{phase}               histogram per phase
    prosumer_solve_duration_seconds                      histogram, MPC solve wall time
    prosumer_solve_status_total{status}                  solves by SolveReport status
    prosumer_last_solve_info{status}                     1 for the last cycle's solve status
    prosumer_signal_ok{signal}                           1 measured, 0 degraded (last cycle)
    prosumer_degraded_signals                            how many are degraded
    prosumer_source_ok{source}                           1 ok, 0 failed (historian, devices,
                                                         audit, forecasts, envelope, …)
    prosumer_degraded_sources                            how many are failed
    prosumer_setpoints_written_total                     setpoints accepted by the devices
    prosumer_setpoints_refused_total                     refused or unverified points
    prosumer_grid_import_kwh_total                       metered import (p_grid_kw)
    prosumer_grid_export_kwh_total                       metered export
    prosumer_emission_kg_total                           import × planned carbon intensity
    prosumer_meter_intervals_total{result}               quarter hours metered: ok / missing
    prosumer_dso_requests{state}                         accepted requests by activation state
    prosumer_dso_answers{result}                         answers held: ACCEPTED / REJECTED
    prosumer_config_rejected                             1 while the site file on disk is rejected
    prosumer_config_reloads_total                        accepted hot reloads
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
)
from prometheus_client.registry import Collector

from prosumer_daemon.flex.messages import ActivationState
from prosumer_daemon.runtime.status import StatusBoard

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


def _hist(name: str, doc: str, h, labels: dict[str, str] | None = None,
          family: HistogramMetricFamily | None = None) -> HistogramMetricFamily:
    fam = family or HistogramMetricFamily(name, doc, labels=list(labels or {}))
    fam.add_metric(list((labels or {}).values()), h.buckets(), h.sum)
    return fam


class BoardCollector(Collector):
    """Metric families from a ``StatusBoard`` at every scrape (module doc)."""

    def __init__(self, board: StatusBoard):
        self.board = board

    def collect(self):
        m = self.board.metrics()
        info = GaugeMetricFamily("prosumer_info", "the daemon's version and site",
                                 labels=["version", "site_id"])
        info.add_metric([m["version"], m["site_id"]], 1)
        yield info
        cyc = CounterMetricFamily("prosumer_cycles", "cycles run, by fallback level",
                                  labels=["level"])
        for level, n in m["cycles_by_level"].items():
            cyc.add_metric([level], n)
        yield cyc
        if m["fallback_rank"] is not None:
            yield GaugeMetricFamily("prosumer_fallback_level", "rank of the last cycle's "
                                    "fallback level: 0 mpc, 1 previous_plan, 2 rules, 3 release",
                                    value=m["fallback_rank"])
        lv = GaugeMetricFamily("prosumer_fallback_level_info", "1 for the last cycle's level",
                               labels=["level"])
        for level in m["cycles_by_level"]:
            lv.add_metric([level], 1.0 if level == m["fallback_level"] else 0.0)
        yield lv
        if m["last_cycle_epoch_s"] is not None:
            yield GaugeMetricFamily("prosumer_last_cycle_timestamp_seconds",
                                    "start (t0) of the last cycle, Unix time",
                                    value=m["last_cycle_epoch_s"])
        yield _hist("prosumer_cycle_duration_seconds", "wall time of a whole cycle",
                    m["cycle_s"])
        ph = HistogramMetricFamily("prosumer_phase_duration_seconds", "wall time per phase",
                                   labels=["phase"])
        for phase, h in m["phase_s"].items():
            _hist("", "", h, {"phase": phase}, ph)
        yield ph
        yield _hist("prosumer_solve_duration_seconds", "wall time of the MPC solve (cycles "
                    "whose setpoints came from the MPC)", m["solve_s"])
        st = CounterMetricFamily("prosumer_solve_status", "solves by status",
                                 labels=["status"])
        for status, n in sorted(m["solve_status"].items()):
            st.add_metric([status], n)
        yield st
        last = GaugeMetricFamily("prosumer_last_solve_info", "1 for the last cycle's solve "
                                 "status", labels=["status"])
        if m["last_solve_status"] is not None:
            last.add_metric([m["last_solve_status"]], 1)
        yield last
        sig = GaugeMetricFamily("prosumer_signal_ok", "1 measured and plausible, 0 degraded "
                                "(replaced by a prediction, last value or default)",
                                labels=["signal"])
        for name, ok in sorted(m["signals"].items()):
            sig.add_metric([name], 1.0 if ok else 0.0)
        yield sig
        yield GaugeMetricFamily("prosumer_degraded_signals", "signals degraded in the last "
                                "cycle", value=len(m["degraded_signals"]))
        src = GaugeMetricFamily("prosumer_source_ok", "1 ok, 0 failed", labels=["source"])
        for name, ok in sorted(m["sources"].items()):
            src.add_metric([name], 1.0 if ok else 0.0)
        yield src
        yield GaugeMetricFamily("prosumer_degraded_sources", "sources failed now",
                                value=sum(not ok for ok in m["sources"].values()))
        yield CounterMetricFamily("prosumer_setpoints_written", "setpoints the devices "
                                  "accepted (heartbeat and lease not counted)",
                                  value=m["setpoints_written"])
        yield CounterMetricFamily("prosumer_setpoints_refused", "points refused or not "
                                  "verified on read-back", value=m["setpoints_refused"])
        yield CounterMetricFamily("prosumer_grid_import_kwh", "metered grid import "
                                  "(p_grid_kw > 0), kWh", value=m["import_kwh"])
        yield CounterMetricFamily("prosumer_grid_export_kwh", "metered grid export "
                                  "(p_grid_kw < 0), kWh", value=m["export_kwh"])
        yield CounterMetricFamily("prosumer_emission_kg", "metered import × the carbon "
                                  "intensity planned for its quarter hour, kg CO2-eq",
                                  value=m["emission_kg"])
        mi = CounterMetricFamily("prosumer_meter_intervals", "quarter hours metered",
                                 labels=["result"])
        for result in ("ok", "missing"):
            mi.add_metric([result], m["meter_intervals"].get(result, 0))
        yield mi
        dso = GaugeMetricFamily("prosumer_dso_requests", "accepted DSO requests by activation "
                                "state", labels=["state"])
        for state in ActivationState:
            dso.add_metric([state.value], m["dso_requests"].get(state.value, 0))
        yield dso
        ans = GaugeMetricFamily("prosumer_dso_answers", "answers to DSO requests held by "
                                "the daemon (pruned after 7 days)", labels=["result"])
        for result in ("ACCEPTED", "REJECTED"):
            ans.add_metric([result], m["dso_answers"].get(result, 0))
        yield ans
        yield GaugeMetricFamily("prosumer_config_rejected", "1 while the site file on disk is "
                                "rejected (the last good version runs)",
                                value=1.0 if m["config_rejected"] else 0.0)
        yield CounterMetricFamily("prosumer_config_reloads", "accepted hot reloads of the site "
                                  "file", value=m["config_reloads"])


def registry_for(board: StatusBoard) -> CollectorRegistry:
    """A registry of its own for one daemon's board."""
    reg = CollectorRegistry(auto_describe=False)
    reg.register(BoardCollector(board))
    return reg


def render(registry: CollectorRegistry) -> bytes:
    """The text exposition of ``registry``."""
    return generate_latest(registry)
