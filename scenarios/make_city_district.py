"""Writes ``scenarios/city_district.toml``: a 1 km x 1 km x 120 m city district.

Run from the repository's root::

    python scenarios/make_city_district.py > scenarios/city_district.toml

The district is deterministic (the seed below): a 7 x 7 grid of blocks 90 m wide with streets
50 m wide between them; six blocks on the outer ring are open squares with a vertiport each,
the others hold 46 buildings (boxes of varied heights, a few hexagonal towers and triangular
prisms, some blocks split in two). The three geofences are the EUROCAE ED-269 zones of
``examples/city_district_zones.json`` imported into the local frame (``atm4d zones import``'s
conversion, with the same origin and clock), so the scenario plans against a real zone file.
Eight closed-loop UAVs fly between the vertiports and land (a calm vehicle: its closed-loop safety
radius stays under 5 m, so a street keeps a corridor once the buildings are inflated by it, and
the pads' hover points are 8 m up, clear of the floor by it); the ``[traffic]`` table makes
``atm4d traffic city_district`` a 10-minute session at 60 requests a minute.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from atm4d.scenarios.ed269 import GeoOrigin, parse_epoch, zones_from_ed269, zones_toml

SEED = 2026
ORIGIN = GeoOrigin(46.2044, 6.1432, 375.0)
EPOCH = "2026-06-01T14:00:00Z"
DT_S = 2.0
HORIZON_STEPS = 55  # 110 s: a UAV at 14 m/s crosses the 1 km district in ~75 s plus its climb
CENTRES_M = (-420.0, -280.0, -140.0, 0.0, 140.0, 280.0, 420.0)
HALF_BLOCK_M = 45.0
PAD_Z_M = 8.0  # the hover point over a pad (UAVs depart from and land at it): above the floor by r_t
#: the open squares: (vertiport id, block centre)
VERTIPORTS = (("V1", (-420.0, -420.0)), ("V2", (0.0, -420.0)), ("V3", (420.0, -420.0)),
              ("V4", (-420.0, 420.0)), ("V5", (0.0, 420.0)), ("V6", (420.0, 420.0)))
#: (id, from, to, earliest_step, latest_step or None); UAVs that share a pad depart after the
#: earlier one's turnaround. Fixed departures: each UAV is one solve (a window probes a solve per
#: slot, and a district's solves are long)
UAVS = (("u1", "V1", "V4", 0, None), ("u2", "V3", "V6", 0, None), ("u3", "V5", "V2", 0, None),
        ("u4", "V6", "V5", 0, None), ("u5", "V2", "V1", 0, None), ("u6", "V1", "V5", 5, None),
        ("u7", "V6", "V2", 6, None), ("u8", "V2", "V4", 8, None))
TOWERS = {(280.0, 0.0), (-280.0, 140.0), (0.0, -140.0), (140.0, 280.0)}  # hexagonal prisms
TRIANGLES = {(-280.0, -140.0), (280.0, -280.0)}
ZONES_FILE = Path(__file__).resolve().parent.parent / "examples" / "city_district_zones.json"


def _f(x: float) -> str:
    return repr(round(float(x), 3) + 0.0)


def _vec(values) -> str:
    return "[" + ", ".join(_f(v) for v in values) + "]"


def _polygon(points) -> str:
    return "[" + ", ".join(_vec(p) for p in points) + "]"


def buildings(rng: np.random.Generator) -> list[str]:
    """The ``[[obstacle]]`` tables, block by block (row-major from the south-west)."""
    pads = {c for _, c in VERTIPORTS}
    out: list[str] = []
    for cy in CENTRES_M:
        for cx in CENTRES_M:
            if (cx, cy) in pads:
                continue
            bid = f"b{len(out) + 1:02d}"
            if (cx, cy) in TOWERS:
                r = 35.0
                hexagon = [(cx + r * math.cos(k * math.pi / 3), cy + r * math.sin(k * math.pi / 3)) for k in range(6)]
                out.append(f'[[obstacle]]\nid = "{bid}"\nkind = "prism"\npolygon_m = {_polygon(hexagon)}\n'
                           f"z_min_m = 0.0\nz_max_m = {_f(rng.uniform(95.0, 115.0))}")
            elif (cx, cy) in TRIANGLES:
                h = HALF_BLOCK_M
                triangle = [(cx - h, cy - h), (cx + h, cy - h), (cx - h, cy + h)]
                out.append(f'[[obstacle]]\nid = "{bid}"\nkind = "prism"\npolygon_m = {_polygon(triangle)}\n'
                           f"z_min_m = 0.0\nz_max_m = {_f(rng.uniform(30.0, 60.0))}")
            elif rng.random() < 0.25:  # two buildings with a 10 m passage between them
                h = HALF_BLOCK_M
                for lo, hi in ((cx - h, cx - 5.0), (cx + 5.0, cx + h)):
                    bid = f"b{len(out) + 1:02d}"
                    out.append(f'[[obstacle]]\nid = "{bid}"\nkind = "box"\nmin_m = {_vec((lo, cy - h, 0.0))}\n'
                               f"max_m = {_vec((hi, cy + h, rng.uniform(12.0, 60.0)))}")
            else:
                h = HALF_BLOCK_M - rng.uniform(0.0, 10.0)
                out.append(f'[[obstacle]]\nid = "{bid}"\nkind = "box"\nmin_m = {_vec((cx - h, cy - h, 0.0))}\n'
                           f"max_m = {_vec((cx + h, cy + h, rng.uniform(12.0, 90.0)))}")
    return out


def scenario() -> str:
    rng = np.random.default_rng(SEED)
    solids = buildings(rng)
    zones = zones_from_ed269(json.loads(ZONES_FILE.read_text(encoding="utf-8")), ORIGIN, epoch=parse_epoch(EPOCH),
                             dt_s=DT_S, authorised={"SCHOOL-1": ["u8"]})
    header = [
        "Generated by `python scenarios/make_city_district.py > scenarios/city_district.toml` (edit the script).",
        f"A 1 km x 1 km x 120 m city district: 7 x 7 blocks of 90 m with 50 m streets, {len(solids)} buildings",
        "(boxes, a few hexagonal towers and triangular prisms), the three ED-269 geofences of",
        "examples/city_district_zones.json",
        f"(origin {ORIGIN.lat_deg}, {ORIGIN.lon_deg}, {ORIGIN.alt_m:g} m; step 0 at {EPOCH}), six vertiports on open",
        "squares, eight closed-loop UAVs that land on them, and a 10-minute traffic session at 60/min.",
    ]
    lines = [f"# {h}" for h in header]
    lines += ['name = "city_district"',
              f'description = "1 km city district: {len(solids)} buildings, 3 ED-269 geofences (one timed), '
              '6 vertiports, closed loop"',
              "seed = 0", "",
              "[airspace]", "edge_m = 1000.0", "floor_m = 0.0", "ceiling_m = 120.0", "target_edge_m = 4.0", "",
              "[vehicle]", "u_max_n = 30.0", "du_max_n = 5.0", "sigma_alpha_m_s2 = [0.02, 0.02, 0.02]", "", "[safety]", 'uncertainty = "closed_loop"',
              'scope = "dwell"', "dwell_steps = 2", "",
              "[planning]", f"dt_s = {DT_S}", f"horizon_steps = {HORIZON_STEPS}", "",
              "[traffic]", "rate_per_min = 60.0", "duration_s = 600.0", "max_delay_s = 60.0", ""]
    for vid, (x, y) in VERTIPORTS:
        lines += ["[[vertiport]]", f'id = "{vid}"', f"position_m = {_vec((x, y, PAD_Z_M))}", "capacity = 1",
                  "turnaround_steps = 2", ""]
    for uid, src, dst, earliest, latest in UAVS:
        lines += ["[[uav]]", f'id = "{uid}"', f'from = "{src}"', f'to = "{dst}"']
        if earliest:
            lines.append(f"earliest_step = {earliest}")
        if latest is not None:
            lines.append(f"latest_step = {latest}")
        lines.append("")
    lines += ["\n\n".join(solids), zones_toml(zones).rstrip("\n")]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(scenario(), end="")
