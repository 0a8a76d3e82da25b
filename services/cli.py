"""The ``padland`` command: ``up`` flies a sim landing, ``run X`` a service, ``eval`` measures."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path
from typing import NoReturn

SERVICES = ("router", "camera", "detector", "tracker", "controller", "gateway", "sim")
REPO_ROOT = Path(__file__).resolve().parents[1]


def default_compose_file() -> Path:
    """./docker-compose.yml if there is one, else the one beside this checkout's sources."""
    here = Path("docker-compose.yml")
    return here if here.is_file() else REPO_ROOT / "docker-compose.yml"


EXIT_BAD_INPUT = 2  # like argparse: the command line, a setting or an input file is wrong
MAX_SEED = 2**32 - 1  # numpy's seed range


def seed(text: str) -> int:
    """A sim seed in numpy's range (argparse type)."""
    value = int(text)  # argparse turns a ValueError into "invalid seed value"
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"{value} is outside 0..{MAX_SEED}")
    return value


def positive(text: str) -> float:
    """A finite number above zero (argparse type)."""
    value = float(text)
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"{text} is not a positive number")
    return value


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``padland up: error: ...``) and exit status 2."""

    def error(self, message: str) -> NoReturn:
        """Print one line and exit 2."""
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _up(args: argparse.Namespace) -> int:
    from services.assets import load_pad
    from services.launcher.compose import ComposeError
    from services.launcher.preflight import PreflightError
    from services.launcher.up import UpOptions, up
    from services.sim.scenario import SCENARIOS

    if args.pad is not None:
        try:
            load_pad(args.pad)
        except (OSError, ValueError) as exc:
            print(f"padland up: --pad: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    if args.scenario is not None and args.scenario not in SCENARIOS:
        print(f"padland up: --scenario: unknown scenario {args.scenario!r}; choose one of "
              f"{', '.join(SCENARIOS)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    opts = UpOptions(compose_file=args.compose, seed=args.seed, scenario=args.scenario,
                     pad=args.pad,
                     lockstep=not args.realtime, summary_path=args.summary,
                     profiles=set(args.profile), log_dir=args.log_dir,
                     max_sim_time_s=args.max_sim_time, timeout_s=args.timeout,
                     autopilot=args.autopilot, px4_launcher=args.px4_launcher,
                     pad_radius_m=args.pad_radius, secure=args.secure, join=args.join,
                     record_path=args.record, image_format=args.image_format,
                     out_dir=args.out, restart_budget=args.restart_budget,
                     hung_after_s=args.hung_after)
    try:
        return up(opts)
    except (ComposeError, PreflightError) as exc:
        print(f"padland up: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _secure(args: argparse.Namespace) -> int:
    from services.launcher.secure import FLIGHT_ROLES, ROLES, write_deployment
    from services.runtime.settings import check_endpoint

    try:
        endpoint = check_endpoint(args.endpoint)
    except ValueError as exc:
        print(f"padland secure: --endpoint: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    host = endpoint.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")
    if not endpoint.startswith("tls/"):
        print(f"padland secure: --endpoint {endpoint!r} must be tls/<host>:<port>",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    roles = args.role or list(FLIGHT_ROLES)
    unknown = sorted(set(roles) - set(ROLES))
    if unknown:
        print(f"padland secure: --role {', '.join(unknown)}: unknown (one of "
              f"{', '.join(ROLES)})", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.directory.exists() and any(args.directory.iterdir()):
        print(f"padland secure: {args.directory} is not empty; give a new directory",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    out = write_deployment(args.directory, endpoint, args.vehicle, roles,
                           hosts=sorted({host, "localhost", "127.0.0.1"}), days=args.days)
    print(f"wrote a CA, a key and certificate per role and zenoh-<role>.json5 for "
          f"{', '.join(['router', *roles, 'observer'])} to {out.directory}; give each machine "
          f"only the files of the roles it runs (PADLAND_ZENOH_CONFIG_FILE=zenoh-<role>.json5)")
    return 0


def _key_value(text: str) -> tuple[str, object]:
    """``KEY=VALUE``, VALUE read as YAML: ``wind.mean_mps=5``, ``pad.velocity_ne_mps=[0.3,0]``."""
    import yaml

    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key.strip(), yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: VALUE is not YAML ({exc})") from None


def _eval_landing(args: argparse.Namespace) -> int:
    from services.assets import DEFAULT_PAD_PATH, load_pad
    from services.eval.landing import EvalOptions, ScenarioError, TrialSpec, main, make_world

    if args.trials < 1 or args.jobs < 1 or args.through_services < 0:
        print("padland eval landing: --trials and --jobs must be >= 1, --through-services >= 0",
              file=sys.stderr)
        return 2
    try:  # bad input fails here, in one line, before any trial starts
        pad = load_pad(args.pad if args.pad is not None else DEFAULT_PAD_PATH)
        make_world(TrialSpec(args.scenario, tuple(args.set), seed=args.seed), pad)
    except (OSError, ValueError) as exc:  # ScenarioError is a ValueError
        what = "--scenario/--set: " if isinstance(exc, ScenarioError) else "--pad: "
        print(f"padland eval landing: {what}{exc}", file=sys.stderr)
        return 2
    opts = EvalOptions(controllers=args.controller or ["pid"], trials=args.trials,
                       seed=args.seed, scenario=args.scenario, overrides=tuple(args.set),
                       pad_path=str(args.pad) if args.pad else None, detector=args.detector,
                       method=args.method,
                       jobs=args.jobs, out_dir=args.out, through_services=args.through_services,
                       max_sim_time_s=args.max_sim_time, progress=not args.no_progress)
    return main(opts)


def _eval_vision(args: argparse.Namespace) -> int:
    from services.assets import DEFAULT_PAD_PATH
    from services.eval.vision import VisionOptions, evaluate

    try:
        evaluate(VisionOptions(pad=args.pad or DEFAULT_PAD_PATH, out_dir=args.out, quick=args.quick,
                               seed=args.seed, progress=not args.no_progress))
    except (OSError, ValueError) as exc:
        print(f"padland eval vision: {exc}", file=sys.stderr)
        return 2
    return 0


def _bench(args: argparse.Namespace) -> int:
    from services.assets import DEFAULT_PAD_PATH
    from services.eval.bench import BenchOptions, bench

    try:
        bench(BenchOptions(pad=args.pad or DEFAULT_PAD_PATH, out_dir=args.out, quick=args.quick,
                           compose_file=args.compose, progress=not args.no_progress,
                           scenario=args.scenario))
    except (OSError, ValueError) as exc:
        print(f"padland bench: {exc}", file=sys.stderr)
        return 2
    return 0


def _run(args: argparse.Namespace) -> int:
    module = importlib.import_module(f"services.{args.service}.__main__")
    sys.argv = [f"padland run {args.service}", *args.rest]
    return int(module.main() or 0)


def add_recorder_commands(sub: argparse._SubParsersAction) -> None:
    """``padland record|replay|plot|view`` (services/recorder), ``chaos|soak`` (launcher)."""
    from services.launcher import commands as launcher_commands
    from services.recorder import commands as recorder_commands

    recorder_commands.add_parsers(sub)
    launcher_commands.add_parsers(sub)


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    parser = _Parser(prog="padland", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p_up = sub.add_parser("up", help="run a complete simulated landing (every service locally)",
                          description="Start docker-compose.yml's services as local processes, "
                                      "follow the landing, stop them and print a summary. "
                                      "Exit 0 if the vehicle landed on the pad, 1 if not, 2 on "
                                      "bad input (options, settings, pad image, endpoints).")
    p_up.add_argument("--summary", type=Path, metavar="PATH", help="also write the summary JSON")
    p_up.add_argument("--seed", type=seed, default=1, help="sim seed: pad pose, start yaw, "
                                                          "ground texture (default 1)")
    p_up.add_argument("--scenario", metavar="NAME",
                      help="the sim's world: ideal, default, windy, low-light, occluded, moving, "
                           "far-start, elevated-pad (default: the sim's setting "
                           "PADLAND_SIM_SCENARIO)")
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
    p_up.add_argument("--secure", action="store_true",
                      help="mutual TLS with a throw-away certificate per service and access "
                           "control on the router (each key has one publisher)")
    p_up.add_argument("--join", action="store_true",
                      help="no router of its own: join the one at PADLAND_ZENOH_CONNECT (another "
                           "padland up's), e.g. for a second vehicle (PADLAND_VEHICLE=uav2)")
    p_up.add_argument("--pad-radius", type=positive, metavar="M",
                      help="landed_on_pad radius around the pad's centre (default: half the "
                           "pad's side)")
    p_up.add_argument("--max-sim-time", type=positive, default=240.0, metavar="S",
                      help="give up after this much sim time (default 240)")
    p_up.add_argument("--timeout", type=positive, default=600.0, metavar="S",
                      help="give up after this much wall time (default 600)")
    p_up.add_argument("--autopilot", choices=("stand-in", "px4-sih"), default="stand-in",
                      help="the sim's PX4 stand-in (default), or a real PX4 SITL with SIH "
                           "(the sim then only renders the camera; real time)")
    p_up.add_argument("--px4-launcher", type=Path, metavar="PATH",
                      default=Path(os.environ.get("PADLAND_PX4_SIH", "../shared/px4-sitl/px4-sih")),
                      help="PX4 SITL launcher with start N / stop N (default: $PADLAND_PX4_SIH "
                           "or ../shared/px4-sitl/px4-sih)")
    p_up.add_argument("--record", type=Path, metavar="FILE.mcap",
                      help="record every key's messages to this MCAP file (Foxglove opens it)")
    p_up.add_argument("--image-format", choices=("raw", "png", "jpeg"), default="raw",
                      help="frames in the recording (default raw: lossless, replays exactly)")
    p_up.add_argument("--out", type=Path, metavar="DIR",
                      help="write the run here: run.mcap, summary.json, plots (PNG), logs/")
    p_up.add_argument("--restart-budget", type=int, default=3, metavar="N",
                      help="restarts per service at most, for services whose compose restart: "
                           "policy allows them (default 3)")
    p_up.add_argument("--hung-after", type=float, default=10.0, metavar="S",
                      help="a service without a status for S wall seconds is hung: killed and "
                           "restarted per its policy (default 10)")
    p_up.set_defaults(func=_up)
    add_recorder_commands(sub)

    p_eval = sub.add_parser("eval", help="offline evaluations")
    eval_sub = p_eval.add_subparsers(dest="evaluation", required=True)
    p_land = eval_sub.add_parser(
        "landing", help="Monte-Carlo landings through the services' own cores, in-process",
        description="Fly many lockstep landings in one process per job, through the same cores "
                    "the services run (sim, detector, tracker, controller, gateway, PX4 "
                    "stand-in), and print the paper's tables. Exit 0 if every trial "
                    "succeeded, 1 if not, 2 on bad input.")
    p_land.add_argument("--controller", action="append", metavar="PRESET",
                        choices=_controller_presets(),
                        help="controller preset; repeat for several (default: pid, the "
                             "controller service's)")
    p_land.add_argument("--trials", type=int, default=20, help="trials (default 20)")
    p_land.add_argument("--seed", type=int, default=1,
                        help="seed of the first trial; trial i flies seed + i (default 1)")
    p_land.add_argument("--scenario", default="default",
                        help="the sim's world: ideal, default, windy, low-light, occluded, "
                             "moving, far-start, elevated-pad (default: default)")
    p_land.add_argument("--set", action="append", type=_key_value, default=[],
                        metavar="KEY=VALUE", help="scenario override, dotted key, YAML value "
                                                  "(e.g. wind.mean_mps=5; repeatable)")
    p_land.add_argument("--pad", type=Path, metavar="PATH",
                        help="pad image for the sim's texture and the detector's template")
    p_land.add_argument("--detector", default="auto",
                        choices=("feature", "direct", "global", "fiducial", "auto"),
                        help="detector backend (default auto, as the detector service)")
    p_land.add_argument("--method", default="sift", choices=("sift", "orb"),
                        help="keypoint method of the feature backend (default sift)")
    p_land.add_argument("--jobs", type=int, default=1, help="trials in parallel processes")
    p_land.add_argument("--out", type=Path, metavar="DIR",
                        help="write landing.json and plots of a representative trial here")
    p_land.add_argument("--through-services", type=int, default=0, metavar="K",
                        help="also fly the first K seeds through the real processes "
                             "(padland up) and compare")
    p_land.add_argument("--max-sim-time", type=float, default=120.0, metavar="S",
                        help="a trial not landed after this much sim time fails (default 120)")
    p_land.add_argument("--no-progress", action="store_true", help="no progress bar")
    p_land.set_defaults(func=_eval_landing)

    p_vision = eval_sub.add_parser(
        "vision", help="every detector backend and the original baseline on rendered frames",
        description="Render the pad with the sim's camera over heights, yaws, offsets, "
                    "lighting, blur and noise, plus pad-free frames and 3.5 m hover sequences; "
                    "run every detector backend and the original system's baseline; print the "
                    "tables. Exit 0, or 2 on bad input.")
    p_vision.add_argument("--pad", type=Path, metavar="PATH",
                          help="pad image (default: the project's pad)")
    p_vision.add_argument("--out", type=Path, metavar="DIR",
                          help="write vision.json and the plots here")
    p_vision.add_argument("--quick", action="store_true", help="a small grid (for tests)")
    p_vision.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    p_vision.add_argument("--no-progress", action="store_true", help="no progress bar")
    p_vision.set_defaults(func=_eval_vision)

    p_bench = sub.add_parser(
        "bench", help="detector speed vs the baseline, pipeline latency, sim speed, memory",
        description="Measure side by side in one run: detector ms/frame per backend and the "
                    "original baseline, frame-to-MAVLink latency per hop through the real "
                    "processes at 30 FPS in real time, lockstep sim speed and peak RSS per "
                    "service. Exit 0, or 2 on bad input.")
    p_bench.add_argument("--pad", type=Path, metavar="PATH",
                         help="pad image (default: the project's pad)")
    p_bench.add_argument("--out", type=Path, metavar="DIR", help="write bench.json here")
    p_bench.add_argument("--quick", action="store_true", help="short runs (for tests)")
    p_bench.add_argument("--scenario", metavar="NAME", help="the sim's world for the two "
                         "landings (default: the sim's setting, as padland up)")
    p_bench.add_argument("--compose", type=Path, default=default_compose_file(), metavar="FILE",
                         help="compose file (default: ./docker-compose.yml or the project's)")
    p_bench.add_argument("--no-progress", action="store_true", help="no progress bar")
    p_bench.set_defaults(func=_bench)

    p_sec = sub.add_parser("secure", help="make certificates and Zenoh configs for a secured "
                                          "deployment (drone + laptop)",
                           description="Write a certificate authority, one key and certificate "
                                       "per role and each role's Zenoh config (mutual TLS; the "
                                       "router's access control gives each key one publisher) "
                                       "to a new directory. Keep it out of version control.")
    p_sec.add_argument("directory", type=Path, help="new directory for keys and configs")
    p_sec.add_argument("--endpoint", default="tls/localhost:7447",
                       help="the router's TLS endpoint as the others reach it, e.g. "
                            "tls/192.168.1.10:7447 (default tls/localhost:7447)")
    p_sec.add_argument("--vehicle", default="uav1", help="vehicle id (default uav1)")
    p_sec.add_argument("--role", action="append", metavar="ROLE",
                       help="the services that will run (repeat; default: the flight set "
                            "camera, detector, tracker, controller, gateway)")
    p_sec.add_argument("--days", type=positive, default=365.0,
                       help="certificate validity in days (default 365)")
    p_sec.set_defaults(func=_secure)

    p_run = sub.add_parser("run", help="run one service in the foreground")
    p_run.add_argument("service", choices=SERVICES)
    p_run.add_argument("rest", nargs=argparse.REMAINDER, help="the service's own options "
                                                              "(--config FILE)")
    p_run.set_defaults(func=_run)
    return parser


def _controller_presets() -> tuple[str, ...]:
    from services.controller.presets import PRESETS

    return tuple(PRESETS)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``padland`` console script."""
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
