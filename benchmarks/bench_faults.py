"""Fault benchmark: the greedy and heuristic policies on EurobotMission-v0 under each injected fault, on both LiDARs.

Run: ``python -m benchmarks.bench_faults [--quick] [--episodes 20] [--workers 2]
[--policies greedy heuristic] [--sensors default realistic] [--only WORD ...] [--seed 2000]
[--verbose] [--json PATH]``
(``--quick``: 5 seeds instead of 20, for development; ``--only``: just the
conditions whose name contains one of the words, plus the fault-free runs
they are compared with; ``--verbose``: one line per episode; ``--json``: the figures as evaluate.benchmark
reads them, for its README table).

Every condition plays the same seeds (2000, 2001, ..., or from ``--seed``) with each policy, on
the default LiDAR (``sensors.lidar: default``) and, for the LiDAR faults, on
the RPLIDAR A2-class one (``sensors.lidar: realistic``), each sensor with its
own fault-free reference. Per condition and policy: mean score, the worst
seed, the ratio to the fault-free mean of the same sensor and policy,
contacts with the opponent robot per match against fault-free (contact
starts; for the faulty opponents also the share of the match the two
footprints are in contact, and how much of that our robot spends by a wall and in a nest),
localization error, options failed, crashes and NaN. Targets: each LiDAR fault alone and
all four together keep at least 90 % of the fault-free mean score, a ramming
opponent at least 50 %; under LiDAR faults and faulty opponents the robot
touches the opponent no more often than fault-free; a kidnapped localizer
recovers within 5 s in at least 9 of 10 episodes; no crash and no NaN anywhere.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.support.report import Figure, format_table
from benchmarks.support.run_figures import figures_to_json

CONTROL_DT = 0.05
FIRST_SEED = 2000
QUICK_EPISODES = 5
POLICIES = ("greedy", "heuristic")
SENSORS = ("default", "realistic")
REFERENCE = "none"


@dataclass(frozen=True)
class Condition:
    """One row of the benchmark: the injected faults (a FaultsConfig mapping) and the targets that apply.

    score_target: least share of the fault-free mean score (same sensor and policy) [-];
    contact_target: contacts with the opponent per match must not exceed fault-free;
    lidar: a LiDAR fault, also run on the realistic sensor.
    """

    name: str
    faults: dict[str, Any] = field(default_factory=dict)
    score_target: float | None = None
    contact_target: bool = False
    lidar: bool = False


LIDAR_ALL = {"extra_noise_sigma": 0.02, "beam_dropout": 0.3, "scan_loss": 0.2, "spurious": 0.03}
CONDITIONS: tuple[Condition, ...] = (
    Condition(REFERENCE),
    Condition("lidar range noise +2 cm", {"lidar": {"extra_noise_sigma": 0.02}}, 0.9, True, True),
    Condition("lidar 30% beam dropout", {"lidar": {"beam_dropout": 0.3}}, 0.9, True, True),
    Condition("lidar 20% lost scans", {"lidar": {"scan_loss": 0.2}}, 0.9, True, True),
    Condition("lidar 3% spurious returns", {"lidar": {"spurious": 0.03}}, 0.9, True, True),
    Condition("lidar all four together", {"lidar": LIDAR_ALL}, 0.9, True, True),
    Condition("odometry slip bursts + 5% scale error", {"odometry": {"slip_burst_rate": 0.3, "scale_error": 0.05}}),
    Condition("kidnap at 30 s (0.5-1.0 m)", {"kidnap": {"times": [30.0]}}),
    Condition("camera false positives + misses + wrong colour",
              {"camera": {"false_positive_rate": 0.5, "extra_miss": 0.2, "wrong_colour": 0.1}}),
    Condition("blocking opponent", {"opponent": {"behaviour": "block"}}, None, True),
    Condition("ramming opponent", {"opponent": {"behaviour": "ram"}}, 0.5, True),
)
_BY_NAME = {c.name: c for c in CONDITIONS}


def conditions_for(sensor: str) -> list[Condition]:
    """The conditions run on ``sensor``: all on the default LiDAR, the reference and the LiDAR faults on others."""
    return [c for c in CONDITIONS if sensor == "default" or c.name == REFERENCE or c.lidar]


def env_config(sensor: str, condition: Condition) -> dict[str, Any]:
    """The env config of one condition on one LiDAR preset."""
    return {"sensors": {"lidar": sensor}, "faults": condition.faults}


def episode(job: tuple[str, str, str, int]) -> dict:
    """One match of ``policy`` under the condition on the sensor; a crash is a result, not an exception."""
    sensor, name, policy, seed = job
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies
    from eurobot_gym.world import ContactKind

    out = {"sensor": sensor, "condition": name, "policy": policy, "seed": seed, "crashed": False, "nan": 0}
    t0 = time.perf_counter()
    try:
        env = gym.make("EurobotMission-v0", config=env_config(sensor, _BY_NAME[name]))
        pol = policies.make(policy, env)
        obs, info = env.reset(seed=seed)
        touching = _watch_contact(env.unwrapped.sim) if "opponent" in _BY_NAME[name].faults else None
        failed = 0
        done = False
        while not done:
            a, _ = pol.predict(obs, action_masks=env.unwrapped.action_masks())
            obs, r, term, trunc, info = env.step(a)
            out["nan"] += int(not np.all(np.isfinite(obs))) + int(not math.isfinite(r))
            failed += int(info["option_outcome"] in ("failed", "timeout"))
            done = term or trunc
        sim = env.unwrapped.sim
        out.update(score=float(info["score"]), failed=failed, contacts=int(sim.world.contacts[ContactKind.ROBOT_ROBOT]),
                   errors=np.asarray(sim.stats.localization_errors), kidnaps=list(sim.faults.kidnapped_at))
        if touching is not None:
            out["touching"] = touching  # control periods: all, in contact, ... by a wall, ... in a nest
    except Exception:  # a crash is a result here
        out.update(crashed=True, error=traceback.format_exc(), score=math.nan, failed=0, contacts=0,
                   errors=np.zeros(0), kidnaps=[])
    out["wall"] = time.perf_counter() - t0
    return out


CONTACT_GAP = 0.005
"""Footprints this close [m] count as in contact, for the share of the match in contact."""
WALL_NEAR = 0.25
"""Our robot's centre this close [m] to the static map's walls counts as by a wall."""


def robots_touch(world, team) -> bool:
    """Whether the two robots' true footprints are within :data:`CONTACT_GAP` of each other."""
    from nav_core.geometry import convex_polygons_overlap, pad_convex_polygon

    return convex_polygons_overlap(pad_convex_polygon(world.robot_footprint(team), CONTACT_GAP),
                                   world.robot_footprint(team.opponent))


