"""The city_district scenario: made by its script, what the task of a district asks, and loadable."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

from atm4d.common.vertiports import vertiport_at
from atm4d.scenarios.ed269 import parse_epoch, zones_from_ed269
from atm4d.scenarios.loader import load_scenario

ROOT = Path(__file__).resolve().parent.parent
FILE = ROOT / "scenarios" / "city_district.toml"


def test_the_packaged_file_is_what_its_script_writes():
    from atm4d.scenarios.make_city_district import scenario

    made = scenario()
    assert made == FILE.read_text(encoding="utf-8")
    assert "python scenarios/make_city_district.py > scenarios/city_district.toml" in made.splitlines()[0]


def test_the_district_has_its_buildings_geofences_vertiports_and_landing_uavs():
    data = tomllib.loads(FILE.read_text(encoding="utf-8"))
    air = data["airspace"]
    assert (air["edge_m"], air["floor_m"], air["ceiling_m"]) == (1000.0, 0.0, 120.0)
    obstacles = data["obstacle"]
    assert len(obstacles) >= 40 and {o["kind"] for o in obstacles} == {"box", "prism"}
    heights = [o["max_m"][2] if o["kind"] == "box" else o["z_max_m"] for o in obstacles]
    assert min(heights) < 30 and max(heights) > 90  # varied
    zones = data["zone"]
    assert len(zones) == 3 and sum("active_steps" in z for z in zones) == 1
    assert data["safety"]["uncertainty"] == "closed_loop" and data["safety"]["scope"] == "dwell"
    assert len(data["vertiport"]) == 6 and all("from" in u and "to" in u for u in data["uav"])
    assert data["traffic"]["rate_per_min"] == 60.0 and data["traffic"]["duration_s"] == 600.0
    # the geofences are the sample ED-269 file's, on the scenario's clock
    sample = json.loads((ROOT / "examples" / "city_district_zones.json").read_text())
    from atm4d.scenarios.make_city_district import EPOCH, ORIGIN

    imported = zones_from_ed269(sample, ORIGIN, epoch=parse_epoch(EPOCH), dt_s=data["planning"]["dt_s"],
                                authorised={"SCHOOL-1": ["u8"]})
    assert [z["id"] for z in imported] == [z["id"] for z in zones]
    assert [z.get("active_steps") for z in imported] == [z.get("active_steps") for z in zones]


def test_it_loads_with_every_uav_on_vertiports():
    sc = load_scenario("city_district")
    assert len(sc.vertiports) == 6 and len(sc.requests) == 8
    for r in sc.requests:
        assert vertiport_at(r.start_state, sc.vertiports) is not None
        assert vertiport_at(r.target_m, sc.vertiports) is not None
    assert len(sc.params.airspace.obstacles) >= 43  # the buildings and the two constraining zones
