"""sim adapter package."""
