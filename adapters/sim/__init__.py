"""Simulated counterparts that behave like the real thing: OPC UA and Modbus servers with
per-node status, type and range checks (``plc_servers``), a fault proxy, and the in-process
``memory_device.MemoryDevice`` of the virtual testbed."""
