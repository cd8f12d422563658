"""benchmarks/paired_comparison.py: paired differences of two evaluations on the same seeds."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "paired_comparison", Path(__file__).parents[1] / "benchmarks" / "paired_comparison.py")
paired_comparison = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(paired_comparison)


def _job(path: Path, outcomes: list[str], returns: list[float], first_seed: int = 100) -> Path:
    records = [{"seed": first_seed + k, "outcome": o, "episode_return": r}
               for k, (o, r) in enumerate(zip(outcomes, returns))]
    path.write_text(json.dumps({"records": records}))
    return path


def test_differences_are_taken_seed_by_seed(tmp_path: Path) -> None:
    a = _job(tmp_path / "a.json", ["success", "success", "collision", "timeout"], [5.0, 6.0, -9.0, 1.0])
    # b's seeds 101..104: seeds 101-103 are shared; 100 and 104 are not
    b = _job(tmp_path / "b.json", ["collision", "success", "success", "success"], [-8.0, 4.0, 5.0, 3.0],
             first_seed=101)
    result = paired_comparison.paired(paired_comparison.load_records(a), paired_comparison.load_records(b))
    assert result["episodes"] == 3
    # seed 101: a success, b collision; 102: a collision, b success; 103: a timeout, b success
    assert result["success"][0] == pytest.approx((1 - 1 - 1) / 3)
    assert result["collision"][0] == pytest.approx((-1 + 1 + 0) / 3)
    assert result["return"][0] == pytest.approx(((6 + 8) + (-9 - 4) + (1 - 5)) / 3)
    low, high = result["return"][1:]
    assert low < result["return"][0] < high
    assert (result["only_a_succeeds"], result["only_b_succeeds"]) == (1, 2)


def test_evaluations_without_a_shared_seed_are_refused(tmp_path: Path) -> None:
    a = paired_comparison.load_records(_job(tmp_path / "a.json", ["success"], [1.0], first_seed=1))
    b = paired_comparison.load_records(_job(tmp_path / "b.json", ["success"], [1.0], first_seed=2))
    with pytest.raises(SystemExit, match="share no seed"):
        paired_comparison.paired(a, b)


def test_a_csv_of_several_methods_needs_one_named(tmp_path: Path) -> None:
    csv_path = tmp_path / "episodes.csv"
    csv_path.write_text("method,seed,outcome,episode_return\n"
                        "x,1,success,5.0\nx,2,collision,-9.0\ny,1,timeout,0.5\ny,2,success,4.0\n")
    with pytest.raises(SystemExit, match=r"holds 2 methods \['x', 'y'\]: pick one as .*#METHOD"):
        paired_comparison.load_records(tmp_path)
    x = paired_comparison.load_records(f"{tmp_path}#x")
    assert {seed: r["outcome"] for seed, r in x.items()} == {1: "success", 2: "collision"}
    with pytest.raises(SystemExit, match=r"no method 'z'"):
        paired_comparison.load_records(f"{csv_path}#z")
    with pytest.raises(SystemExit, match="no such file"):
        paired_comparison.load_records(tmp_path / "missing.json")
