"""The one base of every error a user can cause (bad input, a missing or unusable file,
a device that does not answer). The CLI prints such an error as one line and exits with
status 2; any other exception is a bug and shows its traceback."""

from __future__ import annotations


class LightslabError(Exception):
    """Base of lightslab's user-facing errors; the message is one line that names the
    culprit (a file and line, an option, a device). Subclasses keep ``ValueError`` or
    ``OSError`` as a second base where callers catch those."""
