"""``python -m sbnc_cli``: the ``sbnc`` command."""

import sys

from sbnc_cli.main import main

sys.exit(main())
