"""Shared command line of the benchmark scripts: print a table or one JSON object, write JSON."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path


def bench_main(
    run: Callable[..., dict],
    name: str,
    doc: str | None,
    table: Callable[[dict], str] | None = None,
    arguments: Callable[[argparse.ArgumentParser], None] | None = None,
) -> None:
    """Parse ``--json``/``--out`` (and what ``arguments`` adds to the parser), call ``run()``
    (``run(args)`` with ``arguments``), write ``results/bench_<name>.json``, print
    (``table(result)`` when given, else one row per quantity)."""
    ap = argparse.ArgumentParser(description=doc)
    ap.add_argument("--json", action="store_true", help="print one JSON object only")
    ap.add_argument("--out", default=f"results/bench_{name}.json", help="JSON file to write")
    if arguments is not None:
        arguments(ap)
    args = ap.parse_args()
    res = run(args) if arguments is not None else run()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2))
    if args.json:
        print(json.dumps(res))
        return
    if table is not None:
        print(table(res))
        print(f"(written to {args.out})")
        return
    print(f"{'quantity':<36} {'value':>14}")
    for k, v in res.items():
        print(f"{k:<36} {v:>14.4f}" if isinstance(v, float) else f"{k:<36} {v!s:>14}")
    print(f"(written to {args.out})")


def controller_argument(ap: argparse.ArgumentParser) -> None:
    """``--controller TOML``: the controller a benchmark flies (default: the shipped one)."""
    ap.add_argument("--controller", default=None, help="controller TOML (default: shipped)")
