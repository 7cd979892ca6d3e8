"""The protocol's statistics over episode summaries (the `episodes[i]` objects of `lapdrake simulate`).

Counts follow the paper's Table 2: a stage counts in an episode only when the episode ended without a
trocar violation; the violation count is its own column. Wilson score intervals and Fisher's exact test
come from scipy (`binomtest(k, n).proportion_ci(method="wilson")`, `fisher_exact`).
"""

from __future__ import annotations

from lapdrake.contract import ARMS
from lapdrake.episode_runner import SIMULATOR_ERROR
from lapdrake.systems.sim.stage_monitor import STAGES

SCORED_STAGES = STAGES[:5]
# The selection criterion: the furthest the simulator scores reliably, without a violation.
FULL_APPROACH_STAGES = ("lift", "at_site", "jaw_on_tissue")
CONFIDENCE = 0.95


def wilson_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The Wilson score interval of k successes in n trials; (0, 1) when n is 0."""
    if n == 0:
        return (0.0, 1.0)
    from scipy import stats as _scipy_stats  # here: scipy.stats costs ~1.2 s to import, and every Ray
    # worker imports this module (evaluate's episode_task) before its first episode, which needs none of it

    ci = _scipy_stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def fisher_p(k_a: int, n_a: int, k_b: int, n_b: int) -> float:
    """Two-sided Fisher exact p-value of k_a/n_a against k_b/n_b."""
    from scipy import stats as _scipy_stats

    table = [[int(k_a), int(n_a - k_a)], [int(k_b), int(n_b - k_b)]]
    return float(_scipy_stats.fisher_exact(table, alternative="two-sided").pvalue)


def full_approach(episode: dict) -> bool:
    """Lift ∧ at site ∧ jaw on tissue, and no trocar violation."""
    return not episode["trocar_violation"] and all(episode["stages"][s] for s in FULL_APPROACH_STAGES)


def counts(episodes: list[dict]) -> dict:
    """Per scored stage the violation-free episodes that reached it, the violations and full approaches."""
    out = {stage: sum(1 for e in episodes if e["stages"][stage] and not e["trocar_violation"])
           for stage in SCORED_STAGES}
    out["trocar_violation"] = sum(1 for e in episodes if e["trocar_violation"])
    out["full_approach"] = sum(1 for e in episodes if full_approach(e))
    # The hardware's 5 mm RCM abort (or another latched abort) of either arm's SafetyGovernor; episodes
    # written before the summary had a `governor` record count as none.
    out["governor_abort"] = sum(1 for e in episodes
                                if any(g.get("mode") == "ABORT" for g in e.get("governor", {}).values()))
    # Episodes Drake stopped with an error, scored above as far as they got.
    out["simulator_error"] = sum(1 for e in episodes if is_simulator_error(e))
    return out


def protocol_statistics(episodes: list[dict]) -> dict:
    """What `summary.json` adds to the simulate schema: n, counts, rates and Wilson 95 % intervals."""
    n = len(episodes)
    c = counts(episodes)
    return {
        "n": n,
        "counts": c,
        "rates": {name: (k / n if n else float("nan")) for name, k in c.items()},
        "wilson95": {name: list(wilson_interval(k, n)) for name, k in c.items()},
    }


def is_simulator_error(episode: dict) -> bool:
    """Whether Drake stopped the episode with an error (its `ended_by`, lapdrake.episode_runner)."""
    return episode.get("ended_by", "").startswith(SIMULATOR_ERROR)


def scored_statistics(episodes: list[dict]) -> dict:
    """protocol_statistics over the *scored* episodes: an episode that stopped inside the simulator is
    neither a success nor a failure, so `n` and every count, rate and Wilson interval leave it out (13/15,
    not 13/16) and `counts["simulator_error"]` is its own column (its interval over all episodes run);
    `episodes_run` is every episode. Fisher's p of a study row is then on the scored episodes too."""
    scored = [e for e in episodes if not is_simulator_error(e)]
    out = protocol_statistics(scored)
    errors = len(episodes) - len(scored)
    out["counts"]["simulator_error"] = errors
    out["rates"]["simulator_error"] = errors / len(episodes) if episodes else float("nan")
    out["wilson95"]["simulator_error"] = list(wilson_interval(errors, len(episodes)))
    out["episodes_run"] = len(episodes)
    return out


def peak_rcm_mm(episodes: list[dict]) -> dict:
    """The peak RCM error of each episode taken as the larger of its two arms, then over the episodes
    its maximum and its 95th percentile (numpy's linear interpolation); NaN without a record."""
    import numpy as np

    peaks = [max(e["max_rcm_error_mm"].values()) for e in episodes if e.get("max_rcm_error_mm")]
    if not peaks:
        return {"max": float("nan"), "p95": float("nan")}
    return {"max": float(np.max(peaks)), "p95": float(np.percentile(peaks, 95))}


# The policy issue's closed-loop bound on the peak RCM error under policy control, in every episode.
RCM_TARGET_MM = 0.8


def closed_loop_extras(episodes: list) -> dict:
    """What the policy issue reports beyond Table 2: per arm the largest peak RCM error, the episodes
    whose peak stays within RCM_TARGET_MM on both arms, the energy granted per episode (mean) and with
    the cutting jaw open (the most in any episode; it must be 0)."""
    rcm = {arm: [e["max_rcm_error_mm"][arm] for e in episodes if "max_rcm_error_mm" in e] for arm in ARMS}
    within = sum(1 for e in episodes if "max_rcm_error_mm" in e
                 and max(e["max_rcm_error_mm"].values()) <= RCM_TARGET_MM)
    open_s = [e["energy"]["granted_with_jaw_open_s"] for e in episodes if "energy" in e]
    granted = [e["energy"]["granted_s"] for e in episodes if "granted_s" in e.get("energy", {})]
    return {"max_rcm_error_mm": {arm: (max(v) if v else float("nan")) for arm, v in rcm.items()},
            "rcm_within_target": within,
            "energy_granted_s": sum(granted) / len(granted) if granted else float("nan"),
            "energy_with_jaw_open_s": max(open_s) if open_s else float("nan")}


def cut_site_approach(episodes: list) -> dict:
    """How near the cutting tip came to the cut site over a cell's episodes (the StageMonitor's
    `cut_site_approach`): the episodes with a record, the median of their closest approach, the episodes
    whose jaw bit tissue and the median distance of those first bites from the site (mm; NaN without)."""
    import numpy as np

    records = [e["cut_site_approach"] for e in episodes if e.get("cut_site_approach")]
    closest = [r["closest_mm"] for r in records if r.get("closest_mm") is not None]
    bites = [r["at_bite_mm"] for r in records if r.get("at_bite_mm") is not None]
    return {"episodes": len(records), "closest_mm_median": float(np.median(closest)) if closest else float("nan"),
            "bites": len(bites), "at_bite_mm_median": float(np.median(bites)) if bites else float("nan")}
