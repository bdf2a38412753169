"""Fuzz the TOML loaders: random and mutated mission and scenario files (seeded from the
shipped offboard/missions/*.toml and offboard/scenarios/*.toml) into
``offboard.mission.load_mission`` (what ``fqlsni missions FILE`` and ``fqlsni fly FILE``
call) and ``offboard.scenario.load_scenario`` (``fqlsni compare``).

    nice -n 19 python benchmarks/fuzz_toml.py              # 100,000 files, atheris if installed
    python benchmarks/fuzz_toml.py --inputs 5000 --engine plain

Contract: the mission loader refuses with ``MissionError`` and nothing else, the scenario
loader with ``ValueError``; anything else is a crash; a file that takes > 1 s is a hang; a
mission or scenario that loads must evaluate (references at a few times). The mutators:
structure-aware (parse, change a value to an extreme / a word from another place / another
type, delete or add keys, repeat phases, re-serialise), text-level (lines deleted or
repeated, tokens spliced, crossover, byte flips) and, with atheris, libFuzzer's byte
mutations with a dictionary of the schema's words. Output as benchmarks/fuzz_mavlink.py.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import fuzz_mavlink as F  # noqa: E402

SHARES = {"mission": 0.5, "scenario": 0.5}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--inputs", type=float, default=1e5, help="files in total (default 1e5)")
    ap.add_argument("--engine", choices=("atheris", "plain"), default=None)
    ap.add_argument("--targets", default="mission,scenario")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-coverage", action="store_true")
    args = ap.parse_args(argv)
    engine = args.engine or ("atheris" if F.have_atheris() else "plain")
    out = Path(args.out or tempfile.mkdtemp(prefix="fqlsni-fuzz-toml-"))
    out.mkdir(parents=True, exist_ok=True)
    names = [t for t in args.targets.split(",") if t]
    total = int(args.inputs)
    print(f"fuzz_toml: {total:,d} files, engine {engine}, targets {', '.join(names)}; output {out}")
    t0 = time.monotonic()
    results = [F.run_target(t, max(1, total // len(names)), engine, out / "work", out, args.seed,
                            not args.no_coverage) for t in names]
    report = F.summarise(results, time.monotonic() - t0, engine)
    (Path(args.json) if args.json else out / "report.json").write_text(json.dumps(report, indent=1, default=str))
    print(F.report_text(report))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
