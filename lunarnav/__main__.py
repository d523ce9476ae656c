"""``python -m lunarnav``: the ``lunarnav`` command line."""

import sys

from lunarnav.cli import main

sys.exit(main())
