"""Paired differences between methods of a finished reproduction run, episode by episode on the same seeds.

    python benchmarks/paired_comparison.py RUN_DIR METHOD [OTHER ...] [--split tes] [--group eval]
    python benchmarks/paired_comparison.py --files A.json B.json [C.json ...]

Every method of a run is evaluated on the same seeds, so its outcome and return on each seed can be compared with
another's on that seed. The report's intervals (Newcombe) treat the two methods' episodes as independent samples;
pairing removes the scenario-to-scenario variation the two share and gives tighter intervals for the same data.
For each ``OTHER`` (default: every other method of the split) the script prints ``METHOD - OTHER`` per episode:
success and collision (points), the episode return, with 95% intervals of the mean difference (normal
approximation over the paired differences; their means are over at least hundreds of episodes here), and the
counts of seeds where only one of the two succeeded. A multi-seed method (``drl_gpt_seed0`` ...) is compared seed by
seed: name each one.

``--files`` compares saved evaluation jobs (a run's ``eval/<split>/<method>.json`` or ``select/<run>/step<k>.json``)
or ``intersection-gym evaluate --out`` folders' ``episodes.csv`` (``FOLDER#METHOD`` for one of several methods in
it), the first against each other one.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np


def load_records(source: str | Path) -> dict[int, dict]:
    """``{seed: record}`` of a saved evaluation job (``.json``), or of an ``episodes.csv`` (a file, or the folder
    ``intersection-gym evaluate --out`` wrote); ``PATH#METHOD`` picks one method of an ``episodes.csv`` that holds
    several (as its ``method`` column names them).

    :raises SystemExit: a missing file, a file of another kind, or a several-method CSV without ``#METHOD``
    """
    text = str(source)
    path, _, method = text.partition("#")
    path = Path(path)
    if path.is_dir():
        path = path / "episodes.csv"
    if not path.is_file():
        raise SystemExit(f"{path}: no such file; expected an evaluation job's .json or an episodes.csv")
    if path.suffix == ".csv":
        with path.open(newline="") as handle:
            rows = list(csv.DictReader(handle))
        methods = sorted({row["method"] for row in rows})
        if method and method not in methods:
            raise SystemExit(f"{text}: no method {method!r} in {path}; it holds {methods}")
        if not method and len(methods) > 1:
            raise SystemExit(f"{path} holds {len(methods)} methods {methods}: pick one as {path}#METHOD")
        return {int(row["seed"]): {**row, "episode_return": float(row["episode_return"])}
                for row in rows if not method or row["method"] == method}
    payload = json.loads(path.read_text())
    if "records" not in payload:
        raise SystemExit(f"{path}: no 'records'; expected an evaluation job (a run's eval/<split>/<method>.json or "
                         "select/<run>/step<k>.json), or pass the episodes.csv of an evaluate --out folder")
    return {int(record["seed"]): record for record in payload["records"]}


def paired(a: dict[int, dict], b: dict[int, dict]) -> dict[str, object]:
    """``a - b`` on the seeds both have: mean and 95% interval of each per-episode difference."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        raise SystemExit("the two evaluations share no seed")
    out: dict[str, object] = {"episodes": len(seeds)}
    for key, value in (("success", lambda r: float(r["outcome"] == "success")),
                       ("collision", lambda r: float(r["outcome"] == "collision")),
                       ("return", lambda r: float(r["episode_return"]))):
        diff = np.array([value(a[s]) - value(b[s]) for s in seeds])
        half = 1.96 * diff.std(ddof=1) / math.sqrt(len(diff)) if len(diff) > 1 else math.nan
        out[key] = (float(diff.mean()), float(diff.mean() - half), float(diff.mean() + half))
    a_succeeds = [a[s]["outcome"] == "success" for s in seeds]
    b_succeeds = [b[s]["outcome"] == "success" for s in seeds]
    out["only_a_succeeds"] = sum(x and not y for x, y in zip(a_succeeds, b_succeeds))
    out["only_b_succeeds"] = sum(y and not x for x, y in zip(a_succeeds, b_succeeds))
    return out


def row(name_a: str, name_b: str, result: dict[str, object]) -> str:
    def points(key: str) -> str:
        mean, low, high = result[key]  # type: ignore[misc]
        return f"{100 * mean:+.1f} [{100 * low:+.1f}, {100 * high:+.1f}]"

    mean, low, high = result["return"]  # type: ignore[misc]
    return (f"| {name_a} - {name_b} | {result['episodes']} | {points('success')} | {points('collision')} | "
            f"{mean:+.2f} [{low:+.2f}, {high:+.2f}] | {result['only_a_succeeds']} / {result['only_b_succeeds']} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", nargs="?", help="a finished reproduction run's --out")
    parser.add_argument("methods", nargs="*", help="METHOD, then the methods to compare it with")
    parser.add_argument("--split", default="tes")
    parser.add_argument("--group", default="eval", help="the run's folder of evaluation jobs (default eval)")
    parser.add_argument("--files", nargs="+", help="compare these saved evaluations instead, the first with each")
    args = parser.parse_args()
    if args.files:
        if args.run or args.methods:
            parser.error("give RUN_DIR and METHOD, or --files, not both")
        if len(args.files) < 2:
            parser.error("--files needs at least two evaluations: the first is compared with each other one")
        named = [(f, load_records(f)) for f in args.files]
    else:
        if not args.run or not args.methods:
            parser.error("give RUN_DIR and METHOD, or --files")
        folder = Path(args.run) / args.group / args.split
        if not folder.is_dir():
            raise SystemExit(f"{folder}: no such folder; expected a finished run's {args.group}/{args.split}/")
        others = args.methods[1:] or sorted(p.stem for p in folder.glob("*.json") if p.stem != args.methods[0])
        named = [(m, load_records(folder / f"{m}.json")) for m in [args.methods[0], *others]]  # SystemExit if absent
    print("| A - B | episodes | success (points) | collision (points) | episode return | only A / only B succeeds |")
    print("| --- | ---: | --- | --- | --- | ---: |")
    (name_a, a), rest = named[0], named[1:]
    for name_b, b in rest:
        print(row(name_a, name_b, paired(a, b)))


if __name__ == "__main__":
    main()
