"""Errors a user can act on. The CLI prints their message (no traceback) and exits with 2."""


class UserError(Exception):
    """Bad input or a refused operation; the message names the field or packet and the reason."""


class MissionError(UserError, ValueError):
    """A mission file is invalid: the message names the TOML field (``section.key``) and why."""


class LogFormatError(UserError, ValueError):
    """A telemetry log cannot be read as what it claims to be."""


class StartupError(UserError, RuntimeError):
    """The live loop refused to start (missing vehicles, failed handshake, errors above rho0)."""
