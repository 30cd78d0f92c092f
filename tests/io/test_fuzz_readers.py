"""Fuzzing every reader with mutated valid files (fuzz_inputs.py): a TagvioError naming the file, or a
valid result; never another exception. About 400 examples here (fixed: ``derandomize``), many more
seeded ones in ``benchmarks/fuzz_readers.py``."""

from __future__ import annotations

from pathlib import Path

import pytest
from fuzz_inputs import KINDS, TARGETS, TOKENS, Mutation, Prepared
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

_BAGS = {t.name for t in TARGETS if "bag" in t.name}
_TESTED = [t.name for t in TARGETS if t.area in ("inputs", "trajectory")]  # (sim's: the benchmark reports)

mutation = st.builds(Mutation, st.sampled_from(KINDS), st.floats(0.0, 1.0, exclude_max=True),
                     st.integers(1, 255), st.sampled_from(TOKENS))
mutations = st.lists(mutation, min_size=1, max_size=3)


@pytest.fixture(scope="module")
def prepared(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Prepared]:
    base = tmp_path_factory.mktemp("fuzz")
    return {t.name: Prepared(t, base) for t in TARGETS}


def _check(p: Prepared, muts: list[Mutation]) -> None:
    verdict = p.run(muts)
    assert verdict.ok, f"{p.target.name}: {verdict.outcome}: {verdict.detail} after {muts}"


@pytest.mark.parametrize("name", [n for n in _TESTED if n not in _BAGS])
@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(muts=mutations)
def test_text_readers_raise_errors_naming_the_file_or_read_valid_data(
        prepared: dict[str, Prepared], name: str, muts: list[Mutation]) -> None:
    _check(prepared[name], muts)


@pytest.mark.parametrize("name", [n for n in _TESTED if n in _BAGS])
@settings(max_examples=15, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(muts=mutations)
def test_bag_readers_raise_errors_naming_the_bag_or_read_valid_data(
        prepared: dict[str, Prepared], name: str, muts: list[Mutation]) -> None:
    _check(prepared[name], muts)


# What the fuzzer found (each failed before its fix): (target, mutations, what it raised).
FOUND = [
    ("ros2 mcap bag", [Mutation("drop_line", 0.9690406502940995, 186),
                       Mutation("drop_line", 0.7637009951314895, 241),
                       Mutation("drop_line", 0.34570041470875246, 174)],
     "MemoryError from a corrupt length field"),
    ("ros2 sqlite3 bag", [Mutation("swap_fields", 0.8366986792786453, 170)], "apsw.CorruptError"),
    ("ros2 mcap bag", [Mutation("flip", 0.9633055803862574, 65)],
     "KeyError of a corrupt message definition"),
    ("ros2 mcap bag", [Mutation("bad_utf8", 0.5842517929701989, 232),
                       Mutation("flip", 0.8564005663967557, 254)],
     "SerdeError decoding an image"),
    ("ros2 mcap bag", [Mutation("swap_fields", 0.7262539009673059, 206)], "OverflowError of a length field"),
    ("tags.yaml", [Mutation("number", 0.2657106580566675, 249, "-1.26e302")],
     "a numpy overflow warning printed"),
    ("tum trajectory", [Mutation("number", 0.17158938534360735, 77, "1e308")],
     "a numpy overflow warning printed (csvio)"),
    *[(name, [Mutation("number", 0.2841379952879156, 191, "1" + "0" * 400)],
       "OverflowError of a huge YAML int")
      for name in ("tags.yaml", "run config", "kalibr camchain.yaml", "kalibr imu.yaml")],
]


@pytest.mark.parametrize(("name", "muts", "was"), FOUND, ids=[f"{f[0]}: {f[2]}" for f in FOUND])
def test_what_the_fuzzer_found_stays_fixed(prepared: dict[str, Prepared], name: str, muts: list[Mutation],
                                           was: str) -> None:
    _check(prepared[name], muts)


def test_the_mutations_change_what_they_say(tmp_path: Path) -> None:
    from fuzz_inputs import apply

    data = b"#t,x\n10,1.5\n20,2e3\n"
    assert apply(data, [Mutation("number", 0.99, 1, "nan")]) == b"#t,x\n10,1.5\n20,nan\n"
    assert apply(data, [Mutation("drop_line", 0.4)]) == b"#t,x\n20,2e3\n"
    assert apply(data, [Mutation("dup_line", 0.4)]) == b"#t,x\n10,1.5\n10,1.5\n20,2e3\n"
    assert apply(data, [Mutation("truncate", 0.5)]) == data[: len(data) // 2]
    assert apply(data, [Mutation("flip", 0.0, 2)]) == b"!t,x\n10,1.5\n20,2e3\n"
    assert apply(data, [Mutation("swap_fields", 0.4, 0)]) == b"#t,x\n1.5,10\n20,2e3\n"
    assert apply(data, [Mutation("bom", 0.0)]).startswith(b"\xef\xbb\xbf#t")
