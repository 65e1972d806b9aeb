"""Episode metrics (contract: seconds, and every passenger counts) and their aggregation.

One source of truth: `episode_metrics` defines each figure, `aggregate` turns a list of episodes
into means with 95% confidence intervals. docs/model.md quotes these definitions.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .building import Building

STARVATION_S = 60.0
VIOLATION_S = 120.0


@dataclass(frozen=True)
class EpisodeMetrics:
    avg_wait_s: float  # arrival -> boarding (drained: complete); still waiting: wait so far
    p50_wait_s: float
    p95_wait_s: float
    max_wait_s: float
    time_to_destination_s: float  # arrival -> alighting; not yet delivered: time so far
    served: int  # delivered to their destination by the episode's end (throughput)
    spawned: int
    energy_floors: float  # floors travelled by all cars
    utilisation: float  # mean load fraction of cars over the steps they moved
    starvation: int  # passengers whose wait exceeded 60 s
    violations: int  # passengers whose wait exceeded 120 s
    interventions: int = 0  # shield interventions
    fallback_steps: int = 0  # steps the shield spent in fallback mode (nearest-car; ETD's plan at 20 x 5)
    plain_steps: int = 0  # of those, steps nearest-car ran alone (20 x 5, Shield._drives_help)
    drain_steps: int = 0  # steps run past the episode's end until everyone had boarded
    censored: int = 0  # passengers still waiting when the run stopped (wait counts as it stands)
    undelivered: int = 0  # passengers still in the building when the run stopped (trip counts so far)
    # Faults and fire recall (sim/faults.py): marked, never hidden. A refused passenger's wait
    # counts until the refusal, an evacuated one's trip until they were put out.
    refused: int = 0  # hall calls a fire recall cancelled or refused
    evacuated: int = 0  # riders put out at a floor not theirs (fire recall, inspection)
    recall_s: float = 0.0  # seconds of fire recall: the wait promise is suspended then
    car_down_s: float = 0.0  # car-seconds not in normal service


def passenger_waits(building: Building) -> np.ndarray:
    """Wait of every passenger in seconds; those still waiting count with their wait so far."""
    now, step_s = building.t, building.config.step_s
    return np.array([((p.board if p.board >= 0 else p.left if p.left >= 0 else now) - p.arrival) * step_s
                     for p in building.passengers], dtype=float)


def passenger_rides(building: Building) -> np.ndarray:
    """Ride of every passenger who boarded, in seconds: to their alighting, or to being put out
    (evacuated), or still aboard to now."""
    now, step_s = building.t, building.config.step_s
    return np.array([((p.alight if p.alight >= 0 else p.left if p.left >= 0 else now) - p.board) * step_s
                     for p in building.passengers if p.board >= 0], dtype=float)


def episode_metrics(building: Building, interventions: int = 0, fallback_steps: int = 0,
                    drain_steps: int = 0, plain_steps: int = 0) -> EpisodeMetrics:
    """The figures of the run so far; `drain_steps` of its last steps were a drain (so the
    episode ended drain_steps before building.t)."""
    waits = passenger_waits(building)
    step_s = building.config.step_s
    end = building.t - drain_steps
    now = building.t
    trips = [((p.alight if p.alight >= 0 else p.left if p.left >= 0 else now) - p.arrival) * step_s
             for p in building.passengers]
    counts = building.counts()
    has = waits.size > 0
    return EpisodeMetrics(
        avg_wait_s=float(waits.mean()) if has else 0.0,
        p50_wait_s=float(np.percentile(waits, 50)) if has else 0.0,
        p95_wait_s=float(np.percentile(waits, 95)) if has else 0.0,
        max_wait_s=float(waits.max()) if has else 0.0,
        time_to_destination_s=float(np.mean(trips)) if has else 0.0,
        served=sum(1 for p in building.passengers if 0 <= p.alight < end),
        spawned=len(building.passengers),
        energy_floors=building.energy_floors,
        utilisation=building.utilisation(),
        starvation=int((waits > STARVATION_S).sum()),
        violations=int((waits > VIOLATION_S).sum()),
        interventions=interventions,
        fallback_steps=fallback_steps,
        plain_steps=plain_steps,
        drain_steps=drain_steps,
        censored=sum(1 for p in building.passengers if p.board < 0 and p.left < 0),
        undelivered=sum(1 for p in building.passengers if p.alight < 0 and p.left < 0),
        refused=counts["refused"],
        evacuated=counts["evacuated"],
        recall_s=building.recall_steps * step_s,
        car_down_s=building.down_car_steps * step_s,
    )


def t_central(t: float, df: int) -> float:
    """P(|T| <= t) for Student's t with an integer number of degrees of freedom, exactly: the
    finite trigonometric series of Abramowitz & Stegun 26.7.3-4 (theta = atan(t / sqrt(df)))."""
    if df < 1 or int(df) != df:
        raise ValueError(f"degrees of freedom must be a whole number >= 1, got {df}")
    theta = math.atan(t / math.sqrt(df))
    c2, s = math.cos(theta) ** 2, math.sin(theta)
    if df % 2:  # odd: (2/pi)(theta + sin(cos + 2/3 cos^3 + ... + (2.4..(df-3))/(1.3..(df-2)) cos^(df-2)))
        term = total = math.cos(theta)
        for k in range(1, (df - 1) // 2):
            term *= c2 * (2 * k) / (2 * k + 1)
            total += term
        return (2 / math.pi) * (theta + (s * total if df > 1 else 0.0))
    term = total = 1.0  # even: sin(1 + 1/2 cos^2 + ... + (1.3..(df-3))/(2.4..(df-2)) cos^(df-2))
    for k in range(1, df // 2):
        term *= c2 * (2 * k - 1) / (2 * k)
        total += term
    return s * total


def t_quantile(level: float, df: int) -> float:
    """The t with P(|T| <= t) = level (0 < level < 1): bisection on theta in (0, pi/2), where the
    series is monotone, down to float resolution."""
    if not 0 < level < 1:
        raise ValueError(f"level must lie strictly between 0 and 1, got {level}")
    lo, hi = 0.0, math.pi / 2
    for _ in range(200):
        mid = (lo + hi) / 2
        if mid in (lo, hi):
            break
        if t_central(math.sqrt(df) * math.tan(mid), df) < level:
            lo = mid
        else:
            hi = mid
    return math.sqrt(df) * math.tan((lo + hi) / 2)


def ci95(values: list[float]) -> float:
    """Half-width of the 95% confidence interval of the mean (Student t, n - 1 degrees of freedom);
    0.0 for fewer than two values (no interval: the table shows none)."""
    n = len(values)
    if n < 2:
        return 0.0
    return float(t_quantile(0.95, n - 1) * np.std(values, ddof=1) / math.sqrt(n))


def paired_difference(a: list[float], b: list[float]) -> tuple[float, float]:
    """Mean of a - b over matched episodes (same seeds) and the half-width of its 95% CI."""
    if len(a) != len(b) or not a:
        raise ValueError("paired_difference: need two equally long, non-empty episode lists")
    d = [x - y for x, y in zip(a, b)]
    return float(np.mean(d)), ci95(d)


def aggregate(episodes: list[EpisodeMetrics]) -> dict:
    """Means over episodes; counts are per-episode means too, except max_wait_s (the worst)."""
    rows = [asdict(e) for e in episodes]
    out: dict = {"episodes": len(rows)}
    for key in rows[0]:
        vals = [r[key] for r in rows]
        out[key] = float(max(vals)) if key == "max_wait_s" else float(np.mean(vals))
    out["drain_steps_max"] = int(max(r["drain_steps"] for r in rows))
    out["avg_wait_ci95_s"] = ci95([r["avg_wait_s"] for r in rows])
    # Per episode, in seed order: two policies on the same seeds face the same passengers, so
    # their paired difference is far tighter than either interval (see paired_difference).
    out["episode_avg_wait_s"] = [float(r["avg_wait_s"]) for r in rows]
    # Totals over all episodes: a violation anywhere must show, not average away.
    for key in ("served", "spawned", "starvation", "violations", "interventions", "fallback_steps",
                "plain_steps", "drain_steps", "censored", "undelivered", "refused", "evacuated"):
        out[key + "_total"] = int(sum(r[key] for r in rows))
    return out
