"""``python -m uvs_cli`` runs the ``uvs`` command line."""

import sys

from uvs_cli.cli import run

if __name__ == "__main__":
    sys.argv[0] = "uvs"
    run()
