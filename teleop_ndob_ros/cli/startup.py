"""Ctrl-C while the CLI imports its dependencies (numpy, rclpy: up to a second).

Imported first by :mod:`teleop_ndob_ros.cli`. Only when the package runs as the command (the
``teleop-ndob`` console script, or ``python -m teleop_ndob_ros.cli``, during whose module
search ``sys.argv[0]`` is ``'-m'``), never when a program imports it, it installs a SIGINT
handler that exits as an interrupted command does, without a traceback from the middle of an
import. :func:`~teleop_ndob_ros.cli.app.main` puts the default handler back once the imports
are done.
"""

from __future__ import annotations

import os
import signal
import sys


def _interrupted_while_starting(_signum: int, _frame: object) -> None:
    sys.stderr.write('teleop-ndob: interrupted\n')
    sys.stderr.flush()
    os._exit(130)


#: True when this process is the ``teleop-ndob`` command itself.
AS_COMMAND = os.path.basename(sys.argv[0]) == 'teleop-ndob' or sys.argv[0] == '-m'
if AS_COMMAND:
    signal.signal(signal.SIGINT, _interrupted_while_starting)
    # Before numpy and scipy load their OpenBLAS: one thread (core/blas.py: every matrix
    # here is small, and an idle worker spins on the other core after each call)
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')


def imports_done() -> None:
    """Ctrl-C is a KeyboardInterrupt again (the funnel reports it, status 130)."""
    if AS_COMMAND:
        signal.signal(signal.SIGINT, signal.default_int_handler)
