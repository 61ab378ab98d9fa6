"""What every kernel backend shares: the error for a backend that cannot run here."""
from __future__ import annotations


class BackendUnavailable(RuntimeError):
    """A backend asked for by name that cannot run here (the message says why)."""
