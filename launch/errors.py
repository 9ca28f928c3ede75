"""Errors the command line reports as bad input (exit code 2)."""


class UsageError(ValueError):
    """Bad command-line input that argparse itself cannot see."""
