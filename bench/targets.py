"""One line per speed target of the project, printed by the benchmarks and collected by run_all.py.

``TARGET | <name> | <measured> | <target> | met`` (or ``not met``): ``at_most`` for costs and
ratios of costs, ``at_least`` for speed-ups; every ratio is measured in the same run as its
baseline.
"""

from __future__ import annotations

PREFIX = "TARGET |"


def line(name: str, value: float, target: float, at_most: bool, unit: str = "x") -> str:
    met = value <= target if at_most else value >= target
    sign = "<=" if at_most else ">="
    return f"{PREFIX} {name} | {value:.2f}{unit} | {sign} {target:g}{unit} | {'met' if met else 'not met'}"


def report(name: str, value: float, target: float, at_most: bool, unit: str = "x") -> None:
    print(line(name, value, target, at_most, unit))


def pool_bound(walls: dict[int, float], cpus: dict[int, float], n_workers: int, cores: int) -> str:
    """What a frame pool's one-worker run says about its speed-up: how many cores that worker
    keeps busy (its library's own threads), the speed-up ``n_workers`` could reach on ``cores``
    if every frame cost the pool the same CPU seconds, and the CPU seconds the pool spent
    against one worker's (``walls``/``cpus``: seconds per worker count, 1 and ``n_workers``)."""
    busy = cpus[1] / walls[1]
    return (f"workers=1 keeps {busy:.2f} cores busy, so at the same CPU seconds per frame {n_workers} "
            f"workers could reach {min(n_workers, cores) / busy:.2f}x on {cores} cores; they spent "
            f"{cpus[n_workers] / cpus[1]:.2f}x its CPU seconds")
