"""stepagent: automated step tests for process plants over OPC UA."""

__version__ = "0.1.0"
