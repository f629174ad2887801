"""Forecasters for the cycle's *forecast* phase (DESIGN §1): pure numpy/pandas, no IO.

Each forecaster takes what was observed before the cycle's ``t0`` (a 15-min UTC series) and
returns ``n`` base-step values from ``t0``; the weather and carbon emulators take the truth of the
virtual experiment instead (see their modules). ``builder.ForecastBuilder`` assembles them into
the controller's ``Forecasts`` (used by the daemon and by the virtual experiment alike).
"""
