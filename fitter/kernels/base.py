"""What every kernel backend shares: the error for a backend that cannot run here."""
from __future__ import annotations

from ..formats.base import InputError


class BackendUnavailable(InputError):
    """A backend asked for by name that cannot run here (the message says why): bad input, so the
    command line reports it in one line with exit status 1."""
