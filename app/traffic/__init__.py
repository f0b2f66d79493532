"""``atm4d traffic``: the live airspace as a real distributed system under a stream of UAVs.

The live NM (``atm4d nm --live``) runs as a process; UAVs arrive as a Poisson process (or at
given times), each its own agent process that requests, plans in the window it is granted,
waits on the ground for its departure slot, flies on the airspace clock and exits once it has
landed. The package, one idea per module:

* :mod:`~atm4d.traffic.arrivals`: request times and the pads (start/target pairs) UAVs fly between;
* :mod:`~atm4d.traffic.launcher`: :func:`run_traffic` (start, feed, stop, collect) and its result;
* :mod:`~atm4d.traffic.flags`, :mod:`~atm4d.traffic.command`: the command line.
"""
