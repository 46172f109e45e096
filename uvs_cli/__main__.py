"""``python -m uvs_cli`` and the ``uvs`` console script: the command line (uvs_cli.cli)."""

import os
import sys


def main() -> None:
    """``uvs``: uvs_cli.cli.run, with a Ctrl-C while the command line's modules are still being
    imported (its first tenth of a second) told in one line, as at any later moment (exit 130)."""
    try:
        from uvs_cli.cli import run
    except BaseException as exc:
        # a Ctrl-C, or one Python wrapped in a RuntimeError while a class was being built
        from uvs_cli.errors import interrupt_in

        if interrupt_in(exc) is None:
            raise
        print("uvs: interrupted", file=sys.stderr)
        sys.stderr.flush()
        os._exit(130)
    run()


if __name__ == "__main__":
    sys.argv[0] = "uvs"
    main()
