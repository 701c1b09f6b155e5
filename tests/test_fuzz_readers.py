"""Every reader, fed random mutations of real-format lines and files, either parses or raises the
project's ``InputFormatError`` — never anything else (issue 19). A fixed number of examples per
reader, derandomized, so that a run is the same everywhere; ``benchmarks/fuzz_readers.py`` runs
many more."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import pytest
from fuzz_cases import READERS, Reader, escapes_of, mutate, mutation_strategy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

EXAMPLES = 150


@pytest.mark.parametrize("reader", READERS, ids=[r.name for r in READERS])
def test_reader_seeds_parse(reader: Reader, tmp_path: Path) -> None:
    """The unmutated seeds are valid files of their format (so mutations start from real input)."""
    for seed in reader.seeds():
        path = tmp_path / f"seed{reader.suffix}"
        path.write_bytes(seed)
        reader.read(path)


@pytest.mark.parametrize("reader", READERS, ids=[r.name for r in READERS])
def test_reader_mutations_parse_or_raise_input_error(reader: Reader) -> None:
    seeds = reader.seeds()

    @settings(
        max_examples=EXAMPLES,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(index=st.integers(0, len(seeds) - 1), ops=mutation_strategy())
    def check(index: int, ops: list[tuple[str, float, Any]]) -> None:
        data = mutate(seeds[index], ops)
        with tempfile.TemporaryDirectory() as tmp:
            escaped = escapes_of(reader, data, Path(tmp))
        assert escaped is None, f"{type(escaped).__name__}: {escaped} on {data[:200]!r}"

    check()
