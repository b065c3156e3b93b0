"""Errors that reach the user as one clear line (the CLI prints them without a traceback)."""


class UserError(Exception):
    """Bad input from the user: a config value, a file, a command-line argument.

    The message must say what was wrong and what would be accepted; the CLI prints
    ``sandswim: error: <message>`` and exits with status 2.
    """


class ConfigError(UserError, ValueError):
    """A run configuration value is missing, of the wrong type or out of range."""


class SafetyError(UserError):
    """A requested motion exceeds what the hardware can do safely."""
