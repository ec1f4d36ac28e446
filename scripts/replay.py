#!/usr/bin/env python3
"""Open a run's rerun recording: the native viewer, or rerun's web viewer with --web.

    python scripts/replay.py runs/paper-.../with_compensation/run.rrd
    python scripts/replay.py runs/paper-.../with_compensation --web     # no display / GPU

``--web`` serves the recording on 127.0.0.1 only and prints the address to open
in a browser; Ctrl-C stops the server. A run directory stands for its run.rrd.
"""

from __future__ import annotations

import argparse
import sys

from hydrocascade.replay import replay


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="run.rrd, or a run directory")
    ap.add_argument("--web", action="store_true", help="serve to rerun's web viewer")
    ap.add_argument("--port", type=int, default=9090, help="gRPC port of the recording (--web)")
    ap.add_argument("--web-port", type=int, default=9091, help="port of the web page (--web)")
    args = ap.parse_args()
    try:
        return replay(args.run, web=args.web, port=args.port, web_port=args.web_port)
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
