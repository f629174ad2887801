"""Runtime: what turns the pure core into a daemon.

``guard`` (clamp, rate-limit and sanity-check setpoints), ``fallback`` (the ladder of DESIGN §6),
``scheduler`` (15-min UTC cycle, overrun and clock-jump decisions), ``health`` (sd_notify and the
status file), ``reload`` (site config hot reload), ``logging`` (structlog set-up). The cycle phases
live in ``cycle``. Nothing here imports ``adapters``.
"""
