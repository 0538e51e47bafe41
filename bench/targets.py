"""One line per speed target of issue 15, printed by the benchmarks and collected by run_all.py.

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
