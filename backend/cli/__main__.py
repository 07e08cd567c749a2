"""``python -m backend.cli``: the ``hexapod`` command line."""

import sys

from backend.cli.main import main

sys.exit(main())
