"""Benchmark 10: fuzz every reader with many more mutated inputs than the test does.

Each reader of ``tests/fuzz_cases.py`` (CARMEN, RPLIDAR CSV, relations, TUM / KITTI trajectories
and times, track and racing-line CSV, KITTI ``.bin`` and ``calib.txt``, PCD, PLY) gets
``--examples`` hypothesis-generated mutations of its real-format seeds. An input either parses
or raises ``InputFormatError``; anything else is an *escape*, listed with the input. Prints, per
reader and in total, the inputs tried and the escapes. Usage::

    python benchmarks/fuzz_readers.py [--examples 2000] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fuzz_cases import READERS, Reader, escapes_of, mutate, mutation_strategy  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import seed as hypothesis_seed  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


def fuzz(reader: Reader, examples: int, seed: int) -> tuple[int, list[str]]:
    """Inputs tried and the escapes (one line each) of ``examples`` mutations for ``reader``."""
    seeds = reader.seeds()
    tried = 0
    escapes: list[str] = []

    @hypothesis_seed(seed)
    @settings(
        max_examples=examples,
        database=None,
        deadline=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(index=st.integers(0, len(seeds) - 1), ops=mutation_strategy())
    def check(index: int, ops: list[tuple[str, float, Any]]) -> None:
        nonlocal tried
        tried += 1
        data = mutate(seeds[index], ops)
        with tempfile.TemporaryDirectory() as tmp:
            escaped = escapes_of(reader, data, Path(tmp))
        if escaped is not None:
            escapes.append(f"{type(escaped).__name__}: {escaped} on {data[:120]!r}")

    # Open3D's PLY parser (RPly) prints its complaints from C onto fd 2: keep the table readable
    saved = os.dup(2)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 2)
        try:
            check()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
    return tried, escapes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--examples", type=int, default=2000, help="mutations per reader")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--readers", nargs="*", default=None, help="only these readers (names as printed)"
    )
    args = parser.parse_args()
    total_tried = total_escapes = 0
    start = time.perf_counter()
    print(f"{'reader':14s} {'inputs tried':>12s} {'escapes':>8s}")
    chosen = [r for r in READERS if args.readers is None or r.name in args.readers]
    for reader in chosen:
        tried, escapes = fuzz(reader, args.examples, args.seed)
        total_tried += tried
        total_escapes += len(escapes)
        print(f"{reader.name:14s} {tried:12d} {len(escapes):8d}")
        for line in escapes[:5]:
            print(f"    {line}")
    seconds = time.perf_counter() - start
    print(f"{'total':14s} {total_tried:12d} {total_escapes:8d}   ({seconds:.0f} s)")
    print(f"inputs tried, escapes: {total_tried}, {total_escapes}")


if __name__ == "__main__":
    main()
