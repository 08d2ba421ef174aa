"""Errors a user can act on. The CLI prints them as one line (no traceback) and exits with code 1."""


class DsdynError(Exception):
    """Base of every error whose message tells the user what went wrong and what to do."""
