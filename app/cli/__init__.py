"""The ``flyby`` command line; one module per subcommand, :func:`main` in :mod:`~app.cli.main`."""

from app.cli.main import main

__all__ = ["main"]
