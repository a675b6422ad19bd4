"""Many self-healing examples in a row, counting the failures instead of stopping at the first.

``tests/sim/test_self_healing.py`` stops at its first failing example; this runs ``N`` fresh
examples of the same strategy through the same body and writes one line per failure (its
bursts, as Python that evaluates back to them, for a replay) and a closing count::

    python -m tests.sim.healing_census --examples 300 --seed 1 --out failures.txt
    python -m tests.sim.healing_census --replay failures.txt   # run the written failures again

Run it under ``nice``: an example costs seconds of one core.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed

from tests.sim.test_self_healing import Put, run_example, sequences

__all__ = ["Put"]  # the replayed lines name it


def census(examples: int, seed: int, out: Path) -> tuple[int, int]:
    """Run ``examples`` examples drawn with ``seed``; append each failure to ``out``; ``(run, failed)``."""
    counts = [0, 0]

    @hypothesis_seed(seed)
    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(sequences)
    def one(bursts: list[Put]) -> None:
        started = time.monotonic()
        back, error, tracked = run_example(bursts)
        counts[0] += 1
        if not back:
            counts[1] += 1
            with out.open("a") as f:
                f.write(f"# error {error * 1000:.0f} mm, tracked {tracked}\n{bursts!r}\n")
        print(
            f"example {counts[0]}: {'back' if back else 'FAILED'} error={error * 1000:.1f} mm "
            f"({time.monotonic() - started:.1f} s) failures={counts[1]}",
            flush=True,
        )

    one()
    return counts[0], counts[1]


def replay(path: Path) -> tuple[int, int]:
    """Run every example written to ``path`` again; ``(run, failed)``."""
    lines = [x for x in path.read_text().splitlines() if x and not x.startswith("#")]
    failed = 0
    for i, line in enumerate(lines, 1):
        back, error, tracked = run_example(eval(line, {"Put": Put}))  # noqa: S307 - our own file
        failed += not back
        print(f"replay {i}: {'back' if back else 'FAILED'} error={error * 1000:.1f} mm tracked={tracked}", flush=True)
    return len(lines), failed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("healing-failures.txt"))
    parser.add_argument("--replay", type=Path)
    args = parser.parse_args()
    run, failed = replay(args.replay) if args.replay else census(args.examples, args.seed, args.out)
    print(f"{failed} of {run} examples failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
