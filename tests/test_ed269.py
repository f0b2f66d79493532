"""ED-269 zones into the local frame (scenarios/ed269.py) and ``atm4d zones import``."""

from __future__ import annotations

import json
import math
import tomllib
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from atm4d.cli import main
from atm4d.common.errors import ConfigError
from atm4d.scenarios.ed269 import GeoOrigin, parse_epoch, zones_from_ed269, zones_toml

ORIGIN = GeoOrigin(46.2044, 6.1432, 375.0)
SAMPLE = Path(__file__).resolve().parent.parent / "examples" / "city_district_zones.json"
EPOCH = datetime(2026, 6, 1, 14, 0, tzinfo=timezone.utc)


def _lonlat(x_m: float, y_m: float) -> list[float]:
    lat, lon, _ = pymap3d.enu2geodetic(x_m, y_m, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    return [float(lon), float(lat)]


def _doc(projection: dict, *, restriction: str = "PROHIBITED", applicability=None, **volume) -> dict:
    geometry = {"uomDimensions": "M", "lowerLimit": 0, "lowerVerticalReference": "AGL", "upperLimit": 100,
                "upperVerticalReference": "AGL", "horizontalProjection": projection, **volume}
    return {"features": [{"identifier": "Z1", "restriction": restriction,
                          "applicability": applicability or [{"permanent": "YES"}], "geometry": [geometry]}]}


def test_the_origin_is_local_zero_and_100_m_north_is_y_100():
    north = _lonlat(0.0, 100.0)
    lat100 = ORIGIN.lat_deg + 100.0 / 111_150.0  # ~ 1 degree of latitude per 111 km here
    assert abs(north[1] - lat100) < 1e-5 and abs(north[0] - ORIGIN.lon_deg) < 1e-9
    zone, = zones_from_ed269(_doc({"type": "Circle", "center": [ORIGIN.lon_deg, ORIGIN.lat_deg], "radius": 5}),
                             ORIGIN)
    assert zone["circle_centre_m"] == pytest.approx([0.0, 0.0], abs=1e-6)
    zone, = zones_from_ed269(_doc({"type": "Circle", "center": north, "radius": 5}), ORIGIN)
    assert zone["circle_centre_m"] == pytest.approx([0.0, 100.0], abs=1e-3)
    # the same point with latitude moved by hand: ~100 m north, independent of pymap3d's inverse
    zone, = zones_from_ed269(_doc({"type": "Circle", "center": [ORIGIN.lon_deg, lat100], "radius": 5}), ORIGIN)
    assert abs(zone["circle_centre_m"][0]) < 1e-6 and zone["circle_centre_m"][1] == pytest.approx(100.0, abs=0.2)


def test_a_polygon_comes_counter_clockwise_without_its_closing_point():
    ring = [_lonlat(*p) for p in [(0, 0), (0, 50), (40, 50), (40, 0), (0, 0)]]  # clockwise, closed
    zone, = zones_from_ed269(_doc({"type": "Polygon", "coordinates": [ring]}), ORIGIN)
    poly = zone["polygon_m"]
    assert len(poly) == 4
    area2 = sum(poly[i][0] * poly[(i + 1) % 4][1] - poly[(i + 1) % 4][0] * poly[i][1] for i in range(4))
    assert area2 == pytest.approx(2 * 40 * 50, rel=1e-4)  # positive: counter-clockwise
    assert {tuple(round(c) for c in p) for p in poly} == {(0, 0), (0, 50), (40, 50), (40, 0)}
    assert zone["z_min_m"] == 0.0 and zone["z_max_m"] == 100.0 and "active_steps" not in zone


def test_limits_in_feet_and_above_mean_sea_level():
    circle = {"type": "Circle", "center": _lonlat(10, 10), "radius": 100}
    zone, = zones_from_ed269(_doc(circle, uomDimensions="FT", upperLimit=400), ORIGIN)
    assert zone["z_max_m"] == pytest.approx(121.92) and zone["circle_radius_m"] == pytest.approx(30.48)
    zone, = zones_from_ed269(_doc(circle, upperLimit=495, upperVerticalReference="AMSL"), ORIGIN)
    assert zone["z_max_m"] == pytest.approx(120.0)
    zone, = zones_from_ed269(_doc(circle, upperLimit=None), ORIGIN, ceiling_m=120.0)
    assert zone["z_max_m"] == 120.0


def test_time_windows_become_steps_and_authorised_uavs_come_from_the_caller():
    windows = [{"permanent": "NO", "startDateTime": "2026-06-01T14:00:10Z", "endDateTime": "2026-06-01T14:01:00Z"},
               {"permanent": "NO", "startDateTime": "2026-06-01T13:00:00Z", "endDateTime": "2026-06-01T13:30:00Z"},
               {"permanent": "NO", "startDateTime": "2026-06-01T13:59:00Z", "endDateTime": "2026-06-01T14:00:04Z"}]
    circle = {"type": "Circle", "center": _lonlat(0, 0), "radius": 10}
    zone, = zones_from_ed269(_doc(circle, restriction="REQ_AUTHORISATION", applicability=windows), ORIGIN,
                             epoch=EPOCH, dt_s=3.0, authorised={"Z1": ["uav2"]})
    # 10 s .. 60 s covers steps 3 (9 s) .. 20 (60 s); the window over before 14:00 is dropped; the
    # one that ends at 4 s reaches step 2 (6 s)
    assert zone["active_steps"] == [[3, 20], [0, 2]]
    assert zone["authorised"] == ["uav2"] and zone["restriction"] == "REQ_AUTHORISATION"
    over = [{"permanent": "NO", "startDateTime": "2026-06-01T13:00:00Z", "endDateTime": "2026-06-01T13:30:00Z"}]
    assert zones_from_ed269(_doc(circle, applicability=over), ORIGIN, epoch=EPOCH) == []


@pytest.mark.parametrize("doc, kwargs, words", [
    (_doc({"type": "Circle", "center": [6.1, 46.2], "radius": 5}, uomDimensions="NM"), {}, "uomDimensions"),
    (_doc({"type": "Circle", "center": [6.1, 46.2], "radius": 5}, upperVerticalReference="WGS84"), {},
     "VerticalReference"),
    (_doc({"type": "Circle", "center": [6.1, 46.2], "radius": 5}, upperLimit=None), {}, "--ceiling-m"),
    (_doc({"type": "LineString", "coordinates": []}), {}, "not supported"),
    (_doc({"type": "Polygon", "coordinates": [[[6.1, 46.2], [6.2, 46.2], [6.15, 46.21], [6.2, 46.3], [6.1, 46.3]]]}),
     {}, "not convex"),
    (_doc({"type": "Polygon", "coordinates": [[[6.1, 46.2], [6.2, 46.2], [6.2, 46.3]], [[6.1, 46.2]]]}), {}, "holes"),
    (_doc({"type": "Circle", "center": [6.1, 46.2], "radius": 5}, restriction="MAYBE"), {}, "restriction"),
    (_doc({"type": "Circle", "center": [6.1, 46.2], "radius": 5},
          applicability=[{"permanent": "NO", "startDateTime": "2026-06-01T14:00:00Z"}]), {}, "--epoch"),
    (_doc({"type": "Circle", "center": [6.1, 46.2], "radius": 5},
          applicability=[{"permanent": "NO", "schedule": [{"day": ["MON"]}]}]), {"epoch": EPOCH}, "schedule"),
    (_doc({"type": "Circle", "center": [6.1, 46.2], "radius": 5}), {"authorised": {"Z1": ["a"]}}, "REQ_AUTHORISATION"),
    (_doc({"type": "Circle", "center": [6.1, 46.2], "radius": 5}), {"authorised": {"Z9": ["a"]}}, "Z9"),
    ({"zones": []}, {}, "features"),
])
def test_what_is_not_supported_is_refused_in_one_line(doc, kwargs, words):
    with pytest.raises(ConfigError) as exc:
        zones_from_ed269(doc, ORIGIN, **kwargs)
    assert words in str(exc.value) and "\n" not in str(exc.value)


def test_the_sample_file_imports_and_its_tables_read_back(tmp_path, capsys):
    out = tmp_path / "zones.toml"
    argv = ["zones", "import", str(SAMPLE), "--origin", "46.2044,6.1432,375", "--epoch", "2026-06-01T14:00:00Z",
            "--dt-s", "3", "--authorise", "SCHOOL-1=uav1", "--out", str(out)]
    assert main(argv) == 0
    zones = tomllib.loads(out.read_text())["zone"]
    assert [z["id"] for z in zones] == ["HOSP-1", "EVENT-1", "SCHOOL-1"]
    direct = zones_from_ed269(json.loads(SAMPLE.read_text()), ORIGIN, epoch=parse_epoch("2026-06-01T14:00:00Z"),
                              dt_s=3.0, authorised={"SCHOOL-1": ["uav1"]})
    for written, z in zip(zones, direct):
        assert written.keys() == z.keys()
        for key, value in z.items():
            if key in ("polygon_m", "circle_centre_m"):
                assert np.allclose(written[key], value, atol=1e-3), key
            else:
                assert written[key] == (value if isinstance(value, (str, list)) else pytest.approx(value, abs=1e-3))
    assert zones[1]["active_steps"] == [[0, 20]] and zones[2]["authorised"] == ["uav1"]
    assert math.isclose(zones[2]["z_max_m"], 60.96)
    assert tomllib.loads(zones_toml(direct))["zone"][0]["id"] == "HOSP-1"


@pytest.mark.parametrize("argv, words", [
    (["--origin", "46.2,6.1"], "LAT,LON,ALT"),
    (["--origin", "146.2,6.1,0"], "lat"),
    (["--origin", "46.2,6.1,375", "--epoch", "tomorrow"], "ISO 8601"),
    (["--origin", "46.2,6.1,375", "--dt-s", "0"], "--dt-s"),
    (["--origin", "46.2,6.1,375", "--authorise", "SCHOOL-1"], "ZONE=UAV"),
    (["--origin", "46.2,6.1,375"], "--epoch"),  # EVENT-1 is time-windowed
])
def test_the_command_refuses_bad_input_with_exit_2(argv, words, capsys):
    assert main(["zones", "import", str(SAMPLE), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1


def test_the_command_refuses_a_file_that_is_not_json(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["zones", "import", str(bad), "--origin", "46.2,6.1,375"]) == 2
    assert "not JSON" in capsys.readouterr().err
    assert main(["zones", "import", str(tmp_path / "none.json"), "--origin", "46.2,6.1,375"]) == 2
