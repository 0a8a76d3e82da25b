"""PX4 SIH's own precision land on perfect LANDING_TARGETs, to tell PX4's error from padland's.

No camera, no padland service: this takes off PX4 SIH (``../shared/px4-sitl/px4-sih``, or
``--launcher``), starts AUTO.PRECLAND (COMMAND_LONG 23) and sends LANDING_TARGET at ~20 Hz as the
gateway does with a perfect detector: the pad's true offset from SIH's true state
(HIL_STATE_QUATERNION on UDP 19410+N) in the body frame, turned to north/east with PX4's yaw and
added to PX4's LOCAL_POSITION_NED, z from the rangefinder; none below ``--lost-below`` (where
the camera's pad overfills the view). It prints the true touchdown error. docs/px4.md, "PX4
SIH's estimator".

    python3 tools/px4_sih_precland_truth.py                      # PX4's EKF2 defaults
    python3 tools/px4_sih_precland_truth.py --param EKF2_ACC_NOISE=1.0 --param EKF2_GYR_NOISE=0.1
    python3 tools/px4_sih_precland_truth.py --jump 0.5 -v        # does PX4 follow a moved target?
    python3 tools/px4_sih_precland_truth.py --param IMU_GYRO_RATEMAX=1000 \
        --param IMU_INTEG_RATE=1000 --lead 1.05 --log run.csv    # the gateway's lead, logged

``--lead``, ``--ev-vel`` and ``--ev-pos`` are the experiments of docs/px4.md's session-12 entry:
a target moved by PX4's (true) velocity-estimate error, and SIH's true velocity or pad-relative
position given to EKF2 as external vision.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import subprocess
import sys
import time
from pathlib import Path

from pymavlink import mavutil

EARTH_RADIUS_M = 6378137.0
DEFAULT_LAUNCHER = Path(__file__).resolve().parents[1].parent / "shared/px4-sitl/px4-sih"
JUMP_BELOW_M = 2.2  # [m] the height at which --jump moves the target


def quat_yaw(q: list[float]) -> float:
    """Yaw of a (w, x, y, z) quaternion [rad]."""
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class Px4Sih:
    """One PX4 SIH instance: its offboard link (14540+N) and its true state (19410+N)."""

    def __init__(self, instance: int) -> None:
        self.sys = instance + 1
        self.link = mavutil.mavlink_connection(f"udpin:0.0.0.0:{14540 + instance}",
                                               source_system=250)
        self.truth_link = mavutil.mavlink_connection(f"udpin:0.0.0.0:{19410 + instance}",
                                                     source_system=251)
        self.est: dict[str, float | tuple] = {}
        self.truth: dict[str, float] = {}

    def pump(self, duration_s: float) -> None:
        """Read both links for ``duration_s`` of wall time."""
        end = time.time() + duration_s
        while True:
            for link in (self.link, self.truth_link):
                while (msg := link.recv_match(blocking=False)) is not None:
                    self._take(msg)
            if time.time() >= end:
                return
            time.sleep(0.003)

    def _take(self, msg) -> None:
        t = msg.get_type()
        e, tr = self.est, self.truth
        if t == "LOCAL_POSITION_NED":
            e["pos"], e["ms"] = (msg.x, msg.y, msg.z), msg.time_boot_ms
            e["vel"] = (msg.vx, msg.vy, msg.vz)
        elif t == "EXTENDED_SYS_STATE":
            e["landed"] = msg.landed_state
        elif t == "ATTITUDE":
            e["yaw"] = msg.yaw
        elif t == "POSITION_TARGET_LOCAL_NED":
            e["sp"], e["sp_vel"] = (msg.x, msg.y), (msg.vx, msg.vy)
        elif t == "DISTANCE_SENSOR":
            e["range"] = msg.current_distance / 100
        elif t == "GLOBAL_POSITION_INT":
            e["amsl"] = msg.alt / 1000
        elif t == "HEARTBEAT" and msg.get_srcSystem() == self.sys:
            e["armed"] = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif t == "HIL_STATE_QUATERNION":
            lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
            tr.setdefault("lat0", lat)
            tr.setdefault("lon0", lon)
            tr["n"] = math.radians(lat - tr["lat0"]) * EARTH_RADIUS_M
            tr["e"] = (math.radians(lon - tr["lon0"]) * EARTH_RADIUS_M
                       * math.cos(math.radians(tr["lat0"])))
            tr["yaw"] = quat_yaw(msg.attitude_quaternion)
            tr["vel"] = (msg.vx / 100, msg.vy / 100, msg.vz / 100)
            tr["q"] = tuple(msg.attitude_quaternion)

    def command(self, cmd: int, *params: float) -> None:
        """COMMAND_LONG ``cmd`` with up to 7 params (the rest 0)."""
        p = (list(params) + [0.0] * 7)[:7]
        self.link.mav.command_long_send(self.sys, 1, cmd, 0, *p)


def fly(px4: Px4Sih, pad_offset: tuple[float, float], jump_m: float, lost_below_m: float,
        verbose: bool, log=None, ev_vel_sigma: float = 0.0, ev_pos_sigma: float = 0.0,
        lead_s: float = 0.0, lead_tau_s: float = 0.1) -> float:
    """Take off, precision-land on the pad; the true touchdown error [m]."""
    px4.pump(3)
    px4.link.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                0, 0, 0)
    for _ in range(30):  # PX4 refuses arming until its estimator settles (1-4 s)
        px4.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        px4.pump(0.5)
        if px4.est.get("armed"):
            break
    else:
        raise RuntimeError("PX4 did not arm")
    e, tr = px4.est, px4.truth
    pad = (tr["n"] + pad_offset[0], tr["e"] + pad_offset[1])
    nan = float("nan")
    px4.command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, e["amsl"] + 3.5)
    end = time.time() + 20
    while time.time() < end and e.get("range", 0) < 3.3:
        px4.pump(0.2)
    if e.get("range", 0) < 3.0:
        raise RuntimeError(f"no takeoff (rangefinder {e.get('range')})")
    px4.pump(2)
    px4.command(23)  # PX4's NAV_PRECLAND: AUTO.PRECLAND
    t0, last_print, extra_n = time.time(), 0.0, 0.0
    bias, last_t = [0.0, 0.0], time.time()
    while time.time() - t0 < 60 and e.get("armed"):
        px4.pump(0.05)
        dn, de = pad[0] - tr["n"], pad[1] - tr["e"]
        ct, st = math.cos(tr["yaw"]), math.sin(tr["yaw"])
        fwd, right = ct * dn + st * de, -st * dn + ct * de  # the camera's (true) body offset
        ce, se = math.cos(e["yaw"]), math.sin(e["yaw"])  # turned back with PX4's yaw
        height = e.get("range", 0.0)
        if jump_m and not extra_n and height < JUMP_BELOW_M:
            extra_n = jump_m
            print(f"  target moved {jump_m} m north at {height:.2f} m")
        tn = e["pos"][0] + ce * fwd - se * right + extra_n
        te = e["pos"][1] + se * fwd + ce * right
        if lead_s:  # PX4's velocity-estimate error, low-passed, turned into a target lead
            now = time.time()
            g, last_t = min((now - last_t) / lead_tau_s, 1.0), now
            for i in (0, 1):
                bias[i] += g * (e["vel"][i] - tr["vel"][i] - bias[i])
            tn, te = tn + lead_s * bias[0], te + lead_s * bias[1]
        if lost_below_m < height < 100:
            px4.link.mav.landing_target_send(
                e["ms"] * 1000, 0, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 0, 0, 0, 0, 0, tn, te,
                e["pos"][2] + height, [1, 0, 0, 0],
                mavutil.mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1)
        if ev_vel_sigma and lost_below_m < height < 100:
            # the true velocity in the body frame (FRD), as a camera tracking the pad would give it
            w, x, y, z = tr["q"]
            vn, ve, vd = tr["vel"]
            r = ((1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)),
                 (2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)),
                 (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)))
            vb = [r[i][0] * vn + r[i][1] * ve + r[i][2] * vd + random.gauss(0, ev_vel_sigma)
                  for i in range(3)]
            cov = [nan] * 21
            cov[0] = cov[6] = cov[11] = ev_vel_sigma ** 2
            px4.link.mav.odometry_send(
                e["ms"] * 1000, mavutil.mavlink.MAV_FRAME_LOCAL_FRD,
                mavutil.mavlink.MAV_FRAME_BODY_FRD, nan, nan, nan, [nan, nan, nan, nan],
                vb[0], vb[1], vb[2], nan, nan, nan,
                [nan] * 21, cov, 0, mavutil.mavlink.MAV_ESTIMATOR_TYPE_VISION, 0)
        if ev_pos_sigma and lost_below_m < height < 100:
            # the vehicle in a frame at the pad, north-aligned with PX4's yaw: minus the offset
            cov = [nan] * 21
            cov[0] = cov[6] = cov[11] = ev_pos_sigma ** 2
            px4.link.mav.odometry_send(
                e["ms"] * 1000, mavutil.mavlink.MAV_FRAME_LOCAL_NED,
                mavutil.mavlink.MAV_FRAME_BODY_FRD,
                e["pos"][0] - tn + random.gauss(0, ev_pos_sigma),
                e["pos"][1] - te + random.gauss(0, ev_pos_sigma), -height, [nan, nan, nan, nan],
                nan, nan, nan, nan, nan, nan, cov, [nan] * 21, 0,
                mavutil.mavlink.MAV_ESTIMATOR_TYPE_VISION, 0)
        if log is not None:
            sp, spv = e.get("sp", (nan, nan)), e.get("sp_vel", (nan, nan))
            log.write(",".join(f"{v:.4f}" for v in (
                time.time() - t0, height, tr["n"] - pad[0], tr["e"] - pad[1],
                e["pos"][0] - tr["n"], e["pos"][1] - tr["e"], tn - e["pos"][0], te - e["pos"][1],
                sp[0] - e["pos"][0], sp[1] - e["pos"][1], spv[0], spv[1], e["vel"][0], e["vel"][1],
                tr["vel"][0], tr["vel"][1], e.get("landed", 0))) + "\n")
        if verbose and time.time() - last_print > (0.5 if height > 1.2 else 0.15):
            last_print = time.time()
            sp = e.get("sp", (nan, nan))
            print(f"  t {time.time() - t0:5.1f} s  h {height:5.2f} m  true error "
                  f"({-dn:+.3f}, {-de:+.3f}) m  PX4 setpoint - position "
                  f"({sp[0] - e['pos'][0]:+.3f}, {sp[1] - e['pos'][1]:+.3f}) m  yaw error "
                  f"{math.degrees(e['yaw'] - tr['yaw']):+5.1f} deg  v est-true "
                  f"({e['vel'][0] - tr['vel'][0]:+.2f}, {e['vel'][1] - tr['vel'][1]:+.2f}) "
                  f"v ({tr['vel'][0]:+.2f}, {tr['vel'][1]:+.2f}, {tr['vel'][2]:+.2f}) "
                  f"landed {e.get('landed')}")
    px4.pump(1)
    return math.hypot(tr["n"] - pad[0], tr["e"] - pad[1])


def main(argv: list[str] | None = None) -> int:
    """Fly once; 0 when it landed, 1 when PX4 failed to start, arm or take off."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--launcher", type=Path, default=Path(os.environ.get(
        "PADLAND_PX4_SIH", DEFAULT_LAUNCHER)))
    ap.add_argument("--instance", type=int, default=5)
    ap.add_argument("--pad-offset", type=float, nargs=2, default=(0.3, -0.2), metavar=("N", "E"),
                    help="the pad from the takeoff point [m] (default 0.3 -0.2)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="a PX4 parameter (PX4_PARAM_NAME for the launcher); repeatable")
    ap.add_argument("--jump", type=float, default=0.0, metavar="M",
                    help=f"move the target M north once below {JUMP_BELOW_M} m")
    ap.add_argument("--lost-below", type=float, default=0.17, metavar="M",
                    help="no target below this height [m] (default 0.17)")
    ap.add_argument("--ev-vel", type=float, default=0.0, metavar="SIGMA",
                    help="also send ODOMETRY: the true body-frame velocity plus noise SIGMA [m/s] "
                         "(needs --param EKF2_EV_CTRL=4)")
    ap.add_argument("--ev-pos", type=float, default=0.0, metavar="SIGMA",
                    help="also send ODOMETRY: the vehicle's position from the pad plus noise SIGMA "
                         "[m] (needs --param EKF2_EV_CTRL=1)")
    ap.add_argument("--lead", type=float, default=0.0, metavar="S",
                    help="move the target by S times PX4's velocity-estimate error (true one)")
    ap.add_argument("-v", "--verbose", action="store_true")
    ap.add_argument("--log", type=Path, metavar="CSV",
                    help="write one row per 50 ms: the true error, PX4's estimate error, target, "
                         "setpoint and velocities (header in the file)")
    args = ap.parse_args(argv)
    env = {**os.environ, "PX4_CLEAN": "1"}
    for kv in args.param:
        name, _, value = kv.partition("=")
        env[f"PX4_PARAM_{name}"] = value
    launcher, n = str(args.launcher), str(args.instance)
    subprocess.run([launcher, "stop", n], capture_output=True)
    px4 = Px4Sih(args.instance)
    try:
        start = subprocess.run([launcher, "start", n], env=env, capture_output=True, text=True)
        if start.returncode:
            print(start.stdout + start.stderr, file=sys.stderr)
            return 1
        log = None
        if args.log:
            log = args.log.open("w")
            log.write("t,h,err_n,err_e,est_err_n,est_err_e,target_rel_n,target_rel_e,sp_rel_n,"
                      "sp_rel_e,sp_vn,sp_ve,est_vn,est_ve,true_vn,true_ve,landed_state\n")
        err = fly(px4, tuple(args.pad_offset), args.jump, args.lost_below, args.verbose, log,
                  args.ev_vel, args.ev_pos, args.lead)
        yaw_err = math.degrees(px4.est["yaw"] - px4.truth["yaw"])
        print(f"touchdown {err:.3f} m from the pad (PX4's yaw {yaw_err:+.1f} deg off the truth) "
              f"params {args.param}")
        return 0
    except RuntimeError as exc:
        print(f"failed: {exc}", file=sys.stderr)
        return 1
    finally:
        subprocess.run([launcher, "stop", n], capture_output=True)


if __name__ == "__main__":
    sys.exit(main())
