"""What every service's ``__main__`` needs: arguments, settings, logging, signals.

A service's ``__main__.py`` does, in order: load settings, start logging, log the settings once
(all three: :func:`start_service`), ``with zenoh.open(conf) as session:``, then
``run(session, ...)``.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import logging
import os
import signal
import socket
import sys
import threading
from collections.abc import Mapping
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from services.runtime.settings import (
    CONFIG_ENV,
    BusSettings,
    ConfigFileError,
    describe_invalid,
)

S = TypeVar("S", bound=BaseModel)

EXIT_CONFIG_ERROR = 2  # like argparse: the command line or configuration is wrong
LAUNCHER_PID_ENV = "PADLAND_LAUNCHER_PID"  # set by `padland up` for the services it starts
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
PARENT_POLL_S = 1.0  # [s] where prctl is missing: how often to look for the launcher
# [s] from the stop request to a forced exit: the launcher's SIGTERM-to-SIGKILL time. A service
# whose shutdown hangs is then killed by the kernel even when no launcher is left to send SIGKILL.
STOP_GRACE_S = 10


def parse_args(service: str, argv: list[str] | None = None) -> argparse.Namespace:
    """Parse a service's command line (``--config FILE``); sets ``PADLAND_CONFIG`` from it."""
    parser = argparse.ArgumentParser(prog=f"padland run {service}",
                                     description=f"Run the padland {service} service.")
    parser.add_argument("--config", metavar="FILE",
                        help=f"YAML configuration file (default: ${CONFIG_ENV})")
    args = parser.parse_args(argv)
    if args.config:
        os.environ[CONFIG_ENV] = args.config
    return args


