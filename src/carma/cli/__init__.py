"""The ``carma`` command line (see :mod:`carma.cli.main`)."""

from carma.cli.main import cli, main

__all__ = ["cli", "main"]
