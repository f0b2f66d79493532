"""The Network Manager process (``atm4d nm``, ``python -m atm4d.nm.main``).

Its public surface is what ``__all__`` lists, imported from this package (``from atm4d.nm
import read_journal``), and the process's entry point ``atm4d.nm.main.run``, which the CLI
names as a command; every other module and name of the package is the NM's own.
``tests/test_layers.py`` fails when the application or the benchmarks use anything else.
"""

from atm4d.nm.config import LiveConfig
from atm4d.nm.flags import add_live_clock_args, add_nm_args, fallback_after, live_clock_config, live_config
from atm4d.nm.journal import read_journal

__all__ = ["LiveConfig", "add_live_clock_args", "add_nm_args", "fallback_after", "live_clock_config", "live_config",
           "read_journal"]
