"""prosumer-daemon: an emission-aware, flexible prosumer controller for buildings."""

__version__ = "0.1.0"
