"""The one way the bench files time a ratio of two sides (suite against bare, process against serial, ...).

Each timed round runs both sides back to back, the order alternating between rounds (A B, B A, A B, ...), after
untimed warm-up rounds (imports, JIT compilation, caches), so that the machine's drift (other load, clocks, caches)
hits both sides of a round alike and neither side always goes first. The ratio is taken within each round (A's
seconds over B's, i.e. B's rate over A's) and summarised by its median over the rounds, printed beside its min, max
and relative spread (interquartile range / median, which one stray round moves little): a difference of a few per
cent is resolved only where the spread is smaller than it. With the benchmark disabled (--benchmark-disable) one
round runs without warm-up: a check that both sides work, not a timing.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Rounds:
    """The seconds each side counted in each timed round (the i-th of `a` and of `b` from the same round)."""

    a: tuple[float, ...]
    b: tuple[float, ...]

    @property
    def ratios(self) -> list[float]:
        """A's seconds over B's, per round."""
        return [x / y for x, y in zip(self.a, self.b, strict=True)]

    @property
    def ratio(self) -> float:
        """The median of the per-round ratios."""
        return statistics.median(self.ratios)

    @property
    def spread(self) -> float:
        """The interquartile range of the per-round ratios over their median: 0 for one round."""
        if len(self.ratios) < 2:
            return 0.0
        q1, _, q3 = statistics.quantiles(self.ratios, n=4, method="inclusive")
        return (q3 - q1) / self.ratio

    @property
    def median_a(self) -> float:
        """A's median seconds over the rounds."""
        return statistics.median(self.a)

    @property
    def median_b(self) -> float:
        """B's median seconds over the rounds."""
        return statistics.median(self.b)

    def summary(self) -> str:
        """`1.023 (min 1.011, max 1.040, IQR 1.4%, 5 rounds)`."""
        r = self.ratios
        return (f"{self.ratio:.3f} (min {min(r):.3f}, max {max(r):.3f}, IQR {self.spread:.1%}, "
                f"{len(r)} round{'s' * (len(r) != 1)})")

    def info(self, name: str) -> dict[str, Any]:
        """The benchmark's extra_info entries for a ratio called `name`: median, min, max, spread (relative IQR) and
        every round."""
        return {name: self.ratio, f"{name}_min": min(self.ratios), f"{name}_max": max(self.ratios),
                f"{name}_spread": self.spread, f"{name}_rounds": self.ratios, "seconds_a": list(self.a),
                "seconds_b": list(self.b)}


def interleaved(benchmark: Any, a: Callable[[], float], b: Callable[[], float], rounds: int, warmup: int = 1) -> Rounds:
    """Time sides `a` and `b` in `rounds` interleaved rounds under `benchmark` (pytest-benchmark's fixture, which times
    each whole round), after `warmup` untimed rounds; each side returns the seconds it counts (its wall or CPU time, less
    any part that is not the work compared)."""
    if benchmark.disabled:
        rounds, warmup = 1, 0
    for _ in range(warmup):
        a()
        b()
    times_a: list[float] = []
    times_b: list[float] = []

    def one_round() -> None:
        sides = [(a, times_a), (b, times_b)]
        for side, times in sides if len(times_a) % 2 == 0 else sides[::-1]:
            times.append(side())

    benchmark.pedantic(one_round, rounds=rounds, iterations=1)
    return Rounds(tuple(times_a), tuple(times_b))
