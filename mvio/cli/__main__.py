"""``python -m mvio.cli``: the ``mvio`` command line."""

import sys

from mvio.cli import main

sys.exit(main())
