"""``python -m stereotriax``: the ``stereotriax`` command."""

import sys

from stereotriax.cli import main

if __name__ == "__main__":
    sys.exit(main())
