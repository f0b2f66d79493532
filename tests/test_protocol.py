"""Protocol codec: round trips of every message, and malformed / hostile payloads."""

from __future__ import annotations

import dataclasses
import random

import msgpack
import numpy as np
import pytest

from atm4d.common.choices import PlanChoice
from atm4d.common.wire import protocol as P
from atm4d.common.errors import ProtocolError
from atm4d.common.planning.motion import propagate_means, safety_radii
from atm4d.common.params import Params, Vehicle
from atm4d.common.wire.transport import keyexpr_matches
from atm4d.common.types import SolveStatus, UavPlan

PARAMS = Params().replace(airspace={"edge_m": 60.0})


def make_plan(uav_id: str = "uav1", seed: int = 0, vehicle: Vehicle | None = None) -> UavPlan:
    rng = np.random.default_rng(seed)
    vehicle = vehicle or PARAMS.vehicle
    start = (30.0, 0.0, 0.0, -0.9, 0.0, 0.0)
    controls = rng.uniform(-10, 10, size=(PARAMS.planning.horizon_steps, 3))
    means = propagate_means(np.array(start), controls, vehicle, PARAMS.planning.dt_s)
    radii = safety_radii(vehicle, PARAMS.planning, PARAMS.safety)
    return UavPlan(uav_id, vehicle, start, (-30.0, 0.0, 0.0), controls, means, radii, 17)


def same_plan(a: UavPlan, b: UavPlan) -> None:
    assert a.uav_id == b.uav_id and a.vehicle == b.vehicle
    assert a.start_state == b.start_state and a.target_m == b.target_m and a.arrival_step == b.arrival_step
    for name in ("controls_n", "mean_states", "radii_m"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))  # bit-exact


def sample_messages() -> list:
    plan1, plan2 = make_plan("uav1", 1), make_plan("uav2", 2, Vehicle(chassis_radius_m=0.3, mass_kg=2.5))
    return [
        P.Request("uav1", 0, (30.0, 0.0, 0.0, -0.927, 0.0, 0.0), (-30.0, 0.0, 0.0)),
        P.Request("uav-7_b.c", 12, (1, 2, 3, 4, 5, 6), (0, 0, 0), Vehicle(mass_kg=2.0), (0.1, 0.2, 0.3),
                  earliest_step=0, index=3, pid=4242, sent_s=1.5),
        P.Ack("uav1", 3, 0, None),
        P.Ack("uav1", 4, 0, 7),
        P.Grant("uav3", 5, 3, 2, (plan1, plan2), 30.0, PARAMS, PlanChoice("dodecahedron", "cube", "fast")),
        P.Grant("uav3", 5, 1, 0, (), 30.0, PARAMS),
        P.Submission("uav3", 7, 3, 2, SolveStatus.OPTIMAL, plan1.controls_n, plan1.mean_states, plan1.radii_m, 17,
                     0.25, "ok"),
        P.Submission("uav3", 8, 3, 2, SolveStatus.INFEASIBLE, solve_time_s=0.5, message="no plan"),
        P.Commit(9, 2, "delta", (plan2,), 2, (0.125,)),
        P.Commit(10, 2, "full", (plan1, plan2), 2, (0.5, 0.125)),
        P.Commit(11, 0, "full", (), 0),
        P.Reject("uav4", 12, "unsafe", "separation violated at t=3", True, 4, 7, 0.1),
        P.Reject("uav4", 13, "out_of_turn", "no grant", False),
        P.Telemetry("uav1", 14, 3, 3.0, (1, 2, 3, 4, 5, 6), (1, 2, 3, 4, 5, 6.5), False),
        P.Sync("observer", 15, 3),
        P.Status(16, "planning", "distributed", 2, 4, 4, 2, 0, 3, "uav3"),
        P.Status(17, "done", "centralized", 1, None, 4, 4, 0, 0, ""),
    ]


def equal_msgs(a, b) -> None:
    assert type(a) is type(b)
    for name in a.__dataclass_fields__:
        va, vb = getattr(a, name), getattr(b, name)
        if isinstance(va, tuple) and va and isinstance(va[0], UavPlan):
            assert len(va) == len(vb)
            for pa, pb in zip(va, vb):
                same_plan(pa, pb)
        elif isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
            np.testing.assert_array_equal(va, vb)
        elif isinstance(va, tuple) and name != "committed" and name != "plans":
            assert tuple(float(x) for x in va) == tuple(float(x) for x in vb), name
        else:
            assert va == vb, name