def _watch_contact(sim) -> list[int]:
    """Count, every control period from now on (a tick observer, which reads only), whether the two
    robots touch (:func:`robots_touch`) and, if so, whether our robot's centre is within
    :data:`WALL_NEAR` of a wall and whether it lies in a nest (either team's: the pockets between a
    side border and the granary): [periods, in contact, in contact by a wall, in contact in a nest]."""
    from eurobot_gym import rules

    counts = [0, 0, 0, 0]
    world, team, costmap = sim.world, sim.team, sim.navigator.costmap
    nests = tuple(rules.NESTS.values())

    def observe(_messages) -> None:
        counts[0] += 1
        if robots_touch(world, team):
            counts[1] += 1
            p = world.robot_pose(team)
            counts[2] += int(costmap.static_clearance_at(p.x, p.y) < WALL_NEAR)
            counts[3] += int(any(n.contains(p.x, p.y) for n in nests))

    sim.tick_observers.append(observe)
    return counts


def diverged_and_recovered(err: np.ndarray, since: float = 0.0) -> tuple[bool, bool, float]:
    """(diverged: > 0.2 m for > 5 s; recovered: back under 5 cm for 1 s after that or after ``since``;
    recovery time [s] from ``since``)."""
    over = err > 0.2
    run = best = 0
    for v in over:
        run = run + 1 if v else 0
        best = max(best, run)
    diverged = best * CONTROL_DT > 5.0
    start = int(since / CONTROL_DT)
    good = err[start:] < 0.05
    hold = int(1.0 / CONTROL_DT)
    recovery = math.inf
    for i in range(len(good) - hold + 1):
        if good[i : i + hold].all():
            recovery = i * CONTROL_DT
            break
    return diverged, math.isfinite(recovery), recovery


