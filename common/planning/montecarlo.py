"""Vectorised Monte Carlo of the noisy UAV dynamics under the policy each plan states.

Every run applies each plan's force to
``x_{t+1} = Phi x_t + Gamma u_t + G alpha_t``: open loop its controls ``u_0..u_{T-1}``, closed
loop (``plan.uncertainty == "closed_loop"``) ``u_bar_t - K (x_t - x_bar_t)`` saturated to u_max
(and to Delta-u per step under ``tracking.rate_limit = "applied"``) by
:func:`atm4d.common.planning.tracking.applied_force`, every saturated UAV-step counted; ``alpha_t ~ N(0, diag(noise_variances_m2_s4))``
(Eq. 1-2, per UAV with its own vehicle), starting from the exactly known start state.

Plans may depart on different steps of the airspace clock (``plan.start_step``): every UAV flies
on one *step line* from the earliest departure to the latest plan's last row, each from its own
start step (where it is at its start state) through its own rows 0..T, read at its own local
step (controls, gain, means, radii, rate limit); before it departs and after its row T it is in
no comparison. Runs are simulated ``chunk`` at a time (working memory ~ ``chunk * (16 n_uav + 2
n_pairs)`` float64, plus the ``runs x n_pairs`` float32 result), with one
``numpy.random.default_rng(seed)`` stream; within a chunk the noise is drawn step by step of the
line as an ``(n_flying, chunk, 3)`` block for the UAVs that fly from that step to the next (all
of them, every step, when the plans start together), so results are reproducible for a given
(seed, chunk, plan order).

Per pair of UAVs and run it records the minimum distance over the steps in scope -- the steps of
the airspace clock both are in the air, as :func:`atm4d.common.validator.check_plans` checks a
pair: from the later departure to the earlier of the two ends of
:func:`atm4d.common.validator.last_in_air_step` (row T, the arrival under ``Safety.scope ==
"until_arrival"`` with the arrival steps of :func:`atm4d.common.validator.scope_arrival_step`,
or ``dwell_steps`` after it) -- counts collisions (distance < d_min), and measures
how often a UAV leaves its 1-eps sphere of radius r_t (Eq. 6, computed by the validator's
independent :func:`atm4d.common.validator.safety_radii_m`, or its closed-loop radii from the
plan's gain) around its noise-free mean -- to compare with eps per UAV, and with the bound
2 eps of Eq. 5 per pair and step. :meth:`MonteCarloResult.summary` states each comparison with
a one-sided 95 % Clopper-Pearson bound and a verdict (:mod:`atm4d.common.planning.binomial`).

Static obstacles (``params.airspace.obstacles``) are counted apart from the pairs: per UAV and
step it is in the air, the runs whose chassis enters an obstacle that binds it and is active
then (the exact distance of :meth:`~atm4d.common.obstacles.Obstacle.signed_distance_m` below
the chassis radius), against eps -- the planner keeps the mean r_t plus the chassis away, so
only a sample outside its 1-eps sphere can enter. A chunk's samples are tested against an
obstacle only where the farthest of them from its mean could reach it (exact: the distance is
1-Lipschitz), so far buildings cost nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from atm4d.common.choices import RATE_LIMITS
from atm4d.common.errors import ConfigError
from atm4d.common.planning import binomial
from atm4d.common.planning.motion import propagate_means, system_matrices
from atm4d.common.planning.tracking import applied_force
from atm4d.common.params import Params
from atm4d.common.types import UavPlan
from atm4d.common.validator import (closed_loop_model, d_min_m, deviation_covariances, last_in_air_step,
                                    safety_radii_m)


@dataclass(frozen=True)
class MonteCarloResult:
    """Outcome of :func:`monte_carlo`.

    Every per-step array is indexed on the *step line*: index ``s`` is the airspace-clock step
    ``origin_step + s``, from the earliest departure (``origin_step``) to the last step of the
    latest plan, ``max(start_steps) - origin_step + T`` (its last index ``line_steps``). When every
    plan starts on the same step, index s is every plan's local step t (rows 0..T), as it was
    before plans could start apart. A UAV's own local step at index s is ``s - (start_steps[k] -
    origin_step)``.

    Attributes
    ----------
    runs, seed, chunk : int
        Number of simulated runs, RNG seed and chunk size (the result depends on all three).
    scope : str
        ``params.safety.scope`` used.
    uav_ids : tuple of str
        The plans' ids, in input order.
    start_steps : tuple of int
        Each plan's ``start_step`` (its row 0 on the airspace clock), in input order.
    horizon_steps : int
        T, the plans' common horizon.
    pair_ids : tuple of (str, str)
        Pairs (i < j in input order), the column order of the per-pair arrays.
    d_min_m : (n_pairs,) ndarray
        d_min = d_i + d_j + s of each pair.
    first_step, last_step : (n_pairs,) ndarray of int
        First and last line index in scope of each pair (indices first_step..last_step are checked):
        the steps both are in the air, as :func:`atm4d.common.validator.check_plans` checks a pair,
        from the later departure to the earlier of the two ends of
        :func:`atm4d.common.validator.last_in_air_step`; ``first_step > last_step`` for a pair that
        is never in the air together (then never compared: its distances are inf).
    mean_min_distance_m : (n_pairs,) ndarray
        Minimum over the steps in scope of the distance between the noise-free means.
    min_distance_m : (runs, n_pairs) float32 ndarray
        Per run, the minimum over the steps in scope of the distance between the pair.
    collisions : (n_pairs,) ndarray of int
        Runs whose minimum distance is below the pair's d_min.
    collisions_per_step : (n_pairs, line_steps+1) ndarray of int
        Runs whose distance at that line index is below d_min (0 outside the scope).
    outside_fraction_uav : float
        Fraction of (run, UAV, local step t=1..T) samples with the position outside the 1-eps sphere
        ``||x_t - mu_t|| > r_t``; at most eps in theory (= eps when Sigma_alpha is isotropic).
    outside_fraction_pair : float
        Fraction of (run, pair, step in scope but the one both depart on) samples where at least
        one of the two UAVs is outside its sphere; at most 2 eps (Eq. 5).
    epsilon : float
        1 - confidence.
    bound_per_pair_step : float
        2 eps, the bound of Eq. 5 on the collision probability of a pair at one step.
    overall_min_distance_m : float
        Minimum distance between any pair in any run and step in scope (inf without pairs).
    uncertainty : tuple of str
        Each UAV's policy (``"open_loop"`` / ``"closed_loop"``), in input order.
    rate_limit : str
        ``params.tracking.rate_limit`` the closed-loop UAVs were flown with.
    outside_per_step : (n_uav, line_steps+1) ndarray of int
        Runs in which the UAV is outside its 1-eps sphere at that line index (0 at its local
        step 0 and outside its rows).
    saturated_per_step : (n_uav, line_steps) ndarray of int
        Runs in which the UAV's feedback was cut by the limits in the force applied from that
        line index to the next (0 for open loop and outside its rows).
    obstacle_collisions_per_step : (n_uav, line_steps+1) ndarray of int, or None
        Runs in which the UAV's chassis enters an obstacle that binds it and is active at that
        step (its barycentre closer to the solid than ``chassis_radius_m``), at the local steps
        t >= 1 it is in the air (:func:`atm4d.common.validator.last_in_air_step`); None without
        obstacles.
    obstacle_collision_runs : (n_uav,) ndarray of int, or None
        Runs in which that happens to the UAV at some step.
    obstacles_hit : tuple of str
        The ids of the obstacles entered in some run, sorted.
    overall_min_obstacle_clearance_m : float
        Smallest gap between a chassis and an obstacle among the samples tested (those that came
        within their chunk's spread of one; negative: it entered one; inf if none was tested).
    obstacle_steps_tested : int
        The (UAV, step) cells at which some sample came near enough to an obstacle to be tested
        (the family of the Bonferroni verdict; the others cannot collide).
    """

    runs: int
    seed: int
    chunk: int
    scope: str
    uav_ids: tuple[str, ...]
    start_steps: tuple[int, ...]
    horizon_steps: int
    pair_ids: tuple[tuple[str, str], ...]
    d_min_m: np.ndarray
    first_step: np.ndarray
    last_step: np.ndarray
    mean_min_distance_m: np.ndarray
    min_distance_m: np.ndarray
    collisions: np.ndarray
    collisions_per_step: np.ndarray
    outside_fraction_uav: float
    outside_fraction_pair: float
    epsilon: float
    bound_per_pair_step: float
    overall_min_distance_m: float
    uncertainty: tuple[str, ...] = ()
    rate_limit: str = RATE_LIMITS[0]
    outside_per_step: np.ndarray | None = None
    saturated_per_step: np.ndarray | None = None
    obstacle_collisions_per_step: np.ndarray | None = None
    obstacle_collision_runs: np.ndarray | None = None
    obstacles_hit: tuple[str, ...] = ()
    overall_min_obstacle_clearance_m: float = math.inf
    obstacle_steps_tested: int = 0

    @property
    def origin_step(self) -> int:
        """The airspace-clock step of line index 0: the earliest departure."""
        return min(self.start_steps)

    @property
    def line_steps(self) -> int:
        """The last line index: the latest plan's row T."""
        return max(self.start_steps) - self.origin_step + self.horizon_steps

    def step_name(self, s: int) -> str:
        """Line index ``s`` as the summary names it: the plans' common local step when they all
        start together, else the absolute step of the airspace clock (as the validator does)."""
        if len(set(self.start_steps)) <= 1:
            return f"step {s}"
        return f"absolute step {self.origin_step + s}"

    @property
    def pairs_never_together(self) -> tuple[tuple[str, str], ...]:
        """The pairs that are never in the air on the same step (never compared)."""
        return tuple(pair for pair, a, b in zip(self.pair_ids, self.first_step, self.last_step) if a > b)

    @property
    def obstacle_collisions(self) -> int:
        """Runs in which a UAV entered an obstacle, summed over the UAVs (0 without obstacles)."""
        return 0 if self.obstacle_collision_runs is None else int(self.obstacle_collision_runs.sum())

    @property
    def obstacle_rate_upper_95(self) -> float:
        """The one-sided 95 % upper bound on the obstacle-collision rate of the worst UAV and step,
        to compare with eps (a UAV outside its 1-eps sphere is the only way in); 0 without obstacles."""
        if self.obstacle_collisions_per_step is None:
            return 0.0
        return binomial.upper_bound(int(self.obstacle_collisions_per_step.max()), self.runs)

    @property
    def total_collisions(self) -> int:
        return int(self.collisions.sum())

    @property
    def max_step_collision_rate(self) -> float:
        """Largest empirical collision frequency of one pair at one step (compare with 2 eps)."""
        if self.collisions_per_step.size == 0:
            return 0.0
        return float(self.collisions_per_step.max()) / self.runs

    @property
    def saturated_fraction(self) -> float:
        """Fraction of closed-loop (run, UAV, step) samples whose feedback was cut (0 without any)."""
        if self.saturated_per_step is None:
            return 0.0
        closed = np.array([u == "closed_loop" for u in self.uncertainty], dtype=bool)
        n = int(closed.sum()) * self.runs * self.horizon_steps
        return float(self.saturated_per_step[closed].sum()) / n if n else 0.0

    def pair_step_verdicts(self) -> np.ndarray:
        """Verdict (:data:`binomial.VERDICTS`) of each pair and step in scope against 2 eps; '' outside it."""
        out = np.full(self.collisions_per_step.shape, "", dtype=object)
        for k in range(self.collisions_per_step.shape[0]):
            for t in range(int(self.first_step[k]), int(self.last_step[k]) + 1):
                out[k, t] = binomial.verdict(int(self.collisions_per_step[k, t]), self.runs, self.bound_per_pair_step)
        return out

    def pair_family_verdict(self) -> str:
        """Every pair and step in scope against 2 eps together, at 95 % family-wise (Bonferroni over
        the pair steps): ``binomial.VERDICTS``, or '' when no pair shares a step."""
        cells = [(k, t) for k in range(len(self.pair_ids)) for t in range(int(self.first_step[k]), int(self.last_step[k]) + 1)]
        if not cells:
            return ""
        conf = 1.0 - 0.05 / len(cells)
        return _worst([binomial.verdict(int(self.collisions_per_step[k, t]), self.runs, self.bound_per_pair_step, conf)
                       for k, t in cells])

    def obstacle_family_verdict(self) -> str:
        """The worst UAV step's obstacle collisions against eps, at 95 % family-wise over the UAV
        steps with samples near an obstacle; '' without obstacles or without such steps."""
        counts, m = self.obstacle_collisions_per_step, self.obstacle_steps_tested
        if counts is None or m == 0:
            return ""
        return binomial.verdict(int(counts.max()), self.runs, self.epsilon, 1.0 - 0.05 / m)

    @property
    def bound_exceeded(self) -> bool:
        """Whether the runs show a collision rate above its bound: a pair's above 2 eps at a step,
        or a UAV's obstacle collisions above eps at a step, each family at 95 %. A collision now
        and then is what the chance constraint allows; this is the evidence that it does not hold."""
        return "above" in (self.pair_family_verdict(), self.obstacle_family_verdict())

    def summary(self, per_step: bool = False) -> str:
        """A human-readable report; ``per_step`` adds one line per pair and step."""
        eps, bound, n = self.epsilon, self.bound_per_pair_step, self.runs
        closed = sum(u == "closed_loop" for u in self.uncertainty)
        policy = "open loop (planned forces)" if not closed else (
            f"closed loop (u_bar - K e, saturated; Delta-u binds the {self.rate_limit} force) for {closed} of "
            f"{len(self.uav_ids)} UAVs")
        lines = [
            f"Monte Carlo: {n} runs, seed {self.seed}, chunk {self.chunk}, scope {self.scope}, "
            f"{len(self.uav_ids)} UAVs, {len(self.pair_ids)} pairs; policy: {policy}",
            f"bounds: one-sided 95 % Clopper-Pearson; a verdict is 'consistent with the bound' when the upper "
            f"bound is <= the bound, 'ABOVE the bound' when the lower bound is > it, else 'too few runs to tell' "
            f"(zero events need >= {binomial.runs_needed(bound)} runs against 2 eps = {bound:.3g})",
            f"collisions (distance < d_min): {self.total_collisions} in {n} runs; overall min distance "
            f"{self.overall_min_distance_m:.4g} m",
        ]
        verdicts = self.pair_step_verdicts()
        for k, (a, b) in enumerate(self.pair_ids):
            lo, hi = int(self.first_step[k]), int(self.last_step[k]) + 1
            if lo >= hi:
                continue
            col = self.min_distance_m[:, k]
            counts = self.collisions_per_step[k, lo:hi]
            t = int(np.argmax(counts))  # the first step in scope when no step has a collision
            c = int(counts[t])
            v = list(verdicts[k, lo:hi])
            lines.append(
                f"  {a} - {b}: d_min {self.d_min_m[k]:.4g} m, mean-path min {self.mean_min_distance_m[k]:.4g} m, "
                f"simulated min {float(col.min()):.4g} m (p1 {float(np.percentile(col, 1)):.4g} m), "
                f"collisions {int(self.collisions[k])}; worst {self.step_name(lo + t)}: rate {c / n:.3g}, 95 % upper bound "
                f"{binomial.upper_bound(c, n):.4g} vs 2 eps = {bound:.3g}: {binomial.VERDICT_TEXT[_worst(v)]} "
                f"(steps: {v.count('consistent')} consistent, {v.count('above')} above, "
                f"{v.count('undecided')} too few runs)")
            if per_step:
                for s_, cs in enumerate(counts.tolist(), start=lo):
                    lines.append(f"    {self.step_name(s_)}: {cs}/{n} = {cs / n:.3g}, 95 % upper bound "
                                 f"{binomial.upper_bound(cs, n):.4g}: {binomial.VERDICT_TEXT[verdicts[k, s_]]}")
        apart = self.pairs_never_together
        if apart:
            lines.append(f"  {len(apart)} pair(s) never in the air on the same step, not compared: "
                         + ", ".join(f"{a} - {b}" for a, b in apart))
        flat = [x for row in verdicts for x in row if x]
        if flat:
            m = len(flat)
            fw = self.pair_family_verdict()
            fw_need = binomial.runs_needed(bound, 1.0 - 0.05 / m)
            lines.append(f"every pair and step against 2 eps: each at 95 %: {flat.count('consistent')} consistent, "
                         f"{flat.count('above')} above, {flat.count('undecided')} too few runs, of {m}; all {m} "
                         f"together (Bonferroni, 95 % family-wise): {binomial.VERDICT_TEXT[fw]}"
                         + (f" (without a collision that needs >= {fw_need} runs)"
                            if fw == "undecided" and n < fw_need else ""))
            need = binomial.runs_needed(bound)
            if n < need:
                lines.append(f"too few runs for any verdict: {n} runs cannot show a pair and step within 2 eps = "
                             f"{bound:.3g}, that needs >= {need} runs without a collision (rerun with "
                             f"{runs_for_verdict(eps)} runs)")
        lines += self._sphere_lines(eps)
        lines += self._obstacle_lines(eps)
        if closed:
            sat = int(self.saturated_per_step.sum()) if self.saturated_per_step is not None else 0
            lines.append(f"saturated feedback: {sat} of {closed * n * self.horizon_steps} closed-loop "
                         f"UAV steps = {self.saturated_fraction:.3g}")
        return "\n".join(lines)

    def _obstacle_lines(self, eps: float) -> list[str]:
        counts = self.obstacle_collisions_per_step
        if counts is None:
            return []
        n = self.runs
        hit = f" (entered: {', '.join(self.obstacles_hit)})" if self.obstacles_hit else ""
        lines = [f"collisions with obstacles (a chassis inside one): {self.obstacle_collisions} UAV runs in {n} runs"
                 f"{hit}; smallest chassis clearance among the samples near one "
                 f"{self.overall_min_obstacle_clearance_m:.4g} m"]
        m = self.obstacle_steps_tested
        if m == 0:
            return lines + ["  no sample came within reach of an obstacle at a step it binds"]
        worst = np.unravel_index(int(np.argmax(counts)), counts.shape)
        c = int(counts[worst])
        where = f"worst UAV step: {self.uav_ids[worst[0]]} at {self.step_name(int(worst[1]))}" if c else "every UAV step"
        return lines + [
            f"  {where}: {c}/{n} = {c / n:.3g}, 95 % upper "
            f"bound {binomial.upper_bound(c, n):.4g} vs eps = {eps:.3g}: {binomial.VERDICT_TEXT[binomial.verdict(c, n, eps)]}"
            f"; the {m} UAV steps with samples near an obstacle together (Bonferroni, 95 % family-wise): "
            f"{binomial.VERDICT_TEXT[self.obstacle_family_verdict()]}"]

    def _sphere_lines(self, eps: float) -> list[str]:
        if self.outside_per_step is None:
            return [f"outside the 1-eps sphere: {self.outside_fraction_uav:.3g} of UAV samples (eps = {eps:.3g})"]
        steps = self.horizon_steps  # each UAV's samples at its local steps 1..T
        total, samples = int(self.outside_per_step.sum()), len(self.uav_ids) * self.runs * steps
        if samples == 0:
            return []
        up = binomial.upper_bound(total, samples)
        out = [f"outside the 1-eps sphere: {total} of {samples} UAV samples = {total / samples:.3g}, 95 % upper bound "
               f"{up:.4g} vs eps = {eps:.3g}: {binomial.VERDICT_TEXT[binomial.verdict(total, samples, eps)]} "
               f"(a UAV's steps in one run are correlated: the pooled bound is approximate); "
               f"{self.outside_fraction_pair:.3g} of pair samples (2 eps = {self.bound_per_pair_step:.3g})"]
        worst = np.unravel_index(int(np.argmax(self.outside_per_step)), self.outside_per_step.shape)
        c = int(self.outside_per_step[worst])
        m = len(self.uav_ids) * steps  # the worst of m cells: judged at 95 % family-wise (Bonferroni)
        conf = 1.0 - 0.05 / m
        out.append(f"  worst of the {m} UAV steps: {self.uav_ids[worst[0]]} at {self.step_name(int(worst[1]))}: {c}/{self.runs} = "
                   f"{c / self.runs:.3g}; Bonferroni 95 % family-wise upper bound "
                   f"{binomial.upper_bound(c, self.runs, conf):.4g} vs eps: "
                   f"{binomial.VERDICT_TEXT[binomial.verdict(c, self.runs, eps, conf)]}")
        return out


def _worst(verdicts: Sequence[str]) -> str:
    """'above' if any is above, else 'undecided' if any is undecided, else 'consistent'."""
    for v in ("above", "undecided"):
        if v in verdicts:
            return v
    return "consistent"


#: runs simulated at once by default
CHUNK = 10_000


def runs_for_verdict(epsilon: float) -> int:
    """The fewest runs, in whole chunks of :data:`CHUNK`, with which a pair and step without a
    collision is shown within the bound 2 eps (one-sided 95 %): ``atm4d montecarlo``'s default."""
    return -(-binomial.runs_needed(2.0 * epsilon) // CHUNK) * CHUNK


def monte_carlo(
    plans: Sequence[UavPlan],
    params: Params,
    runs: int = 100_000,
    seed: int = 0,
    chunk: int = CHUNK,
    progress: Callable[[int, int], None] | None = None,
) -> MonteCarloResult:
    """Simulate the plans' policies (open or closed loop, with saturation) under the acceleration noise.

    Parameters
    ----------
    plans : sequence of UavPlan
        All with the same horizon, departing on any steps; each uses its own ``plan.vehicle``.
    params : Params
        dt, confidence, separation and scope.
    runs : int
        Number of simulated runs (>= 1).
    seed : int
        Seed of ``numpy.random.default_rng``.
    chunk : int
        Runs simulated at once (bounds memory).
    progress : callable(done_runs, total_runs), optional
        Called after every chunk.

    Returns
    -------
    MonteCarloResult
    """
    for name, value in (("runs", runs), ("chunk", chunk)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ConfigError(f"monte_carlo: {name} must be a positive int, got {value!r}")
    plans = list(plans)
    if not plans:
        raise ConfigError("monte_carlo: needs at least one plan")
    n_steps = plans[0].horizon_steps
    if any(p.horizon_steps != n_steps for p in plans):
        raise ConfigError("monte_carlo: all plans must have the same horizon")
    runs, chunk = int(runs), int(chunk)
    dt = params.planning.dt_s
    n_uav = len(plans)
    # the step line: index s is the airspace-clock step origin + s; UAV k flies its rows
    # 0..T at s = off[k]..off[k] + T (local step s - off[k])
    origin = min(p.start_step for p in plans)
    off = np.array([p.start_step - origin for p in plans], dtype=int)
    n_line = int(off.max()) + n_steps
    local = np.arange(n_line + 1)[:, None] - off[None, :]  # (n_line+1, n_uav)
    row = np.clip(local, 0, n_steps)  # the row each UAV's per-step arrays are read at
    live = (local >= 1) & (local <= n_steps)  # in the air and past its exactly known start
    moving = (local >= 0) & (local < n_steps)  # a force is applied from s to s + 1
    uav = np.arange(n_uav)[None, :]

    phi = np.empty((n_uav, 6, 6))
    ctrl = np.empty((n_steps, n_uav, 6))  # Gamma u_t per UAV
    g_mat = np.empty((n_uav, 6, 3))
    std = np.empty((n_uav, 3))
    means = np.empty((n_steps + 1, n_uav, 6))
    radii = np.empty((n_steps + 1, n_uav))
    gammas = np.empty((n_uav, 6, 3))
    closed = [p.uncertainty == "closed_loop" for p in plans]
    for k, p in enumerate(plans):
        phi[k], gammas[k], g_mat[k] = system_matrices(p.vehicle, dt)
        ctrl[:, k, :] = p.controls_n @ gammas[k].T
        std[k] = np.sqrt(np.asarray(p.vehicle.noise_variances_m2_s4, dtype=float))
        means[:, k, :] = propagate_means(np.asarray(p.start_state), p.controls_n, p.vehicle, dt)
        if closed[k]:  # the radii of the plan's own gain, by the validator's independent code
            radii[:, k] = closed_loop_model(p.vehicle, params, n_steps, gain=p.feedback_gain,
                                            age_steps=p.start_age_steps).radii_m
        else:
            radii[:, k] = safety_radii_m(p.vehicle, params, n_steps, p.start_age_steps)
    # a start predicted with the error of `start_age_steps` of flight (a re-plan in flight) is
    # drawn about the plan's start with that error's covariance; an exact start is not drawn
    aged = [(k, _square_root(_start_covariance(p, params))) for k, p in enumerate(plans) if p.start_age_steps > 0]
    # the per-UAV arrays on the step line (copies of the rows, so a common start reads the same numbers)
    at_s, at_k = np.nonzero(moving[:n_line])
    ctrl_line = np.zeros((n_line, n_uav, 6))  # Gamma u of the force applied from s to s + 1
    ctrl_line[at_s, at_k] = ctrl[local[at_s, at_k], at_k]
    mean_pos = means[row, uav, :3]  # (n_line+1, n_uav, 3)
    rate_bound = params.tracking.rate_limit == "applied"
    outside_step = np.zeros((n_uav, n_line + 1), dtype=np.int64)
    sat_step = np.zeros((n_uav, n_line), dtype=np.int64)
    x0 = np.array([p.start_state for p in plans], dtype=float)  # (n_uav, 6)

    pairs = [(i, j) for i in range(n_uav) for j in range(i + 1, n_uav)]
    n_pairs = len(pairs)
    pi = np.array([a for a, _ in pairs], dtype=int)
    pj = np.array([b for _, b in pairs], dtype=int)
    # (pairs are ordered i-major: (0, 1), (0, 2), ..., (1, 2), ...; the inner loop relies on it)
    dmin = np.array([d_min_m(plans[a].vehicle, plans[b].vehicle, params) for a, b in pairs], dtype=float)
    # as the validator's pair check: the steps both are in the air, each to its own last_in_air_step
    in_air = off + np.array([last_in_air_step(p, params) for p in plans], dtype=int)
    first = np.maximum(off[pi], off[pj])
    last = np.minimum(in_air[pi], in_air[pj])
    mean_min = np.full(n_pairs, np.inf)
    for s in range(n_line + 1):
        act = (first <= s) & (last >= s)
        if act.any():
            d = np.linalg.norm(mean_pos[s, pi[act]] - mean_pos[s, pj[act]], axis=1)
            mean_min[act] = np.minimum(mean_min[act], d)

    # per UAV: the obstacles that bind it, each with the local steps in scope at which it is active
    walls = _obstacle_steps(plans, params, n_steps)
    obs_step = np.zeros((n_uav, n_line + 1), dtype=np.int64) if walls is not None else None
    obs_runs = np.zeros(n_uav, dtype=np.int64)
    obs_tested = np.zeros((n_uav, n_line + 1), dtype=bool)
    hit: set[str] = set()
    clearance = math.inf

    rng = np.random.default_rng(seed)
    # layout (UAV, run, state) so that per-UAV slices are contiguous and the dynamics are one
    # batched matmul; pairs (i, j > i) of UAV i are the contiguous columns head[i]:head[i+1]
    phi_t = np.ascontiguousarray(phi.transpose(0, 2, 1))
    g_t = np.ascontiguousarray(g_mat.transpose(0, 2, 1))
    head = np.concatenate([[0], np.cumsum([n_uav - 1 - i for i in range(n_uav)])]).astype(int)
    dmin2 = dmin**2
    radii2 = radii[row, uav] ** 2  # (n_line+1, n_uav)
    min_dist = np.empty((runs, n_pairs), dtype=np.float32)
    coll_step = np.zeros((n_pairs, n_line + 1), dtype=np.int64)
    collisions = np.zeros(n_pairs, dtype=np.int64)
    out_uav = 0
    out_pair = 0
    pair_samples = 0
    done = 0
    while done < runs:
        c = min(chunk, runs - done)
        # a UAV waits at its start state until it departs, and keeps its last one after its row T
        x = np.broadcast_to(x0[:, None, :], (n_uav, c, 6)).copy()
        for k, root in aged:
            x[k] += rng.standard_normal((c, 6)) @ root.T
        prev: list = [None] * n_uav  # applied force of the previous step, closed-loop UAVs
        run_min2 = np.full((n_pairs, c), np.inf)
        entered = np.zeros((n_uav, c), dtype=bool)
        for s in range(n_line + 1):
            pos = np.ascontiguousarray(x[:, :, :3].transpose(2, 0, 1))  # (3, n_uav, c): long rows
            outside = None
            if live[s].any():
                dev = pos - mean_pos[s].T[:, :, None]
                dev2 = dev[0] ** 2 + dev[1] ** 2 + dev[2] ** 2
                outside = (dev2 > radii2[s][:, None]) & live[s][:, None]  # (n_uav, c)
                per_uav = np.count_nonzero(outside, axis=1)
                outside_step[:, s] += per_uav
                out_uav += int(per_uav.sum())
                if walls is not None:
                    spread = np.sqrt(dev2.max(axis=1))  # no sample of the UAV is farther from its mean
                    for k in np.flatnonzero(live[s]).tolist():
                        t = int(local[s, k])
                        for ob, steps, mean_gap in walls[k]:
                            # (a sample within the spread of the mean, the mean farther than that
                            # from the obstacle: none of this chunk can be near it)
                            if not steps[t] or mean_gap[t] - spread[k] > 0.0:
                                continue
                            obs_tested[k, s] = True
                            gap = ob.signed_distance_m(pos[:, k, :].T) - plans[k].vehicle.chassis_radius_m
                            inside = gap < 0.0
                            clearance = min(clearance, float(gap.min()))
                            if inside.any():
                                hit.add(ob.id)
                                obs_step[k, s] += int(np.count_nonzero(inside))
                                entered[k] |= inside
            for i in range(n_uav - 1):
                cols = np.arange(head[i], head[i + 1])
                js = np.arange(i + 1, n_uav)
                act = (first[cols] <= s) & (last[cols] >= s)
                if not act.any():
                    continue
                if act.all():
                    sel = slice(i + 1, n_uav)
                    sl = slice(head[i], head[i + 1])
                else:
                    cols, js = cols[act], js[act]
                    sel = sl = None
                if sel is not None:
                    d2 = (pos[0, sel] - pos[0, i]) ** 2
                    d2 += (pos[1, sel] - pos[1, i]) ** 2
                    d2 += (pos[2, sel] - pos[2, i]) ** 2  # (n_act, c) squared distances
                    run_min2[sl] = np.minimum(run_min2[sl], d2)
                else:
                    d2 = (pos[0, js] - pos[0, i]) ** 2
                    d2 += (pos[1, js] - pos[1, i]) ** 2
                    d2 += (pos[2, js] - pos[2, i]) ** 2
                    run_min2[cols] = np.minimum(run_min2[cols], d2)
                coll_step[cols, s] += np.count_nonzero(d2 < dmin2[cols][:, None], axis=1)
                # a pair sample has a noisy UAV in it: not the step both depart on
                noisy = js[live[s, i] | live[s, js]]
                if noisy.size:
                    out_pair += int(np.count_nonzero(outside[noisy] | outside[i][None]))
                    pair_samples += c * noisy.size
            if s == n_line or not moving[s].any():
                continue
            # every UAV that flies from s to s + 1, all of them as one batch when all do
            ks = np.flatnonzero(moving[s]).tolist()
            fly = slice(None) if len(ks) == n_uav else ks
            alpha = rng.standard_normal((len(ks), c, 3)) * std[fly, None, :]
            if any(closed[k] for k in ks):
                push = np.broadcast_to(ctrl_line[s][fly][:, None, :], (len(ks), c, 6)).copy()
                for b, k in enumerate(ks):
                    if not closed[k]:
                        continue
                    t = int(local[s, k])
                    feedback = -(x[k] - means[t, k]) @ plans[k].feedback_gain.T  # (c, 3)
                    u, cut = applied_force(plans[k].controls_n[t], feedback, prev[k], plans[k].vehicle, rate_bound)
                    prev[k] = u
                    sat_step[k, s] += int(np.count_nonzero(cut))
                    push[b] = u @ gammas[k].T
                x[fly] = np.matmul(x[fly], phi_t[fly]) + push + np.matmul(alpha, g_t[fly])
            else:  # the open-loop arithmetic exactly as before closed loop existed
                x[fly] = np.matmul(x[fly], phi_t[fly]) + ctrl_line[s][fly][:, None, :] + np.matmul(alpha, g_t[fly])
        run_min = np.sqrt(run_min2)
        min_dist[done:done + c] = run_min.T
        collisions += np.count_nonzero(run_min2 < dmin2[:, None], axis=1)  # float64, before rounding
        obs_runs += np.count_nonzero(entered, axis=1)
        done += c
        if progress is not None:
            progress(done, runs)

    eps = params.safety.epsilon
    uav_samples = runs * n_uav * n_steps
    return MonteCarloResult(
        runs=runs,
        seed=int(seed),
        chunk=chunk,
        scope=params.safety.scope,
        uav_ids=tuple(p.uav_id for p in plans),
        start_steps=tuple(int(p.start_step) for p in plans),
        horizon_steps=n_steps,
        pair_ids=tuple((plans[a].uav_id, plans[b].uav_id) for a, b in pairs),
        d_min_m=dmin,
        first_step=first,
        last_step=last,
        mean_min_distance_m=mean_min,
        min_distance_m=min_dist,
        collisions=collisions,
        collisions_per_step=coll_step,
        outside_fraction_uav=out_uav / uav_samples if uav_samples else 0.0,
        outside_fraction_pair=out_pair / pair_samples if pair_samples else 0.0,
        epsilon=eps,
        bound_per_pair_step=2.0 * eps,
        overall_min_distance_m=float(min_dist.min()) if n_pairs else math.inf,
        uncertainty=tuple(p.uncertainty for p in plans),
        rate_limit=params.tracking.rate_limit,
        outside_per_step=outside_step,
        saturated_per_step=sat_step,
        obstacle_collisions_per_step=obs_step,
        obstacle_collision_runs=obs_runs if walls is not None else None,
        obstacles_hit=tuple(sorted(hit)),
        overall_min_obstacle_clearance_m=clearance,
        obstacle_steps_tested=int(np.count_nonzero(obs_tested)),
    )


def _start_covariance(plan: UavPlan, params: Params) -> np.ndarray:
    """The covariance (6 x 6) of a start predicted ``plan.start_age_steps`` steps ahead under the plan's policy."""
    age = plan.start_age_steps
    gain = plan.feedback_gain if plan.uncertainty == "closed_loop" else np.zeros((3, 6))  # open loop: K = 0
    return deviation_covariances(plan.vehicle, params, age, gain=gain)[0][age]


def _square_root(cov: np.ndarray) -> np.ndarray:
    """L with L L^T = ``cov`` for a covariance that may be singular (one step's noise has rank 3)."""
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    return v * np.sqrt(np.clip(w, 0.0, None))[None, :]


def _obstacle_steps(plans: Sequence[UavPlan], params: Params, n_steps: int) -> list | None:
    """Per UAV, ``(obstacle, in_scope (T+1,) bool, mean gap (T+1,))`` for each obstacle that binds
    it: the steps t >= 1 it is in the air and the obstacle is active, and the mean's distance to
    the obstacle less the chassis (a sample nearer its mean than that is clear). None without
    obstacles."""
    if not params.airspace.obstacles:
        return None
    dt = params.planning.dt_s
    out = []
    for p in plans:
        steps = np.arange(n_steps + 1)
        airborne = (steps >= 1) & (steps <= last_in_air_step(p, params))
        means = propagate_means(np.asarray(p.start_state), p.controls_n, p.vehicle, dt)[:, :3]
        mine = []
        for ob in params.airspace.binding(p.uav_id):
            scope = airborne & ob.active_mask(steps + p.start_step)
            if scope.any():
                mine.append((ob, scope, ob.signed_distance_m(means) - p.vehicle.chassis_radius_m))
        out.append(mine)
    return out
