"""What the processes (``atm4d.nm``, ``atm4d.uav_agent``) and their launcher (``atm4d.swarm``) share.

* :mod:`~atm4d.common.process.flags`: the command-line flags all of them take (argparse only);
* :mod:`~atm4d.common.process.contract`: the agreement between a process and its launcher (exit
  codes, summary lines, the ready file, logging, the module each process runs as).

The processes import this instead of each other, so ``uav_agent`` never imports ``nm``.
"""
