"""The exit codes of every nnrl command line (train, explain, render, study, diagnose), in one place.

Where one fits they are BSD's ``sysexits.h`` codes, and a signal's is the shell's 128 + signal:

====  ===============================================================================
0     done
1     a part failed (a cell of a study; the explanations or the videos after training)
2     bad input: one line naming the bad value, nothing written
74    a write failed (``EX_IOERR``)
75    the folder is in use by another process (``EX_TEMPFAIL``: try again later)
130   interrupted by SIGINT; 143 by SIGTERM (run the same command again to continue)
====  ===============================================================================

Plain data, imported by the command lines before anything heavy (issue 29).
"""

import signal

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_IO = 74
EXIT_BUSY = 75
EXIT_INTERRUPTED = 128 + signal.SIGINT  # 130
# The signals a run stops on, saving a checkpoint: SIGINT (Ctrl-C) and SIGTERM (a scheduler's stop).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def interrupted_by(signum: int | None, otherwise: int = EXIT_INTERRUPTED) -> int:
  """The exit code of a command stopped by ``signum`` (one of STOP_SIGNALS): 128 + signum; ``otherwise`` else."""
  return 128 + int(signum) if signum in STOP_SIGNALS else otherwise
