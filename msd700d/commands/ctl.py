"""``msd700ctl``: talk to a running msd700d over its control socket."""

from __future__ import annotations

import argparse
import json
import os
import select
import socket
import sys
from collections.abc import Sequence
from typing import IO, Any

from ..config import ConfigError, load

DEFAULT_SOCKET = "/run/msd700d/control.sock"


class CtlError(Exception):
    pass


class Client:
    """One connection; requests are JSON lines, each answered by one JSON line."""

    def __init__(self, path: str, timeout: float = 5.0) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout)
        try:
            self.sock.connect(path)
        except FileNotFoundError:
            raise CtlError(f"no control socket at {path} (is msd700d running?)") from None
        except PermissionError:
            raise CtlError(
                f"permission denied on {path}: join the socket's group (see docs)"
            ) from None
        except OSError as e:
            raise CtlError(f"cannot connect to {path}: {e.strerror or e}") from None
        self._buf = b""

    def request(self, obj: dict[str, Any]) -> dict[str, Any]:
        try:
            self.sock.sendall(json.dumps(obj).encode() + b"\n")
            while b"\n" not in self._buf:
                chunk = self.sock.recv(65536)
                if not chunk:
                    raise CtlError("the daemon closed the connection")
                self._buf += chunk
        except TimeoutError:
            raise CtlError("no reply from the daemon within the timeout") from None
        except OSError as e:
            raise CtlError(f"control socket error: {e.strerror or e}") from None
        line, _, self._buf = self._buf.partition(b"\n")
        reply: dict[str, Any] = json.loads(line)
        return reply

    def close(self) -> None:
        self.sock.close()


def _socket_path(args: argparse.Namespace) -> str:
    if args.socket:
        return str(args.socket)
    if args.config:
        try:
            return load(args.config).control.socket
        except ConfigError as e:
            raise CtlError(f"config error: {e}") from None
    return os.environ.get("MSD700D_SOCKET", DEFAULT_SOCKET)


def _fmt_robustness(est: dict[str, Any]) -> list[str]:
    """The receiver model, the fixes' consistency and the wheels' plausibility."""
    lines = []
    rm = est.get("receiver_model")
    if rm:
        amps = ""
        if "white_sigma_m" in rm:
            amps = f" ({rm['white_sigma_m']:.2f} m / {rm['wander_sigma_m']:.2f} m)"
        state = "learnt" if rm.get("applied") else "configured"
        if not rm.get("learning"):
            state = "fixed by config"
        bound = f", AT BOUND: {', '.join(rm['at_bound'])}" if rm.get("at_bound") else ""
        lines.append(
            f"receiver  white {rm['white_share']:.3f} / wander {rm['wander_share']:.3f} of the "
            f"fix variance{amps}, wander tau {rm['wander_tau_s']:.0f} s ({state}, "
            f"{rm['fixes']} fixes{bound})"
        )
        if rm.get("dead_reckoning_ok") is False:
            lines.append(
                "          the odometry's track is "
                f"{rm['dead_reckoning_heading_error_deg']:+.1f}° / "
                f"{100 * rm['dead_reckoning_scale_error']:+.1f} % off the fixes' "
                "(heading or wheel radius wrong?): the model is not learnt meanwhile"
            )
    c = est.get("consistency")
    if c:
        if c.get("nis_per_dof") is None:
            lines.append(f"consistency  unknown yet ({c['fixes']} fixes)")
        else:
            lo, hi = c["band_95"]
            lines.append(
                f"consistency  fix NIS/dof {c['nis_per_dof']:.2f} over {c['fixes']} fixes "
                f"(95 % band {lo:.2f}..{hi:.2f}): {c['verdict']}"
            )
    odo = est.get("odometry")
    if odo:
        lines.append(f"odometry  {odo}" + ("" if odo == "ok" else "  (pose from the fixes)"))
    return lines


