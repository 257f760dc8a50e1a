"""Run fishnb's benchmarks and write one flat JSON object.

    python benchmarks/run.py --json OUT.json [--only NAME ...] [--quick]

Each ``benchmarks/bench_NAME.py`` defines ``run(quick: bool) -> dict`` with
flat, namespaced keys (e.g. ``project_points_per_s``); every benchmark
measures its baseline in the same run, so ratios are fair on any machine.
"""

import argparse
import importlib.util
import json
import os
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def machine() -> dict:
    return {
        "machine_cpu_count": os.cpu_count(),
        "machine_processor": platform.processor() or platform.machine(),
        "machine_python": platform.python_version(),
    }


def load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, required=True, help="where to write the results")
    parser.add_argument("--only", nargs="*", default=None, help="benchmark names (bench_NAME.py) to run")
    parser.add_argument("--quick", action="store_true", help="smaller problem sizes, for a smoke run")
    args = parser.parse_args(argv)
    results = machine()
    for path in sorted(HERE.glob("bench_*.py")):
        name = path.stem.removeprefix("bench_")
        if args.only is not None and name not in args.only:
            continue
        start = time.perf_counter()
        print(f"[{name}] running", file=sys.stderr, flush=True)
        values = load(path).run(quick=args.quick)
        results.update(values)
        results[f"{name}_benchmark_s"] = round(time.perf_counter() - start, 3)
        print(json.dumps(values, indent=1), file=sys.stderr, flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
