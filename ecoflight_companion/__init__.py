"""EcoFlight Companion: least-energy paths through cities, uploaded to the autopilot."""

__version__ = "0.1.0"