def load_settings(cls: type[S]) -> S:
    """Build a settings object from defaults, YAML and environment.

    Exits with status 2 and a readable message naming each bad value if validation fails.
    """
    try:
        return cls()
    except ValidationError as exc:
        print(describe_invalid(cls.__name__, exc), file=sys.stderr)
        raise SystemExit(EXIT_CONFIG_ERROR) from None
    except ConfigFileError as exc:
        print(f"configuration error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_CONFIG_ERROR) from None


def start_logging(service: str, level: str) -> logging.Logger:
    """Log to stderr with the service name on every line; returns the service's logger."""
    logging.basicConfig(level=level, stream=sys.stderr,
                        format=f"%(asctime)s {service} %(levelname)s %(name)s: %(message)s")
    return logging.getLogger(f"padland.{service}")


def log_settings(log: logging.Logger, *settings: BaseModel) -> None:
    """Log the effective configuration once, as JSON, one line per settings object."""
    for s in settings:
        log.info("%s %s", type(s).__name__, json.dumps(s.model_dump(mode="json")))


def unknown_env(settings_cls: type[BaseModel], environ: Mapping[str, str]) -> list[str]:
    """Variables under the settings' env prefix that name none of its fields (sorted).

    pydantic-settings ignores them; a misspelt or retired setting would then change nothing
    without a word (``PADLAND_SIM_CAMERA_RATE_HZ`` went on being set for a session after the
    camera's rate moved into the scenario).
    """
    prefix = str(settings_cls.model_config.get("env_prefix", "")).upper()
    if not prefix:
        return []
    known = {prefix + name.upper() for name in settings_cls.model_fields}
    return sorted(k for k in environ if k.upper().startswith(prefix)
                  and k.upper().split("__")[0] not in known)


def start_service(service: str, settings_cls: type[S], argv: list[str] | None = None
                  ) -> tuple[S, BusSettings, logging.Logger, threading.Event]:
    """The common start of every ``__main__``, in order.

    Parse ``--config``, load the service's and the bus settings (exit 2 if invalid), start
    logging, log the effective settings once, and install the SIGINT/SIGTERM stop event.

    Returns:
        (service settings, bus settings, the service's logger, the stop event).
    """
    parse_args(service, argv)
    settings = load_settings(settings_cls)
    bus_settings = load_settings(BusSettings)
    log = start_logging(service, bus_settings.log_level)
    for name in unknown_env(settings_cls, os.environ):
        log.warning("%s is not a %s setting: ignored", name, settings_cls.__name__)
    log_settings(log, bus_settings, settings)
    return settings, bus_settings, log, stop_on_signals()


def stop_on_signals(grace_s: int = STOP_GRACE_S) -> threading.Event:
    """An event set by SIGINT or SIGTERM (or the launcher's end); a second signal exits at once.

    A service started by ``padland up`` also stops when the launcher is gone
    (:func:`stop_with_launcher`), however the launcher ended. Once stopping, the process has
    ``grace_s`` to exit: then ``alarm(2)``'s SIGALRM, left at its default action, ends it in the
    kernel, whatever Python or a native library is doing (interpreter finalisation included).

    The signals are taken from Python's wakeup fd by a thread of their own, not by a Python
    handler: the kernel may deliver a process's signal to any thread, here often one of Zenoh's,
    and a Python handler runs only when the main thread next executes bytecode. A main thread
    blocked in ``stop.wait()`` then never ran it: a router whose launcher was SIGKILLed (the
    kernel's PR_SET_PDEATHSIG SIGTERM) stayed up, in CI and once here under load.
    """
    stop = threading.Event()
    receiver, sender = socket.socketpair()
    sender.setblocking(False)
    # A Python-level handler must be installed for the C handler to write to the wakeup fd;
    # it does nothing itself (the thread below acts, whichever thread the kernel picked).
    signal.signal(signal.SIGINT, _ignore)
    signal.signal(signal.SIGTERM, _ignore)
    signal.set_wakeup_fd(sender.fileno(), warn_on_full_buffer=False)
    signal.signal(signal.SIGALRM, signal.SIG_DFL)

    def watch(_sender: socket.socket) -> None:  # holds the sender open as long as it runs
        seen = 0
        while data := receiver.recv(64):
            for signum in data:
                if signum not in (signal.SIGINT, signal.SIGTERM):
                    continue
                seen += 1
                if seen > 1:
                    os._exit(128 + signum)  # the second: at once, as a shell's Ctrl-C twice
                exit_within(grace_s)
                stop.set()

    threading.Thread(target=watch, args=(sender,), daemon=True, name="signals").start()
    stop_with_launcher(stop, grace_s)
    return stop


def _ignore(_signum: int, _frame: object) -> None:
    """The Python-level handler of SIGINT/SIGTERM: the signals thread acts on them."""


def exit_within(grace_s: int) -> None:
    """Have the kernel end this process (SIGALRM) ``grace_s`` seconds from now, if still alive."""
    if hasattr(signal, "alarm"):  # POSIX
        signal.alarm(max(1, grace_s))


def stop_with_launcher(stop: threading.Event, grace_s: int = STOP_GRACE_S) -> None:
    """Stop this service when the launcher named by ``PADLAND_LAUNCHER_PID`` ends.

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` has the kernel send SIGTERM when the parent dies,
    even by SIGKILL; elsewhere a daemon thread polls the parent pid. A launcher already gone
    before this ran (the parent pid changed) sets ``stop`` at once. Without the variable (a
    service started by hand, by compose or systemd) nothing is armed.
    """
    launcher = os.environ.get(LAUNCHER_PID_ENV, "")
    if not launcher.isdigit():
        return
    launcher_pid = int(launcher)
    armed = False
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        armed = libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0
    if os.getppid() != launcher_pid:  # gone before the kernel could be told
        exit_within(grace_s)
        stop.set()
        return
    if not armed:
        def watch() -> None:
            while not stop.wait(PARENT_POLL_S):
                if os.getppid() != launcher_pid:
                    exit_within(grace_s)
                    stop.set()
        threading.Thread(target=watch, daemon=True, name="launcher-watch").start()