@pytest.mark.parametrize("msg", sample_messages(), ids=lambda m: type(m).__name__)
def test_round_trip(msg) -> None:
    data = P.encode(msg)
    assert isinstance(data, bytes) and len(data) < P.MAX_PAYLOAD_BYTES
    out = P.decode(data)
    equal_msgs(msg, out)
    assert P.encode(out) == data  # canonical: re-encoding gives the same bytes


def test_typed_decoders_refuse_other_types() -> None:
    req = P.encode(sample_messages()[0])
    assert P.decode_request(req).uav_id == "uav1"
    with pytest.raises(ProtocolError, match="expected a 'commit'"):
        P.decode_commit(req)
    with pytest.raises(ProtocolError, match="expected"):
        P.decode(req, expect=("submission", "sync"))


def test_plan_wire_is_bit_exact_and_writable() -> None:
    plan = make_plan("uav9", 5)
    back = P.plan_from_wire(msgpack.unpackb(msgpack.packb(P.plan_to_wire(plan)), **P.UNPACK_LIMITS))
    same_plan(plan, back)


def test_decoded_arrays_are_writable_float64() -> None:
    sub = sample_messages()[6]
    out = P.decode(P.encode(sub))
    assert out.controls_n.dtype == np.float64 and out.controls_n.flags.writeable


def test_array_allow_list_and_shape_checks() -> None:
    good = P.encode_array(np.zeros((4, 3)))
    assert P.decode_array(good, "x", (None, 3)).shape == (4, 3)
    assert P.decode_array(P.encode_array(np.arange(3, dtype=np.int32)), "x", (3,)).dtype == np.float64
    for bad, match in [
        ({**good, "dtype": "|O"}, "not allowed"),
        ({**good, "dtype": ">f8"}, "not allowed"),
        ({**good, "dtype": "<c16"}, "not allowed"),
        ({**good, "shape": [4, 4]}, "does not match"),
        ({**good, "shape": [4]}, "dimensions"),
        ({**good, "shape": [4, -3]}, "does not match"),
        ({**good, "shape": [4, True]}, "does not match"),
        ({**good, "shape": [5, 3]}, "data bytes"),
        ({**good, "data": good["data"][:-1]}, "data bytes"),
        ({**good, "data": "text"}, "bytes"),
        ({"dtype": "<f8", "shape": [1, 3]}, "map with"),
        ({**good, "extra": 1}, "map with"),
        ([1, 2, 3], "map with"),
        ({**good, "shape": [10**9, 3]}, "exceed"),
        (P.encode_array(np.array([[np.nan, 0, 0]])), "non-finite"),
    ]:
        with pytest.raises(ProtocolError, match=match):
            P.decode_array(bad, "x", (None, 3))
    with pytest.raises(ProtocolError):
        P.encode_array(np.array(["a"]))


def _raw(d: dict) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def _request_dict() -> dict:
    return msgpack.unpackb(P.encode(sample_messages()[1]))


@pytest.mark.parametrize(
    "payload,match",
    [
        (b"", "empty"),
        (b"\xc1", "undecodable"),  # reserved byte
        (b"\x93\x01", "undecodable"),  # truncated array
        (_raw({"v": 1}) + b"\x00", "undecodable"),  # trailing bytes
        (b"\x91" * 100_000 + b"\x00", "undecodable"),  # 100k-deep nesting
        (b"\xdd\xff\xff\xff\xff", "undecodable"),  # array header claiming 4G items
        (b"\xdb\x00\x10\x00\x01" + b"a" * 10, "undecodable"),  # oversized str header
        (_raw({"v": 1, "type": "x" * 5000}), "undecodable"),  # str over the limit
        (_raw({"v": 1, "type": "request", "blob": b"\0" * (P.MAX_BIN_LEN + 1)}), "undecodable"),
        (_raw({str(i): i for i in range(P.MAX_MAP_LEN + 1)}), "undecodable"),
        (_raw({1: 2}), "undecodable"),  # non-string map key
        (b"\x81\xa1v\xa2\xff\xfe", "undecodable"),  # invalid UTF-8
        (msgpack.packb(msgpack.ExtType(1, b"xx")), "undecodable"),  # ext types are refused
        (_raw([1, 2, 3]), "must be a map"),
        (_raw({"type": "request"}), "version"),
        (_raw({"v": 2, "type": "request"}), "version"),
        (_raw({"v": True, "type": "request"}), "version"),
        (_raw({"v": 1}), "no type"),
        (_raw({"v": 1, "type": "teleport", "seq": 1}), "unknown message type"),
        (b"\x00" * (P.MAX_PAYLOAD_BYTES + 1), "cap"),
    ],
)
def test_malformed_payloads(payload: bytes, match: str) -> None:
    with pytest.raises(ProtocolError, match=match):
        P.decode(payload)


