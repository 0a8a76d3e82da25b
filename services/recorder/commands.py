"""The ``record``, ``replay``, ``plot`` and ``view`` subcommands of ``padland``.

Each joins the bus the way every service does (``PADLAND_VEHICLE``, ``PADLAND_ZENOH_*``, a
``--config`` YAML's ``bus:`` section). Exit status: 0 done, 1 incomplete (replay: frames the
detector never answered), 2 bad input (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

from services.runtime import BusSettings

EXIT_BAD_INPUT = 2
LOOP_GAP_NS = 50_000_000  # [ns] between the last frame of a pass and the first of the next


class ReplayTime:
    """The replay's own time: the stamp of the item it publishes now, in a bus clock's shape."""

    ticked = True  # the clock source: its time is the time

    def __init__(self) -> None:
        self.ns = 0

    def now_ns(self) -> int:
        """The current item's stamp [ns]."""
        return self.ns

    def close(self) -> None:
        """Nothing to release."""


def _coefficients(text: str) -> tuple[float, ...]:
    """``K1,K2,P1,P2[,K3[,K4,K5,K6]]`` -> a tuple (argparse type)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not numbers: {text!r}") from None
    if len(values) not in (4, 5, 8):
        raise argparse.ArgumentTypeError(f"4, 5 or 8 coefficients (OpenCV order), got "
                                         f"{len(values)}")
    return values


def _fail(command: str, message: object) -> int:
    print(f"padland {command}: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _bus(command: str) -> tuple[BusSettings, threading.Event]:
    from services.runtime import load_settings, start_logging, stop_on_signals

    settings = load_settings(BusSettings)
    start_logging(command, settings.log_level)
    return settings, stop_on_signals()


def _record(args: argparse.Namespace) -> int:
    import zenoh

    from services.recorder.record import Recorder
    from services.runtime import zenoh_config

    settings, stop = _bus("record")
    with zenoh.open(zenoh_config(settings)) as session:
        try:
            recorder = Recorder(session, settings.vehicle, args.file, args.image_format)
        except OSError as exc:
            return _fail("record", exc)
        with recorder:
            print(f"recording {settings.vehicle} to {args.file} (Ctrl-C to stop)", flush=True)
            stop.wait(args.duration)
        counts = recorder.counts
    print(f"{sum(counts.values())} messages on {len(counts)} channels in {args.file}")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from services.recorder.mcap_file import RecordingError
    from services.recorder.plots import plot_recording

    if not args.file.is_file():
        return _fail("plot", f"{args.file}: no such file")
    try:
        paths = plot_recording(args.file, args.out or args.file.parent)
    except RecordingError as exc:
        return _fail("plot", exc)
    for path in paths:
        print(path)
    return 0


def _replay(args: argparse.Namespace) -> int:
    import zenoh

    from services.camera.sources import SourceError
    from services.recorder.mcap_file import RecordingError
    from services.recorder.replay import (
        ReplayItem,
        image_items,
        looped,
        mcap_items,
        replay,
        wait_for_service,
    )
    from services.runtime import Bus, zenoh_config

    settings, stop = _bus("replay")
    if args.pace == "detector":
        # Each frame is awaited, so a publisher that blocks costs nothing, while a frame dropped
        # on a full queue (the fresh link's first 0.9 MB frame, now and then) costs the answer
        # timeout and a gap in the re-run.
        settings = settings.model_copy(update={"zenoh_congestion_control": "block"})
    log = logging.getLogger("padland.replay")
    source = args.source
    is_mcap = source.endswith(".mcap")
    if is_mcap and not Path(source).is_file():
        return _fail("replay", f"{source}: no such file")
    def make() -> Iterator[ReplayItem]:
        if is_mcap:
            return mcap_items(Path(source), settings.vehicle, args.telemetry, args.start,
                              args.duration)
        return image_items(source, settings.vehicle, args.rate_hz, args.hfov_rad,
                           args.distortion)

    try:
        items = looped(make, LOOP_GAP_NS) if args.loop else make()
        with zenoh.open(zenoh_config(settings)) as session:
            if args.pace == "detector" and not wait_for_service(
                    session, settings.vehicle, "detector", args.wait_detector, stop):
                return _fail("replay", f"no detector alive on {settings.vehicle} after "
                                       f"{args.wait_detector:.0f} s (start one: padland run "
                                       "detector)")
            # The replay is the clock source, like the sim: its bus judges the answers it
            # receives (observations stamped with recorded time) by the recorded time.
            stamps = ReplayTime()
            with Bus(session, settings, "replay", stop, clock=stamps) as bus:
                result = replay(bus, items, args.pace, args.speed, not args.no_clock,
                                stamps=stamps)
    except (RecordingError, SourceError) as exc:
        return _fail("replay", exc)
    log.info("replay done: %s", result)
    print(f"replayed {result.frames} frames, {result.telemetry} telemetry messages"
          + (f"; {result.answered} answered by the detector, {result.unanswered} not"
             if args.pace == "detector" else ""))
    return 1 if result.unanswered else 0


def _view(args: argparse.Namespace) -> int:
    import zenoh

    from services.recorder.view import serve
    from services.runtime import zenoh_config

    settings, stop = _bus("view")
    with zenoh.open(zenoh_config(settings)) as session:
        try:
            return serve(session, settings.vehicle, args.host, args.port, args.image_format,
                         stop, threading.Event())
        except OSError as exc:
            return _fail("view", exc)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add the subcommands to ``padland``'s parser."""
    image_formats = ("raw", "png", "jpeg")
    p = sub.add_parser("record", help="record every key of the bus to an MCAP file",
                       description="Record every message of padland/<vehicle>/** to MCAP "
                                   "(Foxglove opens it) until Ctrl-C/SIGTERM or --duration.")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--image-format", choices=image_formats, default="raw",
                   help="frames as raw (lossless, default), png (lossless) or jpeg")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S wall seconds")
    p.set_defaults(func=_record)

    p = sub.add_parser("replay", help="publish recorded frames in place of the camera/sim",
                       description="Publish the frames of a recording (FILE.mcap), a video file "
                                   "or an image folder on the bus, so the detector, tracker "
                                   "and controller run on them with any settings.")
    p.add_argument("source", metavar="SOURCE", help="FILE.mcap, a video file or an image folder")
    p.add_argument("--pace", choices=("recorded", "detector"), default="recorded",
                   help="recorded rate (default) or as fast as the detector answers")
    p.add_argument("--speed", type=float, default=1.0, help="rate multiplier (pace=recorded)")
    p.add_argument("--telemetry", action="store_true",
                   help="also publish the recorded telemetry (in place of the gateway)")
    p.add_argument("--start", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds (from the first frame's stamp)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="replay only S seconds")
    p.add_argument("--loop", action="store_true",
                   help="start again at the end, stamps running on (soak tests)")
    p.add_argument("--no-clock", action="store_true",
                   help="do not tick sim/clock with the recorded stamps")
    p.add_argument("--rate-hz", type=float, default=None,
                   help="frame rate of a video/folder (default: the file's, 10 for a folder)")
    p.add_argument("--hfov-rad", type=float, default=2.0,
                   help="horizontal field of view of a video/folder's camera (default 2.0)")
    p.add_argument("--distortion", type=_coefficients, default=(), metavar="K1,K2,P1,P2[,K3]",
                   help="lens distortion of a video/folder's camera, OpenCV's coefficients "
                        "(default none)")
    p.add_argument("--wait-detector", type=float, default=60.0, metavar="S",
                   help="pace=detector: wait this long for a detector (default 60)")
    p.set_defaults(func=_replay)

    p = sub.add_parser("plot", help="write a run's PNGs from its recording")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--out", type=Path, metavar="DIR", help="default: beside the recording")
    p.set_defaults(func=_plot)

    p = sub.add_parser("view", help="serve the live bus to Foxglove (WebSocket)",
                       description="Serve the live bus to Foxglove over the Foxglove SDK's "
                                   "WebSocket server, with the channels of a recording. Open "
                                   "ws://HOST:PORT in Foxglove.")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8765)
    p.add_argument("--image-format", choices=image_formats, default="jpeg",
                   help="frames as jpeg (default: light on the link), png or raw")
    p.set_defaults(func=_view)
