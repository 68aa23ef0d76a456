"""``python -m chmpc.cli``: the command line."""

import sys

from chmpc.cli.main import main

if __name__ == "__main__":  # importing the module (the API reference does) runs nothing
    sys.exit(main())