def episode_line(r: dict, diverged: bool, recovery: float) -> str:
    """One episode's result for --verbose: score, worst localization error and when, recovery."""
    e = r["errors"]
    worst = f"{e.max() * 100:.1f} cm at {np.argmax(e) * CONTROL_DT:.2f} s" if len(e) else "n/a"
    line = (f"{r['sensor']:<9} {r['policy']:<9} {r['condition'][:24]:<24} seed {r['seed']}: score {r['score']}, "
            f"opponent contacts {r['contacts']}, loc. error max {worst}, diverged {diverged}, "
            f"recovery {recovery:.2f} s")
    if r["crashed"]:
        line += " CRASHED: " + r["error"].strip().splitlines()[-1]
    return line + (f" (kidnap at {r['kidnaps'][0]:.2f} s)" if r["kidnaps"] else "")


def selected_conditions(only: list[str] | None) -> list[str]:
    """The condition names matching any word of ``only`` (all if None), always with the reference first."""
    if not only:
        return [c.name for c in CONDITIONS]
    picked = [c.name for c in CONDITIONS if c.name == REFERENCE or any(w.lower() in c.name.lower() for w in only)]
    if len(picked) == 1 and only != [REFERENCE]:
        raise SystemExit(f"no condition matches {only}; conditions: {', '.join(c.name for c in CONDITIONS)}")
    return picked


@dataclass(frozen=True)
class Row:
    """One condition under one policy on one sensor, summarised over its seeds."""

    sensor: str
    condition: Condition
    policy: str
    episodes: int
    mean: float
    worst: float
    worst_seed: int
    reference_mean: float
    contacts: float
    reference_contacts: float
    crashes: int
    nans: int
    note: str
    kidnap_recovered: tuple[int, int] = (0, 0)

    @property
    def ratio(self) -> float:
        """Mean score over the fault-free mean score of the same sensor and policy [-]."""
        return self.mean / self.reference_mean if self.reference_mean > 0 else math.nan

    @property
    def is_reference(self) -> bool:
        return self.condition.name == REFERENCE

    def score_met(self) -> bool | None:
        t = self.condition.score_target
        return None if t is None or self.is_reference else bool(self.ratio >= t)

    def contacts_met(self) -> bool | None:
        return bool(self.contacts <= self.reference_contacts) if self.condition.contact_target else None


def summarise(results: list[dict], sensor: str, name: str, policy: str, reference: dict[str, float],
              verbose: bool = False) -> Row:
    """The Row of one (sensor, condition, policy) from its episodes; ``reference``: fault-free mean and contacts."""
    rs = sorted((r for r in results if (r["sensor"], r["condition"], r["policy"]) == (sensor, name, policy)),
                key=lambda r: r["seed"])
    scores = np.array([r["score"] for r in rs], dtype=float)
    errs = np.concatenate([r["errors"] for r in rs])
    div = rec = kidnap_ok = kidnap_n = 0
    rec_times = []
    for r in rs:
        since = r["kidnaps"][0] if r["kidnaps"] else 0.0
        d, ok, t = diverged_and_recovered(r["errors"], since)
        div += d
        rec += d and ok
        if verbose:
            print(episode_line(r, d, t))
        if r["kidnaps"]:
            kidnap_n += 1
            kidnap_ok += int(ok and t <= 5.0)
            rec_times.append(t)
    finite = np.isfinite(scores)
    k = int(np.argmin(np.where(finite, scores, np.inf))) if finite.any() else 0
    note = (f"loc. error median {np.median(errs) * 100:.1f} / p95 {np.percentile(errs, 95) * 100:.1f} / "
            f"max {errs.max() * 100:.1f} cm; diverged {div}, recovered {rec}; "
            f"options failed {np.mean([r['failed'] for r in rs]):.1f}/match") if len(errs) else "no episode finished"
    if kidnap_n:
        note += f"; kidnap recovered within 5 s in {kidnap_ok}/{kidnap_n} (median {np.median(rec_times):.1f} s)"
    watched = [r["touching"] for r in rs if "touching" in r]
    if watched:
        periods, touching, by_wall, in_nest = (sum(w[i] for w in watched) for i in range(4))
        note += (f"; in contact {100 * touching / max(periods, 1):.0f} % of the match (footprints within "
                 f"{CONTACT_GAP * 1000:.0f} mm), {100 * by_wall / max(touching, 1):.0f} % of that with our robot "
                 f"by a wall, {100 * in_nest / max(touching, 1):.0f} % in a nest")
    crashed = [r for r in rs if r["crashed"]]
    if crashed:
        note += f"; first crash (seed {crashed[0]['seed']}): {crashed[0]['error'].strip().splitlines()[-1]}"
    return Row(sensor, _BY_NAME[name], policy, len(rs),
               float(np.mean(scores[finite])) if finite.any() else math.nan,
               float(scores[k]), int(rs[k]["seed"]), reference["mean"],
               float(np.mean([r["contacts"] for r in rs])), reference["contacts"],
               sum(r["crashed"] for r in rs), sum(r["nan"] for r in rs), note, (kidnap_ok, kidnap_n))


