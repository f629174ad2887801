"""opcua adapter package."""
