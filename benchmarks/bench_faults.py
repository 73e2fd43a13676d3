"""Fault benchmark: the greedy policy on EurobotMission-v0 under each injected fault.

Run: ``python -m benchmarks.bench_faults [--episodes 20] [--workers 2] [--only kidnap]``
(``--only``: run just the faults whose name contains one of the given words,
plus the fault-free run the scores are compared with; ``--verbose``: one line per
episode). For
the fault-free run and each fault (see eurobot_gym.faults) over the same
seeds: mean score (and its difference to fault-free), localization error
(median, 95th percentile, maximum, pooled at 20 Hz), episodes where the
localizer diverged (error above 0.2 m for more than 5 s) and where it
recovered (error back under 5 cm, held 1 s, before the end), options failed
per match, crashes and NaN anywhere (targets: zero; the localizer recovers
from a kidnap in at least 9 of 10 episodes).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import traceback

import numpy as np

from benchmarks.support.report import Figure, format_table

FAULTS: dict[str, dict] = {
    "none": {},
    "lidar noise + dropout + lost scans + spurious": {
        "lidar": {"extra_noise_sigma": 0.02, "beam_dropout": 0.3, "scan_loss": 0.2, "spurious": 0.03}},
    "odometry slip bursts + 5% scale error": {"odometry": {"slip_burst_rate": 0.3, "scale_error": 0.05}},
    "kidnap at 30 s (0.5-1.0 m)": {"kidnap": {"times": [30.0]}},
    "camera false positives + misses + wrong colour": {
        "camera": {"false_positive_rate": 0.5, "extra_miss": 0.2, "wrong_colour": 0.1}},
    "blocking opponent": {"opponent": {"behaviour": "block"}},
    "ramming opponent": {"opponent": {"behaviour": "ram"}},
}
CONTROL_DT = 0.05


def episode(args: tuple[str, int]) -> dict:
    name, seed = args
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies

    out = {"fault": name, "seed": seed, "crashed": False, "nan": 0}
    try:
        env = gym.make("EurobotMission-v0", config={"faults": FAULTS[name]})
        pol = policies.make("greedy", env)
        obs, info = env.reset(seed=seed)
        failed = 0
        done = False
        while not done:
            a, _ = pol.predict(obs, action_masks=env.unwrapped.action_masks())
            obs, r, term, trunc, info = env.step(a)
            out["nan"] += int(not np.all(np.isfinite(obs))) + int(not math.isfinite(r))
            failed += int(info["option_outcome"] in ("failed", "timeout"))
            done = term or trunc
        sim = env.unwrapped.sim
        err = np.asarray(sim.stats.localization_errors)
        out.update(score=info["score"], failed=failed, errors=err, kidnaps=list(sim.faults.kidnapped_at))
    except Exception:  # a crash is a result here
        out.update(crashed=True, error=traceback.format_exc(), score=math.nan, failed=0, errors=np.zeros(0), kidnaps=[])
    return out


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
    line = (f"{r['fault'][:24]:<24} seed {r['seed']}: score {r['score']}, loc. error max {worst}, "
            f"diverged {diverged}, recovery {recovery:.2f} s")
    return line + (f" (kidnap at {r['kidnaps'][0]:.2f} s)" if r["kidnaps"] else "")


def selected_faults(only: list[str] | None) -> list[str]:
    """The fault names matching any word of ``only`` (all if None), always with "none" first."""
    if not only:
        return list(FAULTS)
    picked = [name for name in FAULTS if name == "none" or any(w.lower() in name.lower() for w in only)]
    if len(picked) == 1 and only != ["none"]:
        raise SystemExit(f"no fault matches {only}; faults: {', '.join(FAULTS)}")
    return picked


def run(episodes: int = 20, workers: int = 2, seed: int = 2000, only: list[str] | None = None,
        verbose: bool = False) -> list[Figure]:
    names = selected_faults(only)
    jobs = [(name, seed + k) for name in names for k in range(episodes)]
    ctx = mp.get_context("fork")
    with ctx.Pool(workers) as pool:
        results = pool.map(episode, jobs, chunksize=1)
    base = np.nanmean([r["score"] for r in results if r["fault"] == "none"])
    figures = []
    for name in names:
        rs = [r for r in results if r["fault"] == name]
        scores = np.array([r["score"] for r in rs], dtype=float)
        errs = np.concatenate([r["errors"] for r in rs]) if rs else np.zeros(0)
        div = rec = 0
        kidnap_ok = kidnap_n = 0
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
        crashes = sum(r["crashed"] for r in rs)
        nans = sum(r["nan"] for r in rs)
        note = (f"loc. error median {np.median(errs) * 100:.1f} / p95 {np.percentile(errs, 95) * 100:.1f} / "
                f"max {errs.max() * 100:.1f} cm; diverged {div}, recovered {rec}; "
                f"options failed {np.mean([r['failed'] for r in rs]):.1f}/match; crashes {crashes}, NaN {nans}")
        if kidnap_n:
            note += f"; kidnap recovered within 5 s in {kidnap_ok}/{kidnap_n} (median {np.median(rec_times):.1f} s)"
        figures.append(Figure(f"{name}: mean score over {len(rs)} seeds", float(np.nanmean(scores)), "points",
                              note=f"{np.nanmean(scores) - base:+.1f} vs fault-free; " + note))
        figures.append(Figure(f"{name}: crashes + NaN", float(crashes + nans), "", 0.0))
        if kidnap_n:
            figures.append(Figure(f"{name}: kidnap recovered within 5 s", kidnap_ok / kidnap_n, "share",
                                  0.9, higher_is_better=True))
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--only", nargs="+", metavar="WORD",
                        help="run only the faults whose name contains one of these words (and the fault-free run)")
    parser.add_argument("--verbose", action="store_true", help="print one line per episode")
    args = parser.parse_args()
    print(format_table("Faults (greedy policy, EurobotMission-v0)",
                       run(args.episodes, args.workers, only=args.only, verbose=args.verbose)))


if __name__ == "__main__":
    main()
