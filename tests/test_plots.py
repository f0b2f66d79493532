"""Matplotlib figures (atm4d.common.outputs.plots, plan_plot): files are written, valid and free of pyplot state."""

from __future__ import annotations

import numpy as np
import pytest

from atm4d.common.errors import ConfigError
from atm4d.common.params import Params, Vehicle
from atm4d.common.outputs.plots import band_stats, plot_band, plot_cdf, plot_min_distance_pdf, plot_trajectories_3d
from atm4d.common.outputs.plan_plot import pair_curves, plot_run
from atm4d.common.outputs.records import PlanRecord
from atm4d.common.types import RunResult, UavOutcome, UavPlan, UavRequest

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
T = 20


def _png_size(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, "not a PNG"
    width = int.from_bytes(data[16:20], "big")
    height = int.from_bytes(data[20:24], "big")
    return len(data), width, height


def _uav_plan(k):
    start = np.array([-30.0 if k % 2 == 0 else 30.0, 0.0 if k < 2 else (30.0 if k == 2 else -30.0), 0.0])
    target = -start
    ms = np.zeros((T + 1, 6))
    ms[:, :3] = np.linspace(start, target, T + 1)
    ms[:, 2] = 3.0 * np.sin(np.linspace(0, np.pi, T + 1)) * (1 if k % 2 else -1)
    return UavPlan(f"{k + 1}", Vehicle(), (*start, 0, 0, 0), target, np.zeros((T, 3)), ms, np.linspace(0, 1, T + 1), 16)


@pytest.fixture(autouse=True)
def no_pyplot_figures():
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    yield
    assert plt.get_fignums() == before  # no figure leaked into pyplot's global state


def test_trajectories_3d_from_plans_and_records(tmp_path):
    plans = [_uav_plan(k) for k in range(4)]
    out = plot_trajectories_3d(plans, 60.0, tmp_path / "fig3.png", "4 UAVs - Centralized Dodec.")
    size, w, h = _png_size(out)
    assert size > 20_000 and w > 500 and h > 500
    rec = [PlanRecord.from_plan(p, source="nm", status="committed", target_edge_m=4.0, dt_s=1.0, wall_time_s=0.0)
           for p in plans[:2]]
    out2 = plot_trajectories_3d(rec, 60.0, tmp_path / "sub" / "fig3b.png", "", until_arrival=True)
    assert _png_size(out2)[0] > 10_000
    with pytest.raises(ConfigError):
        plot_trajectories_3d(plans, 0.0, tmp_path / "bad.png", "")
    with pytest.raises(ConfigError):
        plot_trajectories_3d([object()], 60.0, tmp_path / "bad.png", "")


def test_min_distance_pdf(tmp_path):
    rng = np.random.default_rng(7)
    pooled = np.r_[rng.normal(14.0, 1.5, 4000), rng.normal(18.0, 1.5, 2000)]
    out = plot_min_distance_pdf(pooled, 2.0, tmp_path / "fig4.png", title="toy example")
    assert _png_size(out)[0] > 10_000
    pairs = {"1-2": rng.normal(13.1, 1, 500), "1-3": rng.normal(18.4, 1, 500)}
    out2 = plot_min_distance_pdf(pairs, 2.0, tmp_path / "fig4_pairs.pdf", bins=40)
    assert out2.read_bytes()[:5] == b"%PDF-"
    with pytest.raises(ConfigError):
        plot_min_distance_pdf([np.nan], 2.0, tmp_path / "bad.png")


def test_min_distance_pdf_counts_each_sample_against_its_own_pairs_d_min(tmp_path):
    """Pairs of different vehicles have different d_min: a Monte Carlo result's (runs, pairs)
    distances are counted against their own pair's (as ``atm4d montecarlo --out-png`` draws)."""
    rng = np.random.default_rng(11)
    dist = np.c_[rng.normal(6.0, 1.0, 300), rng.normal(7.5, 1.0, 300)]  # pair 1: some below 6, not below 4
    d_min = np.array([6.0, 4.0])
    below = int(np.count_nonzero(dist[:, 0] < 6.0)) + int(np.count_nonzero(dist[:, 1] < 4.0))
    assert 100 < below < 200 and int(np.count_nonzero(dist < 4.0)) < below < int(np.count_nonzero(dist < 6.0))
    svg = plot_min_distance_pdf(dist, d_min, tmp_path / "mc.svg").read_text()
    assert f"({below}/600 below their pair" in svg and "= 6 m" in svg and "= 4 m" in svg
    with pytest.raises(ConfigError, match="one column per pair"):
        plot_min_distance_pdf(dist[:, :1], d_min, tmp_path / "bad.png")
    with pytest.raises(ConfigError, match="finite d_min"):
        plot_min_distance_pdf(dist, [np.nan], tmp_path / "bad.png")


def test_cdf_and_band(tmp_path):
    rng = np.random.default_rng(3)
    admitted = {"Distributed Dodec.": rng.integers(3, 9, 100), "Centralized Dodec.": rng.integers(6, 9, 100)}
    out = plot_cdf(admitted, tmp_path / "table2.png", "admitted UAVs")
    assert _png_size(out)[0] > 10_000

    samples = {n: rng.normal(10 + n, 1 + 0.2 * n, 50) for n in range(1, 9)}
    x, mean, p20, p80 = band_stats(samples)
    assert list(x) == list(range(1, 9))
    np.testing.assert_allclose(mean, [np.mean(samples[n]) for n in range(1, 9)])
    assert np.all(p20 < mean) and np.all(mean < p80)
    xs = {"Distributed": x[:6], "Centralized": x}
    bands = {"Distributed": (mean[:6], p20[:6], p80[:6]), "Centralized": (mean - 1, p20 - 1, p80 - 1)}
    out = plot_band(xs, bands, tmp_path / "fig5.png", "number of UAVs", "flying time [s]")
    assert _png_size(out)[0] > 10_000
    out = plot_band(x, {"one": (mean, p20, p80)}, tmp_path / "fig5b.svg", "n", "t")
    assert b"<svg" in out.read_bytes()[:2000]
    with pytest.raises(ConfigError):
        plot_band(x, {"bad": (mean[:3], p20, p80)}, tmp_path / "bad.png", "n", "t")
    with pytest.raises(ConfigError):
        plot_cdf({}, tmp_path / "bad.png", "x")


def test_cdf_of_solve_times_on_a_log_axis_with_reference_lines(tmp_path):
    """Solve times span a millisecond to the time limit: a log axis, zeros drawn at the floor,
    the step, the limit and the 95 % level as labelled lines."""
    rng = np.random.default_rng(5)
    times = {"fast": np.r_[0.0, rng.lognormal(-2.0, 1.5, 239)], "realtime": rng.lognormal(-4.0, 2.0, 240)}
    out = plot_cdf(times, tmp_path / "times.svg", "wall time per solve [s]", log_x=True,
                   vlines={"one step (1 s)": 1.0, "time limit (20 s)": 20.0}, hlines={"95 %": 0.95})
    svg = out.read_text()
    assert "one step (1 s)" in svg and "time limit (20 s)" in svg and "95 %" in svg
    assert "realtime (n=240)" in svg and "fast (n=240)" in svg  # the zero time is drawn, not dropped
    with pytest.raises(ConfigError, match="x_floor"):
        plot_cdf(times, tmp_path / "bad.png", "s", log_x=True, x_floor=0.0)


def test_a_figure_with_an_unknown_suffix_is_refused_in_one_line(tmp_path):
    with pytest.raises(ConfigError, match=r"ends in \.png, \.pdf, \.svg"):
        plot_cdf({"a": [1.0, 2.0]}, tmp_path / "cdf.txt", "x")
    assert not (tmp_path / "cdf.txt").exists()


@pytest.mark.slow
def test_plots_module_does_not_import_pyplot():
    import subprocess
    import sys

    code = "import sys, atm4d.common.outputs.plots; print('matplotlib.pyplot' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "False"


def test_plan_figure_of_a_run(tmp_path):
    """``atm4d plan --png`` / ``atm4d swarm --png``: the admitted plans' paths and spheres beside
    their pair distances, closest pair first (a rejected request in the run has no plan)."""
    params = Params().replace(planning={"horizon_steps": T})
    plans = [_uav_plan(k) for k in range(3)]
    outcomes = tuple(UavOutcome(UavRequest(p.uav_id, p.start_state, p.target_m), True, p) for p in plans)
    rejected = UavOutcome(UavRequest("9", (0.0, 0.0, 0.0, 0, 0, 0), (5.0, 0.0, 0.0)), False, reason="infeasible")
    run = RunResult(params, "distributed", tuple(p.uav_id for p in plans) + ("9",),
                    outcomes + (rejected,))
    out = plot_run(run, tmp_path / "plans.png", "three crossing UAVs")
    size, w, h = _png_size(out)
    assert size > 20_000 and w > 1000 and h > 400
    curves = pair_curves(plans, run)
    assert sorted(c.label for c in curves) == ["1-2", "1-3", "2-3"]
    # closest first: the smallest distance-minus-needed of the first pair is the least of all
    margins = [float(np.min((c.distance_m - c.needed_m)[1:c.needed_to + 1])) for c in curves]
    assert margins == sorted(margins) and margins == [c.margin_m for c in curves]
    np.testing.assert_allclose(curves[0].distance_m, np.linalg.norm(
        {p.uav_id: p for p in plans}[curves[0].label[0]].positions_m
        - {p.uav_id: p for p in plans}[curves[0].label[2]].positions_m, axis=1))


def test_pair_curves_of_plans_that_depart_apart_are_on_the_airspace_clock():
    import dataclasses

    params = Params().replace(planning={"horizon_steps": T})
    early, late = _uav_plan(0), dataclasses.replace(_uav_plan(1), start_step=3)
    run = RunResult(params, "distributed", ("1", "2"),
                    tuple(UavOutcome(UavRequest(p.uav_id, p.start_state, p.target_m), True, p) for p in (early, late)))
    (curve,) = pair_curves([early, late], run)
    assert curve.steps.tolist() == list(range(3, T + 1))  # the steps both have a row
    # the late plan's row 0 meets the early one's row 3, not its row 0
    np.testing.assert_allclose(curve.distance_m, np.linalg.norm(early.positions_m[3:] - late.positions_m[:T - 2], axis=1))
    assert curve.needed_from == 3  # from the later departure on, as the validator checks it


def test_plan_figure_marks_rejected_uavs_and_says_what_each_marker_is():
    from atm4d.common.outputs.plan_plot import REJECTED_COLOR, run_figure

    params = Params().replace(planning={"horizon_steps": T})
    plans = [_uav_plan(k) for k in range(3)]
    outcomes = tuple(UavOutcome(UavRequest(p.uav_id, p.start_state, p.target_m), True, p) for p in plans)
    rejected = UavOutcome(UavRequest("9", (0.0, 12.0, 0.0, 0, 0, 0), (5.0, 0.0, 0.0)), False, reason="infeasible",
                          reason_code="target_blocked")
    run = RunResult(params, "distributed", ("1", "2", "3", "9"),
                    outcomes + (rejected,))
    fig = run_figure(run)
    ax3d = fig.axes[0]
    assert "9 rejected (target_blocked)" in [t.get_text() for t in ax3d.get_legend().get_texts()]
    starts = [c for c in ax3d.collections if c.get_label() == "9 rejected (target_blocked)"]
    assert len(starts) == 1
    np.testing.assert_allclose(starts[0]._offsets3d[0], [0.0])  # the rejected start, at x = 0, y = 12
    np.testing.assert_allclose(starts[0]._offsets3d[1], [12.0])
    # its target cube: 12 black dotted edges around (5, 0, 0)
    edges = [line for line in ax3d.get_lines() if line.get_linestyle() == ":" and line.get_color() == REJECTED_COLOR]
    assert len(edges) == 12
    centre = np.mean([np.array(line.get_data_3d()).mean(axis=1) for line in edges], axis=0)
    np.testing.assert_allclose(centre, [5.0, 0.0, 0.0], atol=1e-9)
    marker_labels = [t.get_text() for t in fig.legends[0].get_texts()]
    for label in ("start", "target cube", "rejected UAV: start", "rejected UAV: target cube (dotted)"):
        assert label in marker_labels


def test_pair_colours_are_distinct_from_every_uav_colour():
    from atm4d.common.outputs.plan_plot import MAX_PAIRS, PAIR_COLORS, run_figure
    from atm4d.common.outputs.records import UAV_COLORS

    uav, pair = np.array(UAV_COLORS, dtype=float), np.array(PAIR_COLORS, dtype=float)
    assert np.linalg.norm(pair[:, None] - uav[None], axis=2).min() >= 60  # of 255 per channel
    between = np.linalg.norm(pair[:, None] - pair[None], axis=2) + np.eye(len(pair)) * 1e9
    assert between.min() >= 50
    params = Params().replace(planning={"horizon_steps": T})
    plans = [_uav_plan(k) for k in range(4)]
    run = RunResult(params, "distributed", tuple(p.uav_id for p in plans),
                    tuple(UavOutcome(UavRequest(p.uav_id, p.start_state, p.target_m), True, p) for p in plans))
    drawn = {tuple(np.round(np.array(line.get_color()) * 255).astype(int)) for line in run_figure(run).axes[1].get_lines()}
    assert len(drawn) == 6 <= MAX_PAIRS and drawn <= set(PAIR_COLORS)
