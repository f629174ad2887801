"""DSO channels implementing the ``FlexChannel`` port (DESIGN §5 "Channels").

* :mod:`.files` — JSON files in a folder (``inbox/``, ``outbox/``, ``archive/``, ``rejected/``);
* :mod:`.http_api` — a local HTTP API (FastAPI) with bearer-token auth and polling;
* :mod:`.pump` — glue that feeds a channel's messages to the ``FlexService`` and sends its answers.

The HTTP module needs ``fastapi``/``uvicorn``; import it explicitly, it is not imported here.
"""
