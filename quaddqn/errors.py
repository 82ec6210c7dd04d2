"""The one error type a user can cause: a bad file, flag or checkpoint."""


class QuaddqnError(Exception):
    """A problem with the user's input. The message names the file and the key.

    The CLI prints ``str(error)`` as one line on stderr and exits with code 2.
    """


def where(source: str, key: str, message: str) -> QuaddqnError:
    """Build an error that reads ``source: key: message``."""
    prefix = f"{source}: " if source else ""
    key_part = f"{key}: " if key else ""
    return QuaddqnError(f"{prefix}{key_part}{message}")
