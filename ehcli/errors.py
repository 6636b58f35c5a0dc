"""The one exception type that the CLI turns into a one-line message."""

__all__ = ["UserError"]


class UserError(Exception):
    """Bad input from the user: a file, a key, a value or a plugin name.

    The message is a single line that names what is wrong and how to fix it;
    the CLI prints it to stderr and exits with status 2, without a traceback.
    """
