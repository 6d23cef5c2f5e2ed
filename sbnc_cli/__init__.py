"""The ``sbnc`` command line, the leaf above every layer.

The core (``sbnc``), the learned prior (``learning``) and the sim-to-real evaluation
(``sim2real``) each define their own subcommands' arguments and runners; this package
only assembles them into one parser, so no library layer imports the command line and
the import graph has no cycle. A leaf package is explicit where an entry-point group
would be implicit: the command list is readable here, and works from a source checkout
without installed metadata.
"""

from __future__ import annotations

from sbnc_cli.main import build_parser, main

__all__ = ["build_parser", "main"]
