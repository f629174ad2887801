"""Runtime: what turns the pure core into a daemon (the layer above ``control`` and ``flex``).

``cycle`` (the supervisory cycle and its phases; ``cycle_model``: its options, routes and
result), ``envelope_stage`` (the envelope phase over the ``FlexChannel`` port), ``forecast_source``
(the forecast phase from the historian), ``guard`` (clamp, rate-limit and sanity-check setpoints;
``guard_for`` from point maps), ``fallback`` (the ladder of DESIGN §6), ``scheduler`` (15-min UTC
cycle, overrun and clock-jump decisions), ``health`` (sd_notify and the status file), ``reload``
(site config hot reload), ``logging`` (structlog set-up), ``memory`` (glibc heap tuning),
``chaos`` (the soak's bookkeeping), ``daemon_config``. Nothing here imports ``adapters``: IO
arrives through ports, wired by ``app``.
"""
