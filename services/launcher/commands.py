"""The ``chaos`` and ``soak`` subcommands of ``padland`` (exit 0 pass, 1 fail, 2 bad input)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

EXIT_BAD_INPUT = 2
SOAK_MAX_GROWTH = 0.10  # the limit: no service's RSS grows more than 10 % after warm-up


def _compose() -> Path:
    from services.cli import default_compose_file

    return default_compose_file()


def _chaos(args: argparse.Namespace) -> int:
    from services.launcher.chaos import chaos
    from services.launcher.compose import ComposeError

    if args.trials < 1:
        print("padland chaos: --trials must be >= 1", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        report = chaos(args.trials, args.seed, args.out, args.compose or _compose(),
                       args.hung_after)
    except ComposeError as exc:
        print(f"padland chaos: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    ok = report["blind_descents"] == 0 and report["landed_on_pad"] >= 0.95 * args.trials
    return 0 if ok else 1


def _soak(args: argparse.Namespace) -> int:
    from services.launcher.compose import ComposeError
    from services.launcher.soak import soak
    from services.recorder.mcap_file import RecordingError, frame_topics

    try:
        if not frame_topics(args.recording):
            raise RecordingError(f"{args.recording}: no camera frames")
        report = soak(args.compose or _compose(), args.recording, args.minutes, args.out,
                      args.fps)
    except (ComposeError, RecordingError, RuntimeError) as exc:
        print(f"padland soak: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT if not isinstance(exc, RuntimeError) else 1
    growth = [s["rss_growth"] for s in report["services"].values() if s["rss_growth"] is not None]
    return 0 if growth and max(growth) <= SOAK_MAX_GROWTH else 1


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``chaos`` and ``soak`` to ``padland``'s parser."""
    p = sub.add_parser("chaos", help="landings with services killed/frozen at random moments",
                       description="Run N landings; kill (SIGKILL) and freeze (SIGSTOP/SIGCONT) "
                                   "random restartable services at random moments of the "
                                   "approach. Report: landed on the pad, blind descents (must "
                                   "be 0), worst touchdown error, restarts. Exit 0 if no blind "
                                   "descent and >= 95 %% on the pad.")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--seed", type=int, default=1, help="seeds the faults and the landings")
    p.add_argument("--out", type=Path, default=Path("padland-chaos"), metavar="DIR")
    p.add_argument("--hung-after", type=float, default=3.0, metavar="S",
                   help="the launcher's hang limit during chaos (default 3)")
    p.add_argument("--compose", type=Path, default=None, metavar="FILE")
    p.set_defaults(func=_chaos)

    p = sub.add_parser("soak", help="the pipeline for M minutes: RSS and CPU per service",
                       description="Replay a recording in a loop in real time through router, "
                                   "detector, tracker and controller; sample RSS and CPU per "
                                   "service; write soak.json and soak.png. Exit 0 if no RSS "
                                   "grew more than 10 %% after the warm-up.")
    p.add_argument("recording", type=Path, metavar="FILE.mcap",
                   help="a recording (padland up --record FILE.mcap) to loop")
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--out", type=Path, default=Path("padland-soak"), metavar="DIR")
    p.add_argument("--compose", type=Path, default=None, metavar="FILE")
    p.set_defaults(func=_soak)
