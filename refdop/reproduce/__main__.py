import os
import signal
import sys


def _early_stop(signum, frame):
    """SIGINT or SIGTERM while the command still imports: one line, nothing written."""
    os.write(2, f"refdop: interrupted ({signal.Signals(signum).name}) before the "
                "reproduction started; nothing was written\n".encode())
    os._exit(128 + signum)


if __name__ == "__main__":  # worker processes re-import this module: they must not run it
    for _sig in (signal.SIGINT, signal.SIGTERM):  # before the slow imports
        signal.signal(_sig, _early_stop)
    from refdop.reproduce.cli import main

    sys.exit(main())
