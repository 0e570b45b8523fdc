"""The ``volskin`` entry point: signal handling first, everything else after.

Importing the command line (click, numpy, usd-core) takes 0.2–0.6 s; a SIGINT in
that time would print a KeyboardInterrupt traceback and exit 1, a SIGTERM would kill the
process without a word. Nothing can have been written yet, so until ``cli`` installs its own
handling a signal ends the process at once with its documented code and line.
"""

from __future__ import annotations

import os
import signal

_EARLY = {signal.SIGINT: (130, "interrupted (SIGINT)"),
          signal.SIGTERM: (143, "terminated (SIGTERM)")}


def _on_early_signal(signum, frame):  # noqa: ARG001 - signal handler signature
    code, what = _EARLY[signum]
    os.write(2, f"volskin: error: {what}; no output was written\n".encode())
    os._exit(code)


def main() -> None:
    for signum in _EARLY:
        signal.signal(signum, _on_early_signal)
    from ._memory import keep_freed_memory

    keep_freed_memory()  # a process-wide allocator setting: the command line's to make
    from .cli import main as run

    run()
