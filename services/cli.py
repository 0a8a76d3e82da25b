"""The ``padland`` command: ``padland up`` runs a simulated landing, ``padland run X`` a service."""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

SERVICES = ("router", "camera", "detector", "tracker", "controller", "gateway", "sim")
REPO_ROOT = Path(__file__).resolve().parents[1]


def default_compose_file() -> Path:
    """./docker-compose.yml if there is one, else the one beside this checkout's sources."""
    here = Path("docker-compose.yml")
    return here if here.is_file() else REPO_ROOT / "docker-compose.yml"


def _up(args: argparse.Namespace) -> int:
    from services.assets import load_pad
    from services.launcher.compose import ComposeError
    from services.launcher.up import UpOptions, up

    if args.pad is not None:
        try:
            load_pad(args.pad)
        except (OSError, ValueError) as exc:
            print(f"padland up: --pad: {exc}", file=sys.stderr)
            return 2
    opts = UpOptions(compose_file=args.compose, seed=args.seed, pad=args.pad,
                     lockstep=not args.realtime, summary_path=args.summary,
                     profiles=set(args.profile), log_dir=args.log_dir,
                     max_sim_time_s=args.max_sim_time, timeout_s=args.timeout)
    try:
        return up(opts)
    except ComposeError as exc:
        print(f"padland up: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    module = importlib.import_module(f"services.{args.service}.__main__")
    sys.argv = [f"padland run {args.service}", *args.rest]
    return int(module.main() or 0)


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    parser = argparse.ArgumentParser(prog="padland", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p_up = sub.add_parser("up", help="run a complete simulated landing (every service locally)",
                          description="Start docker-compose.yml's services as local processes, "
                                      "follow the landing, stop them and print a summary. "
                                      "Exit 0 if the vehicle landed, 1 if not, 2 on bad input.")
    p_up.add_argument("--summary", type=Path, metavar="PATH", help="also write the summary JSON")
    p_up.add_argument("--seed", type=int, default=1, help="sim seed: pad pose, start yaw, "
                                                          "ground texture (default 1)")
    p_up.add_argument("--pad", type=Path, metavar="PATH",
                      help="pad image for the sim's texture and the detector's template")
    mode = p_up.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", default=True,
                      help="advance the sim only when the pipeline answered (default)")
    mode.add_argument("--realtime", action="store_true", help="run the sim in real time")
    p_up.add_argument("--compose", type=Path, default=default_compose_file(), metavar="FILE",
                      help="compose file (default: ./docker-compose.yml or the project's)")
    p_up.add_argument("--profile", action="append", default=[], metavar="NAME",
                      help="also start services of this compose profile")
    p_up.add_argument("--log-dir", type=Path, metavar="DIR",
                      help="service logs (default: padland-runs/<time>)")
    p_up.add_argument("--max-sim-time", type=float, default=240.0, metavar="S",
                      help="give up after this much sim time (default 240)")
    p_up.add_argument("--timeout", type=float, default=600.0, metavar="S",
                      help="give up after this much wall time (default 600)")
    p_up.set_defaults(func=_up)

    p_run = sub.add_parser("run", help="run one service in the foreground")
    p_run.add_argument("service", choices=SERVICES)
    p_run.add_argument("rest", nargs=argparse.REMAINDER, help="the service's own options "
                                                              "(--config FILE)")
    p_run.set_defaults(func=_run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``padland`` console script."""
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
