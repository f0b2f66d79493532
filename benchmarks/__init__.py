"""Commands that print figures (``python -m benchmarks.NAME``); none of them asserts a timing."""

from __future__ import annotations

import sys
from typing import Callable, NoReturn


def run_command(main: Callable[[], int], prog: str) -> NoReturn:
    """Exit with ``main()``'s code; a Ctrl-C (or SIGTERM, SIGHUP: the same stop) ends with one
    line and exit 130 (143, 129) instead of a traceback (no benchmark writes its JSON or figure
    before its last solve, so nothing is left half written)."""
    from atm4d.common.process import contract

    contract.raise_on_stop_signals()
    try:
        code = main()
    except KeyboardInterrupt:
        print(f"{prog}: {contract.interrupted_text()}", file=sys.stderr)
        code = contract.interrupted_exit_code()
    sys.exit(code)
