"""``navtiles report stream``: a built map's streaming report (Figure 5.9, Table 5.2)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from server.cli.base import Bar


def cmd_report_stream(args: argparse.Namespace) -> int:
    from workers.stream_report import write_stream_report

    bar = Bar("stream report", enabled=not args.json)
    summary = write_stream_report(Path(args.map_dir), Path(args.out), speed_mps=args.speed,
                                  progress=bar.fraction("stream report"), lookahead_s=args.lookahead)
    bar.close()
    if args.json:
        print(json.dumps(summary))
        return 0
    print((Path(args.out) / "table_5_2.md").read_text(), end="")
    for path in summary["figures"]:
        print(f"figure: {path}")
    return 0


def add_parsers(sub) -> None:
    rp = sub.add_parser("report", help="write a built map's reports (figures and tables)")
    rsub = rp.add_subparsers(dest="report_command", required=True)
    rs = rsub.add_parser("stream", help="bytes and bandwidth of streaming cell content along two paths "
                                        "(Figure 5.9, Table 5.2)")
    rs.add_argument("map_dir", help="a map directory built with its navigation stages (navtiles build --out)")
    rs.add_argument("--out", required=True, help="folder for the PNG figures and the JSON/Markdown tables")
    rs.add_argument("--speed", type=float, default=20.0, help="flight speed, m/s")
    rs.add_argument("--lookahead", type=float, default=2.0,
                    help="seconds ahead the 'client cache with lookahead' strategy covers (default 2)")
    rs.add_argument("--json", action="store_true")
    rs.set_defaults(func=cmd_report_stream)
