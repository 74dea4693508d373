"""What every part of the service shares: settings, logs, metrics and the domain errors
(no web framework here)."""

__all__: list[str] = []
