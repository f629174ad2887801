"""modbus adapter package."""
