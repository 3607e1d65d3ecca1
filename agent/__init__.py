"""stepagent: automated step tests for process plants over OPC UA."""

__all__ = ["__version__"]

__version__ = "0.1.0"
