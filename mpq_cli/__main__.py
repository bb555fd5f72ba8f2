"""``python -m mpq_cli``: the same as the ``mpq`` console script."""

import sys

from mpq_cli.cli import main

if __name__ == "__main__":
    sys.exit(main())