@pytest.mark.parametrize(
    "change,match",
    [
        ({"uav_id": "bad id!"}, "uav_id"),
        ({"uav_id": "x" * 65}, "uav_id"),
        ({"uav_id": 7}, "uav_id"),
        ({"seq": -1}, "seq"),
        ({"seq": True}, "seq"),
        ({"seq": 1.5}, "seq"),
        ({"start": [1, 2, 3]}, "start"),
        ({"start": [1, 2, 3, 4, 5, float("nan")]}, "start"),
        ({"start": [1, 2, 3, 4, 5, float("inf")]}, "start"),
        ({"start": [1, 2, 3, 4, 5, True]}, "start"),
        ({"start": "123456"}, "start"),
        ({"target": [0, 0]}, "target"),
        ({"vehicle": {"mass_kg": -1}}, "mass_kg"),
        ({"vehicle": {"warp_drive": 1}}, "warp_drive"),
        ({"vehicle": [1, 2]}, "vehicle"),
        ({"earliest_step": -2}, "earliest_step"),
        ({"index": "a"}, "index"),
        ({"sent_s": float("nan")}, "sent_s"),
        ({"extra_field": 1}, "unknown field"),
    ],
)
def test_request_schema_violations(change: dict, match: str) -> None:
    d = {**_request_dict(), **change}
    with pytest.raises(ProtocolError, match=match):
        P.decode(_raw(d))


def test_missing_field_is_refused() -> None:
    d = _request_dict()
    del d["target"]
    with pytest.raises(ProtocolError, match="missing"):
        P.decode(_raw(d))


def test_submission_plan_must_match_status() -> None:
    ok, none = sample_messages()[6], sample_messages()[7]
    d = msgpack.unpackb(P.encode(ok))
    d["status"] = "infeasible"
    with pytest.raises(ProtocolError, match="must not carry"):
        P.decode(_raw(d))
    d = msgpack.unpackb(P.encode(none))
    d["status"] = "optimal"
    with pytest.raises(ProtocolError, match="needs controls"):
        P.decode(_raw(d))
    d = msgpack.unpackb(P.encode(ok))
    d["means"] = P.encode_array(np.zeros((5, 6)))  # not T+1 rows
    with pytest.raises(ProtocolError, match="does not match"):
        P.decode(_raw(d))
    d = msgpack.unpackb(P.encode(ok))
    d["status"] = "fabulous"
    with pytest.raises(ProtocolError, match="status"):
        P.decode(_raw(d))
    # a stopped solve comes with its plan or without one; whether it has one is the arrays'
    for stop in ("time_limit", "work_limit", "interrupted"):
        with_plan = P.decode(P.encode(dataclasses.replace(ok, status=SolveStatus(stop))))
        without = P.decode(P.encode(dataclasses.replace(none, status=SolveStatus(stop))))
        assert with_plan.status.value == stop and with_plan.has_plan and with_plan.arrival_step == 17
        assert without.status.value == stop and not without.has_plan
        d = msgpack.unpackb(P.encode(dataclasses.replace(ok, status=SolveStatus(stop))))
        d["radii"] = None  # a plan is whole or absent
        with pytest.raises(ProtocolError, match="needs controls"):
            P.decode(_raw(d))


