"""IO behind the ports of ``prosumer_daemon.ports``: OPC UA and Modbus devices (``opcua``,
``modbus``, point maps in ``points``), the SQL historian and audit store (``historian_sql``), the
DSO channels (``dso``), the write journal, state files, the EV schedule; ``sim``: simulated
counterparts for demos and tests. Adapters import only ports, domain, errors, yamlconfig and the
flex messages of ``prosumer_daemon`` (``tools/check_imports.py``)."""
