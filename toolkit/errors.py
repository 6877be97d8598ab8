"""Errors meant for the user: the CLI prints their message (no traceback unless --debug)."""


class UserError(Exception):
    """Bad input: the message names the file, the field and what was expected."""
