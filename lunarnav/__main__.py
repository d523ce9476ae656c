"""``python -m lunarnav``: the ``lunarnav`` command line."""

import sys

from lunarnav_cli.main import main

sys.exit(main())
