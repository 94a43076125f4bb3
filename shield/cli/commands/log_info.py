"""`rovshield log-info PATH...`: what a flight log holds (channels, counts, gaps, truncation).

PATH: MCAP files or folders of them (a folder's *.mcap in name order = time order, so rotated
files of one run are merged). Exit 0 when every file is complete and no bus key has a gap,
1 otherwise, 2 for bad input. `--json` prints one object:
{"files": [{"path", "messages", "truncated", "problem"}], "topics": {topic: {"schema",
"count", "first_seq", "last_seq", "missing", "gaps", "restarts"}}, "ok": bool}.
"""

from __future__ import annotations

import argparse
import json
import sys

NAME = "log-info"
HELP = "Summarise MCAP flight logs: channels, message counts, sequence gaps, truncation."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", nargs="+", help="MCAP files or folders of them")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from shield.recorder.check import summarise
    from shield.recorder.flightlog import read_flight_log

    files: list[Path] = []
    for raw in args.paths:
        path = Path(raw)
        if path.is_dir():
            files += sorted(path.glob("*.mcap"))
        elif path.is_file():
            files.append(path)
        else:
            print(f"rovshield log-info: {path}: no such file or folder", file=sys.stderr)
            return 2
    if not files:
        print("rovshield log-info: no .mcap files found", file=sys.stderr)
        return 2
    readouts = [read_flight_log(path) for path in files]
    topics = summarise(readouts)
    ok = not any(r.truncated for r in readouts) and not any(t.gaps for t in topics.values())
    if args.json:
        print(
            json.dumps(
                {
                    "files": [
                        {
                            "path": str(r.path),
                            "messages": len(r.messages),
                            "truncated": r.truncated,
                            "problem": r.problem,
                        }
                        for r in readouts
                    ],
                    "topics": {name: t.to_json() for name, t in sorted(topics.items())},
                    "ok": ok,
                }
            )
        )
        return 0 if ok else 1
    for readout in readouts:
        state = f"TRUNCATED ({readout.problem})" if readout.truncated else "complete"
        print(f"{readout.path}: {len(readout.messages)} messages, {state}")
    print(f"{'topic':44} {'count':>7} {'seq':>15} {'missing':>8} {'restarts':>8}")
    for name, t in sorted(topics.items()):
        seq = f"{t.first_seq}..{t.last_seq}" if t.first_seq is not None else "-"
        print(f"{name:44} {t.count:>7} {seq:>15} {t.missing:>8} {t.restarts:>8}")
    return 0 if ok else 1
