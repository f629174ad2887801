"""HistorianForecasts' history when the historian fails: the last good rows for at most
``max_stale``, then the error; each column's loss and return logged once."""

from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from structlog.testing import capture_logs

from prosumer_daemon.domain.timegrid import QUARTER_HOUR as STEP
from prosumer_daemon.errors import StorageError
from prosumer_daemon.forecasting.builder import History
from prosumer_daemon.runtime.forecast_source import HistorianForecasts

T0 = datetime(2021, 11, 15, 12, 0, tzinfo=UTC)


class FlakyHistorian:
    """``history`` returns one row per 15 min with value = hours since T0 - 1 day; ``down``
    makes it raise as SqlHistorian does when its database is unreachable."""

    def __init__(self):
        self.down = False

    def history(self, signal, start, end):
        if self.down:
            raise StorageError(f"historian history({signal}) failed (unavailable)",
                               kind="unavailable")
        t, rows = start, []
        while t < end:
            rows.append((t, (t - T0).total_seconds() / 3600 + 24))
            t += STEP
        return rows


def _last(hist: History, t0, col="p_fix_kw") -> float:
    s = hist.before(t0, col).dropna()
    return float(s.iloc[-1])


def test_failed_read_uses_the_last_good_rows_up_to_max_stale():
    h = FlakyHistorian()
    src = HistorianForecasts(None, h, lookback=timedelta(days=1))
    fresh = src.history(T0)
    assert _last(fresh, T0) == 23.75  # the slot before T0
    h.down = True
    with capture_logs() as logs:
        later = [src.history(T0 + k * STEP) for k in (1, 2, 8)]
    for hist, k in zip(later, (1, 2, 8), strict=True):  # persistence from the last good read
        assert _last(hist, T0 + k * STEP) == 23.75
        assert np.isnan(hist.data["p_fix_kw"][-2])  # the slots since then are unknown
    lost = [e for e in logs if e["event"] == "forecast_history_stale"]
    assert len(lost) == len(History.COLUMNS)  # once per column, not per cycle
    assert "unavailable" in lost[0]["error"]
    with pytest.raises(StorageError):  # beyond max_stale (2 h): no forecast from it
        src.history(T0 + 9 * STEP)
    h.down = False
    with capture_logs() as logs:
        back = src.history(T0 + 10 * STEP)
    assert _last(back, T0 + 10 * STEP) == 26.25
    assert sum(e["event"] == "forecast_history_fresh" for e in logs) == len(History.COLUMNS)


def test_without_a_good_read_the_error_is_raised():
    h = FlakyHistorian()
    h.down = True
    with pytest.raises(StorageError, match="unavailable"):
        HistorianForecasts(None, h, lookback=timedelta(days=1)).history(T0)