def test_grant_checks_plans_and_params() -> None:
    grant = sample_messages()[4]
    d = msgpack.unpackb(P.encode(grant))
    d["params"] = {"planning": {"horizon_steps": 5}}
    with pytest.raises(ProtocolError, match="horizon"):
        P.decode(_raw(d))
    d = msgpack.unpackb(P.encode(grant))
    d["params"] = {"airspace": {"edge_m": -5}}
    with pytest.raises(ProtocolError, match="params"):
        P.decode(_raw(d))
    d = msgpack.unpackb(P.encode(grant))
    d["committed"] = [d["committed"][0], d["committed"][0]]
    with pytest.raises(ProtocolError, match="duplicate"):
        P.decode(_raw(d))
    d = msgpack.unpackb(P.encode(grant))
    d["committed"][0]["radii"] = P.encode_array(-np.ones(21))
    with pytest.raises(ProtocolError, match="negative"):
        P.decode(_raw(d))
    for name in ("variant", "polyhedron", "formulation"):  # each a name of its choice, or refused whole
        d = msgpack.unpackb(P.encode(grant))
        d[name] = "teleport"
        with pytest.raises(ProtocolError, match=name) as err:
            P.decode(_raw(d))
        assert err.value.code == "bad_field"


def test_commit_consistency() -> None:
    d = msgpack.unpackb(P.encode(sample_messages()[9]))
    d["count"] = 5
    with pytest.raises(ProtocolError, match="count"):
        P.decode(_raw(d))
    d = msgpack.unpackb(P.encode(sample_messages()[8]))
    d["version"] = 0
    with pytest.raises(ProtocolError, match="delta"):
        P.decode(_raw(d))
    with pytest.raises(ProtocolError):
        P.encode(P.Commit(1, 1, "partial", (), 0))


def test_reject_codes_and_reason_cap() -> None:
    with pytest.raises(ProtocolError, match="code"):
        P.encode(P.Reject("uav1", 1, "because", "x"))
    r = P.decode(P.encode(P.Reject("uav1", 1, "error", "x" * 5000)))
    assert len(r.reason) == P.MAX_REASON_LEN
    d = msgpack.unpackb(P.encode(r))
    d["final"] = 1
    with pytest.raises(ProtocolError, match="final"):
        P.decode(_raw(d))


def test_encoder_refuses_oversized_messages() -> None:
    plans = tuple(make_plan(f"u{i}", i) for i in range(3))
    small = P.encode(P.Commit(1, 3, "full", plans, 3))
    assert len(small) < 20_000
    with pytest.raises(ProtocolError):
        P.encode(P.Request("uav1", -1, (0,) * 6, (0,) * 3))
    with pytest.raises(ProtocolError, match="not a protocol message"):
        P.encode(object())  # type: ignore[arg-type]


def test_keys() -> None:
    assert P.key("req", "uav1") == "atm4d/req/uav1"
    assert P.key_all("plan") == "atm4d/plan/*"
    assert P.parse_key("atm4d/plan/uav3") == ("plan", "uav3")
    for bad in ("atm4d/plan", "atm4d/plan/a/b", "other/plan/uav1", "atm4d/warp/uav1", "atm4d/plan/bad id"):
        with pytest.raises(ProtocolError):
            P.parse_key(bad)
    with pytest.raises(Exception):
        P.key("req", "a/b")
    assert keyexpr_matches("atm4d/req/*", "atm4d/req/uav1")
    assert not keyexpr_matches("atm4d/req/*", "atm4d/req/uav1/x")
    assert keyexpr_matches("atm4d/**", "atm4d/req/uav1")
    assert keyexpr_matches("atm4d/**/uav1", "atm4d/uav1")
    assert keyexpr_matches("**", "a")
    assert not keyexpr_matches("atm4d/commit", "atm4d/commit/x")


def test_random_and_mutated_payloads_only_raise_protocol_error() -> None:
    rng = random.Random(1234)
    valid = [P.encode(m) for m in sample_messages()]
    decoded = 0
    for i in range(6000):
        if i % 3 == 0:
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64)))
        else:
            data = bytearray(rng.choice(valid))
            for _ in range(rng.randint(1, 8)):
                op = rng.random()
                pos = rng.randrange(len(data)) if data else 0
                if op < 0.5 and data:
                    data[pos] = rng.getrandbits(8)
                elif op < 0.75:
                    del data[pos:pos + rng.randint(1, 16)]
                else:
                    data[pos:pos] = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 8)))
            data = bytes(data)
        try:
            P.decode(data)
            decoded += 1
        except ProtocolError:
            pass  # anything else is a bug and fails the test
    assert decoded < 6000
