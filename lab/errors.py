"""User-facing errors: the CLI prints them as one line and exits with code 2."""


class UserError(Exception):
    """Bad input from a user (scenario file, CLI flag, dashboard value); the message is one line."""
