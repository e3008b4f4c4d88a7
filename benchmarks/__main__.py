"""``python -m benchmarks [--quick] [--only NAME] [--out FILE] [--list]``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import benchmarks


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=benchmarks.__doc__)
    p.add_argument("--quick", action="store_true", help="smoke run (whole suite < 1 min)")
    p.add_argument("--only", action="append", metavar="NAME", help="run only NAME (repeatable)")
    p.add_argument("--out", default="benchmarks/results.json", help="JSON file to write")
    p.add_argument("--list", action="store_true", help="list the registered benchmarks")
    args = p.parse_args(argv)
    if args.list:
        for name, b in sorted(benchmarks.discover().items()):
            print(f"{name}: {b.description}")
        return 0
    try:
        doc = benchmarks.run(args.only, quick=args.quick, log=lambda s: print(s, file=sys.stderr))
    except benchmarks.UnknownBenchmark as exc:
        print(f"error: {exc.args[0]}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {out}", file=sys.stderr)
    failed = [n for n, b in doc["benchmarks"].items() if "error" in b]
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
