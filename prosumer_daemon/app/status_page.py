"""The operator's status page and ``/metrics`` wired into ``run`` (issue 15).

``status_page_for(cfg, cycle, http)`` builds, from ``daemon.yaml``'s ``status_page`` section,
the ``StatusBoard`` (``runtime.status``), its Prometheus registry (``app.metrics``) and the
routes (``adapters.http_status``): on the DSO API's app when ``dso_http`` is set (one server),
else on an app of their own on ``status_page.listen``/``port``. Without the section it is
inert. The service calls ``after_cycle(res, status_doc)`` after every cycle with the document it
writes to ``status.json``, and ``start()``/``stop()`` around the scheduler.
"""

from __future__ import annotations

from prosumer_daemon.runtime.status import StatusBoard


class StatusPage:
    """The board and, when configured, the routes serving it (module doc)."""

    def __init__(self, board: StatusBoard, cycle, *, app=None, listen: str = "",
                 port: int = 0, enabled: bool = False):
        self.board, self.cycle = board, cycle
        self.app, self.listen, self.port = app, listen, port  # app: served by us (no DSO API)
        self.enabled = enabled
        self._server = self._task = None
        self._failed = False
        self.bound_port: int | None = None

    async def after_cycle(self, res, status_doc: dict) -> None:
        """Feed the board: the cycle's result, the status.json document, the sources the
        cycle tracks, the plan in force, the DSO side; then meter the last quarter hour."""
        if not self.enabled:
            return
        c = self.cycle
        known = ("forecasts", *(("envelope",) if c.envelope_stage is not None else ()),
                 *(("journal",) if c.journal is not None else ()))
        try:
            self.board.record(res, status_doc=status_doc, tracked=c.problems, known=known,
                              last_plan=c.last_plan, flex=c.envelope_stage)
            if not res.dry_run:
                await self.board.meter(c.historian, res.t0_utc)
        except Exception as err:  # noqa: BLE001 — the page is for the operator: never stop
            if not self._failed:  # the daemon for it (logged once until it works again)
                c.log.warning("status_page_failed", error=f"{type(err).__name__}: {err}")
            self._failed = True
            return
        if self._failed:
            c.log.info("status_page_recovered")
        self._failed = False

    async def start(self) -> None:
        """Serve the page's own app (only without a DSO API; with one it is on that server)."""
        if self.app is None:
            return
        from adapters.dso.http_api import serve_in_loop

        self._server, self._task, self.bound_port = await serve_in_loop(
            self.app, self.listen, self.port)
        self.cycle.log.info("status_page_listening", listen=self.listen, port=self.bound_port)

    async def stop(self) -> None:
        if self._server is not None:
            self._server.should_exit = True
            await self._task
            self._server = None


def status_page_for(cfg, cycle, http=None, *, site_config_version: str | None = None
                    ) -> StatusPage:
    """The status page of a daemon config (module doc); ``http``: the DSO API's
    ``(app, channel)`` from ``build_daemon`` or None."""
    site = cycle.site
    board = StatusBoard(cfg.site_id, list(site.room_names), timezone=site.timezone,
                        config_path=str(cfg.site), config_version=site_config_version)
    page_cfg = cfg.status_page
    if page_cfg is None:
        return StatusPage(board, cycle)
    from adapters.http_status import OperatorAccess, add_status_routes, create_status_app
    from prosumer_daemon.app.metrics import registry_for, render

    tokens = None
    if page_cfg.access == "token":
        from adapters.dso.auth import FileTokens

        tokens = FileTokens(page_cfg.operator_tokens_file)
    access = OperatorAccess(page_cfg.access, tokens, site_id=cfg.site_id)
    registry = registry_for(board)
    routes = {"snapshot": board.snapshot, "metrics": lambda: render(registry), "access": access}
    if http is not None:
        add_status_routes(http[0], **routes)
        return StatusPage(board, cycle, enabled=True)
    return StatusPage(board, cycle, app=create_status_app(**routes), listen=page_cfg.listen,
                      port=page_cfg.port, enabled=True)
