"""DSO channels implementing the ``FlexChannel`` port (DESIGN §5 "Channels").

* :mod:`.files` — JSON files in a folder (``inbox/``, ``outbox/``, ``archive/``, ``rejected/``);
* :mod:`.http_api` — a local HTTP API (FastAPI) with bearer-token auth and polling;
* :mod:`.channels` — several channels as one.

The pump between a channel and the ``FlexService`` is ``prosumer_daemon.flex.pump``.

The HTTP module needs ``fastapi``/``uvicorn``; import it explicitly, it is not imported here.
"""
