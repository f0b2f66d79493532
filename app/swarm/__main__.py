"""``python -m atm4d.swarm SCENARIO ...`` (same arguments as ``atm4d swarm``)."""

import sys

from atm4d.swarm.command import main

sys.exit(main())
