"""``python -m re0.cli``: the ``re0`` command."""

import sys

from re0.cli import main

sys.exit(main())