def _fmt_status(s: dict[str, Any]) -> str:
    core = s.get("filter_core")
    lines = [
        f"msd700d {s.get('version', '?')}, up {s.get('uptime_s', 0):.0f} s"
        + (f", filter core {core}" if core else "")
    ]
    est = s.get("estimator", {})
    lines.append(
        "filter    "
        + ("initialised" if est.get("initialised") else "waiting for the first fix")
        + ", heading "
        + ("calibrated" if est.get("calibrated") else "NOT calibrated")
    )
    watch = est.get("heading_watch")
    if est.get("initialised") and watch is not None:
        last = watch.get("last_reset")
        lines.append(
            f"heading   trust {est.get('heading_trust', '?')}, {watch.get('resets', 0)} resets"
            + (f" (last {last})" if last else "")
            + (", odometry turns distrusted" if watch.get("odometry_turn_distrusted") else "")
        )
    if est.get("initialised") and "yaw_rate_scale" in est:
        lines.append(
            f"learnt    yaw-rate scale {est['yaw_rate_scale']:.3f} (effective track "
            f"{est['effective_track_m']:.3f} m), speed scale {est['speed_scale']:.3f}"
            + (
                f", wheel asymmetry {100 * est['wheel_asymmetry']:+.2f} % "
                f"(± {100 * est['sigma_wheel_asymmetry']:.2f} %)"
                if "wheel_asymmetry" in est
                else ""
            )
        )
        if est.get("at_bound"):
            lines.append(
                "          AT BOUND (held there, check the robot): " + ", ".join(est["at_bound"])
            )
    turning = est.get("odometry_turning_at_standstill")
    if turning:
        lines.append(
            f"odometry  reports turning at standstill ({turning['windows']} s, last "
            f"{turning['last_yaw_rate_deg_s']} °/s): a controller or encoder fault, not learnt"
        )
    lines.extend(_fmt_robustness(est))
    learned = s.get("learned_state")
    if learned:
        if learned.get("error"):
            note = f"NOT used: {learned['error']}"
        elif learned.get("loaded"):
            note = f"started from it, {learned['saves']} saves"
        else:
            note = f"none yet, {learned['saves']} saves"
        lines.append(f"          kept in {learned['path']} ({note})")
    pose = s.get("pose")
    if pose:
        cal = "calibrated" if pose["calibrated"] else "NOT calibrated"
        age = pose["fix_age"]
        lines.append(
            f"pose      {pose['lat']:.8f}, {pose['lon']:.8f}  heading {pose['heading']:.1f}° "
            f"({cal})"
        )
        lines.append(
            f"sigma     x {pose['sigma_x_m']:.2f} m, y {pose['sigma_y_m']:.2f} m, heading "
            f"{pose['sigma_heading_deg']:.1f}°; fix age "
            + ("never" if age is None else f"{age:.1f} s")
        )
    else:
        lines.append("pose      none yet (waiting for the first GPS fix)")
    fix = s.get("fix")
    if fix:
        lines.append(
            f"gps fix   quality {fix['quality']}, {fix['satellites']} sats, hdop {fix['hdop']}, "
            f"{fix['age_s']:.1f} s ago" + ("  (SILENT)" if s.get("gps_silent") else "")
        )
    for name, p in s.get("ports", {}).items():
        rej = p["decoded"]["rejected"]
        rej_s = ", ".join(f"{k} {v}" for k, v in rej.items()) or "none"
        silent = "  (SILENT)" if p.get("silent") else ""
        lines.append(
            f"port {name:4} {p['state']}{silent}: {p['frames']} frames, used "
            f"{p['decoded']['used']}, rejected: {rej_s}"
        )
        if p.get("last_error") and p["state"] != "open":
            lines.append(f"          last error: {p['last_error']}")
        ros = p.get("rosserial")
        if ros:
            lines.append(
                f"          rosserial {ros.get('state')}, hardware_state id "
                f"{ros.get('hardware_state_id')}, layout {ros.get('layout')}, last time request "
                f"{ros.get('last_time_request_age_s')} s ago"
            )
    lines += _fmt_ntrip(s.get("ntrip"))
    cal = s.get("estimator", {}).get("calibration", {})
    if cal:
        lines.append(
            f"calib     state {cal['state']}, fixes A {cal['fixes_a']}, B {cal['fixes_b']}, "
            f"driven {cal['distance_m']:.1f} m, Δyaw {cal['dyaw_deg']:.1f}°"
        )
        r = cal.get("result")
        if r:
            lines.append(
                f"          last result: heading {r['heading_deg']:.2f}° ± {r['sigma_deg']:.2f}° "
                f"over {r['baseline_m']:.1f} m"
            )
    lines.append(f"queue     {s.get('queue_depth', 0)}")
    rec = s.get("recording")
    if rec:
        state = "recording" if rec["active"] else f"NOT recording ({rec['error']})"
        lines.append(f"record    {state} {rec['path'] or ''}")
    return "\n".join(lines)


def _fmt_ntrip(n: dict[str, Any] | None) -> list[str]:
    if not n or n.get("state") == "off":
        return []
    proto = f" ({n['protocol']})" if n.get("protocol") else ""
    age = n.get("last_correction_age_s")
    types = ", ".join(f"{k} x{v}" for k, v in list(n.get("message_types", {}).items())[:8])
    out = [
        f"ntrip     {n['state']} from {n['caster']}/{n['mountpoint']}{proto}: "
        f"{n['frames']} frames" + (f" ({types})" if types else "") + f", {n['bytes']} bytes, "
        f"last {'never' if age is None else f'{age:.1f} s ago'}, {n['crc_errors']} CRC errors, "
        f"{n['dropped_frames']} dropped, {n['connects']} connects"
    ]
    if n.get("last_error"):
        out.append(f"          last error: {n['last_error']}")
    return out


