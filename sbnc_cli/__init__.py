"""The ``sbnc`` command line, the leaf above every layer, and the only place arguments are
parsed.

Each command is a :class:`~sbnc_cli.command.Command` in its own module (``plan``,
``table1``, ``selfplay``, ``sim2real``): its flags and the parts of its run that differ,
over the one skeleton every command runs. The libraries below (``sbnc``, ``learning``,
``sim2real``) take configuration objects and return results; none imports argparse or
this package, so the import graph has no cycle. The command list is explicit
(:data:`sbnc_cli.main.COMMANDS`) where an entry-point group would be implicit, and works
from a source checkout without installed metadata.
"""

from __future__ import annotations

from sbnc_cli.main import build_parser, main

__all__ = ["build_parser", "main"]