def row_figures(row: Row) -> list[Figure]:
    """The Figures of one row: its score (a ratio to fault-free, with its target) and its opponent contacts."""
    label = f"{row.sensor} LiDAR, {row.policy}, {row.condition.name}"
    tail = (f"worst {row.worst:g} (seed {row.worst_seed}); opponent contacts {row.contacts:.2f}/match "
            f"(fault-free {row.reference_contacts:.2f}); crashes {row.crashes}, NaN {row.nans}; {row.note}")
    if row.is_reference:
        return [Figure(f"{label}: mean score over {row.episodes} seeds", row.mean, "points", note=tail)]
    figures = [Figure(f"{label}: mean score / fault-free", row.ratio, "x", row.condition.score_target,
                      higher_is_better=True, note=f"{row.mean:.1f} vs {row.reference_mean:.1f} points; " + tail)]
    if row.condition.contact_target:
        figures.append(Figure(f"{label}: opponent contacts per match", row.contacts, "", row.reference_contacts,
                              note=f"fault-free {row.reference_contacts:.2f}"))
    ok, n = row.kidnap_recovered
    if n:
        figures.append(Figure(f"{label}: kidnap recovered within 5 s", ok / n, "share", 0.9, higher_is_better=True))
    return figures


def run_episodes(jobs: list[tuple[str, str, str, int]], workers: int, progress: bool = False) -> list[dict]:
    """Every job's episode, in ``workers`` processes (forked), in any order."""
    results = []
    t0 = time.perf_counter()
    step = max(1, len(jobs) // 20)
    with mp.get_context("fork").Pool(workers) as pool:
        for i, r in enumerate(pool.imap_unordered(episode, jobs, chunksize=1), 1):
            results.append(r)
            if progress and (i % step == 0 or i == len(jobs)):
                print(f"bench_faults: {i}/{len(jobs)} episodes, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return results


def run_rows(episodes: int = 20, workers: int = 2, only: list[str] | None = None,
             policies: tuple[str, ...] = POLICIES, sensors: tuple[str, ...] = SENSORS, verbose: bool = False,
             progress: bool = False, first_seed: int = FIRST_SEED) -> tuple[list[Row], float, int]:
    """(rows, wall time [s], episodes run) of the selected conditions, policies and sensors, on the seeds
    ``first_seed``, ``first_seed + 1``, ..."""
    names = selected_conditions(only)
    plan = [(s, c.name) for s in sensors for c in conditions_for(s) if c.name in names]
    jobs = [(s, name, p, first_seed + k) for s, name in plan for p in policies for k in range(episodes)]
    t0 = time.perf_counter()
    results = run_episodes(jobs, workers, progress)
    wall = time.perf_counter() - t0
    rows = []
    for s in sensors:
        for p in policies:
            ref_rs = [r for r in results if (r["sensor"], r["condition"], r["policy"]) == (s, REFERENCE, p)]
            ref = {"mean": float(np.nanmean([r["score"] for r in ref_rs])),
                   "contacts": float(np.mean([r["contacts"] for r in ref_rs]))}
            rows += [summarise(results, s, name, p, ref, verbose) for s2, name in plan if s2 == s]
    return rows, wall, len(jobs)


def figures_of(rows: list[Row], wall: float, n_episodes: int, workers: int) -> list[Figure]:
    """All rows' Figures, one crashes + NaN Figure per sensor and policy, and the wall time."""
    figures = []
    for s in dict.fromkeys(r.sensor for r in rows):
        for p in dict.fromkeys(r.policy for r in rows):
            group = [r for r in rows if (r.sensor, r.policy) == (s, p)]
            for row in group:
                figures += row_figures(row)
            crashes, nans = sum(r.crashes for r in group), sum(r.nans for r in group)
            figures.append(Figure(f"{s} LiDAR, {p}: crashes + NaN over {len(group)} conditions",
                                  float(crashes + nans), "", 0.0, note=f"crashes {crashes}, NaN {nans}"))
            base = [r for r in rows if (r.sensor, r.policy, r.condition.name) == ("default", p, REFERENCE)]
            if s != "default" and base and group[0].is_reference:
                figures.append(Figure(f"{s} LiDAR, {p}: fault-free mean score / the default LiDAR's",
                                      group[0].mean / base[0].mean, "x",
                                      note=f"{group[0].mean:.1f} vs {base[0].mean:.1f} points"))
    figures.append(Figure(f"wall time, {n_episodes} episodes on {workers} workers", wall, "s"))
    return figures


def run(episodes: int = 20, workers: int = 2, only: list[str] | None = None,
        policies: tuple[str, ...] = POLICIES, sensors: tuple[str, ...] = SENSORS,
        verbose: bool = False) -> list[Figure]:
    """The benchmark's Figures (the interface evaluate.benchmark reads)."""
    rows, wall, n = run_rows(episodes, workers, only, policies, sensors, verbose)
    return figures_of(rows, wall, n, workers)


def _verdict(met: bool | None) -> str:
    return {True: " (yes)", False: " (NO)", None: ""}[met]


def condition_table(rows: list[Row]) -> str:
    """One Markdown line per sensor and condition, the policies side by side: mean score (worst seed),
    ratio to fault-free with its target's verdict, opponent contacts per match with theirs."""
    policies = list(dict.fromkeys(r.policy for r in rows))
    head = ["LiDAR", "condition"]
    for p in policies:
        head += [f"{p}: mean (worst)", f"{p}: / fault-free", f"{p}: opp. contacts"]
    head += ["crashes / NaN", "score target"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * 2 + "---:|" * (3 * len(policies)) + "---:|---:|"]
    keys = list(dict.fromkeys((r.sensor, r.condition.name) for r in rows))
    for sensor, name in keys:
        group = {r.policy: r for r in rows if (r.sensor, r.condition.name) == (sensor, name)}
        cells = [sensor, name]
        for p in policies:
            r = group[p]
            cells.append(f"{r.mean:.1f} ({r.worst:g})")
            cells.append("" if r.is_reference else f"{r.ratio:.2f}{_verdict(r.score_met())}")
            cells.append(f"{r.contacts:.2f}{_verdict(r.contacts_met())}")
        cond = _BY_NAME[name]
        cells.append(f"{sum(r.crashes for r in group.values())} / {sum(r.nans for r in group.values())}")
        cells.append("" if cond.score_target is None or name == REFERENCE else f">= {cond.score_target:g}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=None, help="seeds per condition and policy (default 20)")
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_EPISODES} seeds per condition and policy")
    parser.add_argument("--seed", type=int, default=FIRST_SEED,
                        help=f"first seed (default {FIRST_SEED}); every condition plays the same seeds")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    parser.add_argument("--sensors", nargs="+", default=list(SENSORS), choices=SENSORS)
    parser.add_argument("--only", nargs="+", metavar="WORD",
                        help="run only the conditions whose name contains one of these words (and the fault-free runs)")
    parser.add_argument("--verbose", action="store_true", help="print one line per episode")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH",
                        help="also write the figures here, as evaluate.benchmark reads them (JSON)")
    args = parser.parse_args()
    episodes = args.episodes if args.episodes is not None else (QUICK_EPISODES if args.quick else 20)
    rows, wall, n = run_rows(episodes, args.workers, args.only, tuple(args.policies), tuple(args.sensors),
                             args.verbose, progress=True, first_seed=args.seed)
    figures = figures_of(rows, wall, n, args.workers)
    met = sum(bool(f.meets_target) for f in figures if f.target is not None)
    total = sum(f.target is not None for f in figures)
    print(f"### Faults on EurobotMission-v0, {episodes} seeds from {args.seed} per condition and policy\n")
    print(condition_table(rows))
    print(f"\n{met} of {total} targets met; {n} episodes in {wall:.0f} s on {args.workers} workers\n")
    print(format_table("Figures (as evaluate.benchmark reports them)", figures))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures_to_json(figures), indent=1), encoding="utf-8")
        print(f"figures: {args.json}")


if __name__ == "__main__":
    main()
