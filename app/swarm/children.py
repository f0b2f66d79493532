"""The command lines of the launcher's children, and the files they write, in one place.

The NM runs as ``python -m atm4d.nm.main`` and every agent as ``python -m atm4d.uav_agent.main``
(:func:`atm4d.common.process.contract.command`); :class:`Commands` adds the flags of one run,
:class:`Workdir` names every file of the run's work directory.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from atm4d.common.choices import PlanChoice
from atm4d.common.process.contract import AGENT_MODULE, NM_MODULE, command
from atm4d.common.wire.signing import public_key_path


@dataclass(frozen=True)
class Workdir:
    """The files of one swarm run: parameters, the NM's plan file, journal, ready file, logs."""

    path: Path

    @classmethod
    def at(cls, workdir: str | Path | None, prefix: str) -> "Workdir":
        """The user's ``--workdir`` as an absolute path (the children run inside it, so a
        relative one would name a folder inside itself), or a new temporary folder."""
        return cls(Path(tempfile.mkdtemp(prefix=prefix)) if workdir is None else Path(workdir).resolve())

    @property
    def params(self) -> Path:
        return self.path / "params.json"

    @property
    def nm_plans(self) -> Path:
        return self.path / "nm_plans.json"

    @property
    def journal(self) -> Path:
        return self.path / "nm_journal.sqlite"

    @property
    def nm_ready(self) -> Path:
        return self.path / "nm_ready.json"

    @property
    def nm_summary(self) -> Path:
        return self.path / "nm_summary.json"

    @property
    def nm_out(self) -> Path:
        return self.path / "nm.out"

    @property
    def nm_log(self) -> Path:
        return self.path / "nm.log"

    @property
    def secrets(self) -> Path:
        return self.path / "secrets"

    @property
    def registry(self) -> Path:
        """The registered vehicles of the run's UAVs (``atm4d nm --registry``)."""
        return self.path / "registry.json"

    @property
    def vertiports(self) -> Path:
        """The scenario's vertiports (``atm4d nm --vertiports``)."""
        return self.path / "vertiports.json"

    @property
    def nm_key(self) -> Path:
        """The NM's signing key of this run (its public half: :func:`atm4d.common.wire.signing.public_key_path`)."""
        return self.path / "nm_signing.key"

    @property
    def authority_pub(self) -> Path:
        """The public key of a traffic session's airspace authority (its private half stays in the
        launcher's memory): the zones the NM takes (``atm4d nm --authority-key``)."""
        return self.path / "authority.pub"

    def nm_records(self, restarts: int) -> Path:
        return self.path / ("nm.jsonl" if restarts == 0 else f"nm_{restarts}.jsonl")

    def agent_out(self, uav_id: str) -> Path:
        return self.path / f"agent_{uav_id}.out"

    def agent_log(self, uav_id: str) -> Path:
        return self.path / f"agent_{uav_id}.log"

    def agent_records(self, uav_id: str) -> Path:
        return self.path / f"agent_{uav_id}.jsonl"

    def clear_stale(self) -> None:
        """A reused work directory must not resume an old run: no old plan file, journal or NM key."""
        j = self.journal
        for stale in (self.nm_plans, j, Path(f"{j}-wal"), Path(f"{j}-shm"), self.nm_key, public_key_path(self.nm_key)):
            stale.unlink(missing_ok=True)

    def secret_paths(self) -> tuple[Path, ...]:
        """What holds the run's secrets: its credentials (:attr:`secrets`) and the NM's private signing key."""
        return self.secrets, self.nm_key

    def remove_secrets(self) -> None:
        """The run's secrets (:meth:`secret_paths`); the logs stay."""
        shutil.rmtree(self.secrets, ignore_errors=True)
        self.nm_key.unlink(missing_ok=True)

    def new_run_keys(self, registry: Any) -> None:
        """This run's NM key pair (fresh, so nothing signed in an earlier run verifies) and registry."""
        from atm4d.common.wire.signing import NmSigner

        NmSigner.generate().save(self.nm_key)
        self.registry.write_text(json.dumps(registry.to_dict()))


def fault_argv(specs: Sequence[Any], seed: int) -> list[str]:
    """``--fault SPEC ... --fault-seed N`` for :class:`atm4d.common.wire.faults.FaultSpec` s ([] without)."""
    out: list[str] = []
    for f in specs:
        out += ["--fault", f.text()]
    if specs:
        out += ["--fault-seed", str(int(seed))]
    return out


@dataclass(frozen=True)
class Commands:
    """Everything a run passes to its children on their command lines."""

    python: str
    wd: Workdir
    seed: int
    mode: str
    order: str
    choice: PlanChoice
    expect: int
    timeout_s: float
    time_scale: float
    fly: bool
    journal: bool
    lease_ms: int | None = None
    allow_remote: bool = False
    faults: tuple[str, ...] = ()  # fault_argv()
    nm_extra: tuple[str, ...] = ()
    agent_extra: tuple[str, ...] = ()

    def connection(self, mode: str, *, listen: Sequence[str] = (), connect: Sequence[str] = (),
                   auth_file: str | None = None) -> list[str]:
        """The Zenoh flags of a child (``--zenoh-mode``, endpoints, lease, ``--auth-file``)."""
        from atm4d.common.wire.zenoh_transport import connection_argv

        return connection_argv(mode, listen=listen, connect=connect, lease_ms=self.lease_ms,
                               allow_remote=self.allow_remote, auth_file=auth_file)

    def nm(self, conn: Sequence[str], *, crash_after_journal: int | None = None,
           records: Path | None = None) -> list[str]:
        """The NM: expects every UAV, writes its plan file, summary and ready file into the work directory."""
        wd = self.wd
        argv = ["--params", str(wd.params), "--mode", self.mode, "--order", self.order, "--seed", str(self.seed),
                "--variant", self.choice.variant, "--polyhedron", self.choice.polyhedron,
                "--formulation", self.choice.formulation,
                "--expect", str(self.expect), "--out", str(wd.nm_plans), "--summary", str(wd.nm_summary),
                "--ready-file", str(wd.nm_ready), "--registry", str(wd.registry), "--vertiports", str(wd.vertiports),
                "--signing-key", str(wd.nm_key), "--collect-timeout", str(max(60.0, min(600.0, self.timeout_s / 4))),
                "--linger", str(self.timeout_s), *conn, *self.faults, *self.nm_extra]
        if self.journal:
            argv += ["--journal", str(wd.journal)]
        if crash_after_journal is not None:
            argv += ["--crash-after-journal", str(int(crash_after_journal))]
        if records is not None:
            argv += ["--records", str(records)]
        return command(self.python, NM_MODULE, argv)

    def agent(self, req: Any, index: int, conn: Sequence[str], *, timeout_s: float,
              records: Path | None = None) -> list[str]:
        """One agent: its request as JSON, its rank, the run's parameters and seed."""
        from atm4d.uav_agent import request_to_json

        argv = ["--request", request_to_json(req), "--index", str(index), "--seed", str(self.seed),
                "--params", str(self.wd.params), "--time-scale", str(self.time_scale), "--timeout", str(timeout_s),
                "--nm-key", str(public_key_path(self.wd.nm_key)),
                *conn, *self.faults, *self.agent_extra]
        if not self.fly:
            argv.append("--no-fly")
        if records is not None:
            argv += ["--records", str(records)]
        return command(self.python, AGENT_MODULE, argv)
