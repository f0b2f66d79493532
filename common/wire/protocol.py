"""The NM <-> UAV agent wire protocol in one name: its messages, codec and counters.

``from atm4d.common.wire import protocol as P`` gives every public name of
:mod:`~atm4d.common.wire.messages` (key expressions, limits, message types),
:mod:`~atm4d.common.wire.codec` (encode / decode), :mod:`~atm4d.common.wire.fields` (unpack,
arrays) and :mod:`~atm4d.common.wire.counters` (refusal classes, counters). ``docs/protocol.md`` is the specification.
"""

from atm4d.common.wire.codec import *  # noqa: F403
from atm4d.common.wire.fields import *  # noqa: F403
from atm4d.common.wire.counters import *  # noqa: F403
from atm4d.common.wire.messages import *  # noqa: F403