def _wait_enter(prompt: str, show: Any, out: IO[str], inp: IO[str], interval: float) -> bool:
    """Show live progress until the operator presses Enter; False on end of input."""
    out.write(prompt + "\n")
    tty = out.isatty()
    while True:
        line = show()
        out.write(("\r" + line + "   ") if tty else (line + "\n"))
        out.flush()
        ready, _, _ = select.select([inp], [], [], interval)
        if ready:
            got = inp.readline()
            if tty:
                out.write("\n")
            return bool(got)


def guided(client: Client, out: IO[str], inp: IO[str], interval: float = 0.5) -> int:
    """Walk the operator through A → B and finish."""

    def cal() -> dict[str, Any]:
        reply = client.request({"cmd": "status"})
        c: dict[str, Any] = reply["estimator"]["calibration"]
        return c

    def step(name: str) -> dict[str, Any]:
        reply = client.request({"cmd": "calibrate", "step": name})
        if not reply.get("ok"):
            raise CtlError(str(reply.get("error")))
        return reply

    try:
        out.write("Heading calibration. Ctrl-C aborts.\n")
        if not _wait_enter(
            "1. Park the robot at A, pointing where it will drive. Press Enter.",
            lambda: "waiting",
            out,
            inp,
            interval,
        ):
            return 1
        step("a")
        if not _wait_enter(
            "2. Keep it still at A while fixes are gathered. Press Enter to start driving.",
            lambda: f"fixes at A: {cal()['fixes_a']}",
            out,
            inp,
            interval,
        ):
            return 1
        step("move")
        if not _wait_enter(
            "3. Drive straight ahead (at least 5 m, 20 m is better) to B and stop. "
            "Press Enter when stopped.",
            lambda: (lambda c: f"driven {c['distance_m']:.1f} m, Δyaw {c['dyaw_deg']:.1f}°")(cal()),
            out,
            inp,
            interval,
        ):
            return 1
        step("b")
        if not _wait_enter(
            "4. Keep it still at B while fixes are gathered. Press Enter to finish.",
            lambda: f"fixes at B: {cal()['fixes_b']}",
            out,
            inp,
            interval,
        ):
            return 1
        r = step("finish")["calibration"]["result"]
        out.write(
            f"Calibrated: heading {r['heading_deg']:.2f}° ± {r['sigma_deg']:.2f}° "
            f"(baseline {r['baseline_m']:.1f} m, Δyaw {r['dyaw_deg']:.1f}°)\n"
        )
        return 0
    except KeyboardInterrupt:
        client.request({"cmd": "calibrate", "step": "abort"})
        out.write("\naborted\n")
        return 130


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="msd700ctl", description="Control a running msd700d.")
    p.add_argument("--socket", "-s", help=f"control socket (default {DEFAULT_SOCKET})")
    p.add_argument("--config", "-c", help="read the socket path from this config file")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for a reply")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    st = sub.add_parser("status", help="show the daemon's status")
    st.add_argument("--json", action="store_true", help="raw JSON")
    ca = sub.add_parser("calibrate", help="heading calibration step, or 'guided'")
    from ..protocol.control import CAL_STEPS

    ca.add_argument("step", choices=[*CAL_STEPS, "guided"])
    sh = sub.add_parser("set-heading", help="set the heading by hand")
    sh.add_argument("deg", type=float, help="degrees clockwise from true north")
    sub.add_parser("reset", help="forget the state; wait for a new fix and calibration")
    return p


def main(
    argv: Sequence[str] | None = None, out: IO[str] | None = None, inp: IO[str] | None = None
) -> int:
    out = out or sys.stdout
    args = build_parser().parse_args(argv)
    try:
        client = Client(_socket_path(args), args.timeout)
    except CtlError as e:
        sys.stderr.write(f"msd700ctl: {e}\n")
        return 2
    try:
        if args.command == "status":
            reply = client.request({"cmd": "status"})
            out.write((json.dumps(reply, indent=2) if args.json else _fmt_status(reply)) + "\n")
            return 0 if reply.get("ok") else 1
        if args.command == "calibrate" and args.step == "guided":
            return guided(client, out, inp or sys.stdin)
        if args.command == "calibrate":
            req: dict[str, Any] = {"cmd": "calibrate", "step": args.step}
        elif args.command == "set-heading":
            req = {"cmd": "set_heading", "deg": args.deg}
        else:
            req = {"cmd": "reset"}
        reply = client.request(req)
        if not reply.get("ok"):
            sys.stderr.write(f"msd700ctl: refused: {reply.get('error')}\n")
            return 1
        out.write(json.dumps(reply) + "\n")
        return 0
    except CtlError as e:
        sys.stderr.write(f"msd700ctl: {e}\n")
        return 2
    finally:
        client.close()


def entry() -> None:
    sys.exit(main())


if __name__ == "__main__":
    entry()
