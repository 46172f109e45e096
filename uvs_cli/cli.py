"""The ``uvs`` command line (SPEC §6): the app of ``commands.shell`` with every command of
``uvs_cli.commands`` registered on it, and ``run``, the console script.

Exit codes (``commands.shell``): 0 success; 1 a check failed (``diff``, ``calibrate-bounds
--check``, ``replay`` or ``batch`` below ``--min-valid``); 2 bad usage or bad input; 3 a bug in
uvs or a pool worker killed; 130 interrupted (Ctrl-C), 143 terminated (SIGTERM); 141 when the
reader of stdout left early.
"""

from __future__ import annotations

# shell first: it sets the processes' BLAS threads before anything imports numpy
from uvs_cli.commands.shell import app, run
# each module registers its commands on the app as it is imported, in the order `uvs -h` lists them
from uvs_cli.commands import info, replay, gains, simulate, review, batch, annotate, init, rig

COMMANDS = (info, replay, gains, simulate, review, batch, annotate, init, rig)

__all__ = ["app", "run", "COMMANDS"]
