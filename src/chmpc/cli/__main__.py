"""``python -m chmpc.cli``: the command line."""

import sys

from chmpc.cli.main import main

sys.exit(main())
