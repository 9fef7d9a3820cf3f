"""ergorig: the command line.

Argument parsing (:mod:`ergorig.main`, one module per subcommand in
:mod:`ergorig.commands`) and the terminal's plumbing (:mod:`ergorig.cli_util`:
exit codes, JSON, output checks).  Everything a command runs lives in the
packages below it: a rig composed in :mod:`rig`, discovery's runs in
:mod:`discovery_service`, figures in :mod:`reports`, the project's own
experiments in :mod:`harness`.
"""

from contract.version import VERSION as __version__

__all__ = ["__version__"]
