"""``msd700d sim``: the real daemon against a simulated robot on pseudo-terminals.

The simulator (msd700d.sim) drives a skid-steer robot: it stops at A, drives ~20 m to B
on a slight arc, stops, then follows a route of straights, arcs, spins and stops; GPS and
odometry are generated with realistic errors. Its frames are written to two fake serial
devices in real time (× ``--speed``); ``msd700d run`` reads them as it would the real
ports, the calibration commands go through the control socket, poses come back over UDP,
and at the end the fused track is scored against the ground truth.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import shutil
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

from ..protocol.pose_json import decode_pose
from ..sim.hil import Bench, DaemonProcess, play


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    from ..sim import presets

    p.add_argument(
        "--scenario",
        default="nominal",
        choices=sorted(presets.PRESETS),
        help="simulated conditions (default nominal)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="robot seconds (default 150; 240 for outages, which needs room)",
    )
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument(
        "--speed", type=float, default=4.0, help="times faster than real time (default 4)"
    )
    p.add_argument("--record", metavar="DIR", help="keep the daemon's raw log in DIR")
    p.add_argument("--out", metavar="POSES.jsonl", help="write the received poses here")
    g = p.add_argument_group("overrides of the scenario's robot and sensors")
    g.add_argument(
        "--skid",
        type=float,
        metavar="F",
        help="effective track / wheel spacing (1.0 = no skid; 1.2–1.5 typical)",
    )
    g.add_argument(
        "--wheel-scale-error",
        type=float,
        metavar="E",
        help="true ground speed = wheel speed × (1 + E)",
    )
    g.add_argument(
        "--wheel-asymmetry",
        type=float,
        metavar="A",
        help="encoders read right × (1 + A/2), left × (1 − A/2) (0.02 = 2 %%)",
    )
    g.add_argument(
        "--slip",
        type=float,
        metavar="P",
        help="probability of a slip burst (turning 20–60 %% less for 0.5–2 s) per turn",
    )
    g.add_argument(
        "--yaw-rate-bias",
        type=float,
        metavar="RAD_S",
        help="the odometry reports this much extra yaw rate, standing still included",
    )
    g.add_argument("--odo-noise", type=float, metavar="MPS", help="wheel speed noise, m/s")
    g.add_argument("--odo-rate", type=float, metavar="HZ", help="odometry rate")
    g.add_argument("--gps-rate", type=float, metavar="HZ", help="GPS fix rate")
    g.add_argument("--gps-sigma", type=float, metavar="M", help="GPS white noise per axis, m")
    g.add_argument(
        "--gps-wander",
        type=float,
        metavar="M",
        help="GPS slowly wandering error (Gauss–Markov, τ --gps-wander-tau), m",
    )
    g.add_argument(
        "--gps-wander-tau", type=float, metavar="S", help="time constant of the GPS wander, s"
    )
    g.add_argument("--gps-latency", type=float, metavar="S", help="fix epoch → arrival, s")
    g.add_argument(
        "--antenna-offset",
        type=float,
        metavar="M",
        help="GPS antenna ahead of the axle (sets the daemon's gps_offset_m too)",
    )
    g.add_argument(
        "--outage",
        action="append",
        metavar="START:END",
        default=[],
        help="a GPS outage, seconds of run time (repeatable)",
    )
    g.add_argument("--multipath", type=int, metavar="N", help="number of multipath jumps")
    p.add_argument("--plot", metavar="FILE.png", help="plot the run (needs matplotlib)")
    p.add_argument("--config", "-c", help="base config for the daemon (TOML)")
    p.add_argument("--quiet", "-q", action="store_true", help="no live status line")


# Command-line option → (part of the scenario, its field).
_OVERRIDES = {
    "skid": ("robot", "skid_factor"),
    "wheel_scale_error": ("robot", "scale_err"),
    "wheel_asymmetry": ("robot", "wheel_asymmetry"),
    "slip": ("robot", "slip_probability"),
    "yaw_rate_bias": ("odo", "yaw_rate_bias_rad_s"),
    "gps_wander_tau": ("gps", "wander_tau_s"),
    "antenna_offset": ("robot", "gps_offset_m"),
    "odo_noise": ("odo", "noise_mps"),
    "odo_rate": ("odo", "rate_hz"),
    "gps_rate": ("gps", "rate_hz"),
    "gps_sigma": ("gps", "white_sigma_m"),
    "gps_wander": ("gps", "wander_sigma_m"),
    "gps_latency": ("gps", "latency_s"),
    "multipath": ("gps", "multipath_jumps"),
}


def _scenario(args: argparse.Namespace) -> Any:
    """The preset, with the command line's overrides applied."""
    from dataclasses import replace

    from ..sim import presets

    if args.duration is None:
        args.duration = 240.0 if args.scenario == "outages" else 150.0
    sc = presets.preset(args.scenario, seed=args.seed, duration_s=args.duration)
    parts: dict[str, Any] = {"robot": sc.robot, "odo": sc.odo, "gps": sc.gps}
    for arg, (part, name) in _OVERRIDES.items():
        value = getattr(args, arg)
        if value is not None:
            parts[part] = replace(parts[part], **{name: value})
    robot, odo, gps = parts["robot"], parts["odo"], parts["gps"]
    if args.outage:
        spans = []
        for item in args.outage:
            a, sep, b = item.partition(":")
            try:
                spans.append((float(a), float(b)))
            except ValueError:
                raise ValueError(f"--outage {item!r}: expected START:END in seconds") from None
            if not sep or spans[-1][1] <= spans[-1][0]:
                raise ValueError(f"--outage {item!r}: expected START:END with END > START")
        gps = replace(gps, outages=tuple(spans))
    return replace(sc, robot=robot, odo=odo, gps=gps)


def _config_sections(path: str | None) -> dict[str, dict[str, Any]]:
    if not path:
        return {}
    with open(path, "rb") as f:
        data = tomllib.load(f)
    # The sim owns the devices, socket and outputs; everything else is the user's.
    for sec, keys in (
        ("gps", ("device",)),
        ("odometry", ("device",)),
        ("control", ("socket",)),
        ("output", ("udp",)),
    ):
        for k in keys:
            data.get(sec, {}).pop(k, None)
    return data


async def _sim(args: argparse.Namespace) -> int:
    from .. import config as config_mod
    from ..sim import simulate

    try:
        scenario = _scenario(args)
    except ValueError as e:
        sys.stderr.write(f"msd700d sim: {e}\n")
        return 2
    try:
        sections = _config_sections(args.config)
    except OSError as e:
        sys.stderr.write(
            f"msd700d sim: cannot read config file {args.config!r}: {e.strerror or e}\n"
        )
        return 2
    except tomllib.TOMLDecodeError as e:
        sys.stderr.write(f"msd700d sim: config file {args.config!r} is not valid TOML: {e}\n")
        return 2
    run = simulate(scenario)
    sections.setdefault("datum", run.datum_section())
    if args.antenna_offset is not None:
        sections.setdefault("robot", {})["gps_offset_m"] = args.antenna_offset
    elif scenario.robot.gps_offset_m:
        sections.setdefault("robot", {}).setdefault("gps_offset_m", scenario.robot.gps_offset_m)
    # What the scenario's operator measured (e.g. the fix delay), unless the config says.
    for section, key, value in scenario.operator:
        sections.setdefault(section, {}).setdefault(key, value)
    if args.record:
        sections.setdefault("record", {})["dir"] = str(Path(args.record).resolve())
    # A simulated robot learns nothing the real one should start from.
    sections.setdefault("filter", {})["learned_state_file"] = ""
    try:
        config_mod.from_dict(sections)
    except config_mod.ConfigError as e:
        sys.stderr.write(f"msd700d sim: config error: {e}\n")
        return 2
    tmp = Path(tempfile.mkdtemp(prefix="msd700d-sim-"))
    try:
        return await _run_on_bench(args, run, sections, tmp)
    finally:
        # Also when the daemon failed to start or the run was interrupted.
        shutil.rmtree(tmp, ignore_errors=True)


async def _run_on_bench(
    args: argparse.Namespace,
    run: Any,
    sections: dict[str, dict[str, Any]],
    tmp: Path,
) -> int:
    from ..sim import evaluation

    out = sys.stdout
    bench = Bench(tmp, sections)
    # The daemon's clock runs at the play's speed: its stamps are robot seconds, so the
    # config's times (gps.delay_s above all) mean robot seconds too, as on the robot.
    daemon = DaemonProcess(bench.config_path, clock_speed=args.speed)
    poses: list[dict[str, Any]] = []
    raw_poses: list[bytes] = []
    receiving = True

    async def receive() -> None:
        while receiving:
            with contextlib.suppress(TimeoutError):
                raw = await bench.poses.recv(0.2)
                raw_poses.append(raw)
                poses.append(decode_pose(raw))

    state = {"t": run.frames[0].t if run.frames else 0.0, "cal": "idle"}

    def on_reply(req: dict[str, Any], reply: dict[str, Any]) -> None:
        step = req.get("step", req.get("cmd"))
        if reply.get("ok"):
            state["cal"] = f"{step} ok"
            res = reply.get("calibration", {}).get("result")
            if step == "finish" and res:
                state["cal"] = f"calibrated {res['heading_deg']:.1f}° ± {res['sigma_deg']:.1f}°"
        else:
            state["cal"] = f"{step} refused: {reply.get('error')}"

    async def status_line() -> None:
        tty = out.isatty()
        while True:
            await asyncio.sleep(0.5)
            if args.quiet:
                continue
            t_rel = state["t"] - run.frames[0].t
            line = f"sim {t_rel:6.1f}/{args.duration:.0f} s  poses {len(poses):6d}  {state['cal']}"
            if poses:
                p = poses[-1]
                line += f"  heading {p['heading']:6.1f}°  fix age {p['fix_age'] or 0:.1f} s"
            out.write(("\r" + line.ljust(110)) if tty else line + "\n")
            out.flush()

    n_odo = len(run.stream("odo"))
    t_start = time.monotonic()
    try:
        ctl = await daemon.serving(bench.socket_path)
        rx = asyncio.create_task(receive())
        st = asyncio.create_task(status_line())
        try:
            _n, t0_log, t0_wall = await play(
                run.frames,
                bench,
                speed=args.speed,
                control=ctl,
                on_reply=on_reply,
                on_tick=lambda t: state.__setitem__("t", t),
                lossless=True,  # a busy machine delays the run, it does not lose frames
            )

            # Until the daemon has taken every frame and sent the pose of each odometry
            # sample (it says how many in its status), at most 10 s.
            def all_in(st: dict[str, Any]) -> bool:
                sent = st["outputs"].get("udp", {}).get("sent", 0)
                taken = st["ports"]["odo"]["frames"] >= n_odo and st["queue_depth"] == 0
                return bool(taken and len(poses) >= sent)

            try:
                status = await ctl.wait_status(all_in, timeout=10.0, interval=0.05)
            except TimeoutError:  # report what did arrive
                status = await ctl.request({"cmd": "status"})
        finally:
            receiving = False
            st.cancel()
            await asyncio.gather(rx, st, return_exceptions=True)
            await ctl.close()
        rc = daemon.terminate()
    except (RuntimeError, TimeoutError, OSError) as e:
        sys.stderr.write(f"\nmsd700d sim: {e}\n{daemon.log_text()}\n")
        return 1
    finally:
        daemon.close()
        bench.close()
    if out.isatty() and not args.quiet:
        out.write("\n")
    wall = time.monotonic() - t_start

    # Map received poses (daemon clock) to simulated time: both clocks advance together.
    from ..messages import Pose

    if not poses:
        sys.stderr.write("msd700d sim: no poses received\n")
        return 1
    t_from = evaluation.scoring_start(run)
    # Daemon stamps are monotonic seconds × the speed; map them onto the simulation's clock.
    speed = args.speed
    fused = [
        Pose(
            t0_log + (p["t"] / daemon.clock_speed - t0_wall) * speed,
            p["lat"],
            p["lon"],
            p["x"],
            p["y"],
            p["yaw"],
            p["heading"],
            tuple(p["cov"]),
            p["calibrated"],
            p["fix_age"],
        )
        for p in poses
    ]
    rows = [
        evaluation.pose_errors("fused (msd700d)", run, fused, t_from),
        evaluation.gps_errors(run, t_from),
        evaluation.odometry_only(run, t_from),
    ]
    est = status["estimator"]
    cal = est["calibration"]["result"]
    out.write(
        f"\nscenario {args.scenario}, seed {args.seed}, {args.duration:.0f} s robot time "
        f"in {wall:.1f} s wall; daemon exit {rc}\n"
    )
    if cal:
        out.write(
            f"calibration: heading {cal['heading_deg']:.2f}° ± {cal['sigma_deg']:.2f}° over "
            f"{cal['baseline_m']:.1f} m (Δyaw {cal['dyaw_deg']:.1f}°)\n"
        )
    since = "1 s after the calibration" if run.calibration else "60 s after the first motion"
    out.write(f"accuracy from {since}, against ground truth:\n")
    out.write(evaluation.table(rows) + "\n")
    out.write(
        "(odometry only: dead reckoning started from the TRUE pose where the scoring "
        "starts, no GPS — a reference that drifts without bound; the fused track needs no "
        "true start)\n"
    )
    c = est["counters"]
    before = c.get("odometry_before_first_fix", 0)
    out.write(
        f"poses received {len(poses)} of {n_odo - before} (odometry frames {n_odo}, "
        f"{before} before the first fix)\n"
    )
    if args.record:
        rec_cfg = Path(args.record) / "msd700d-sim.toml"
        shutil.copyfile(bench.config_path, rec_cfg)
        out.write(
            f"raw log in {args.record}; replay it with: msd700d replay "
            f"{args.record}/msd700d-*.log --config {rec_cfg}\n"
        )
    if args.out:
        with open(args.out, "wb") as f:
            for raw in raw_poses:
                f.write(raw + b"\n")
        out.write(f"poses written to {args.out}\n")
    if args.plot:
        from ..sim.plot import plot_run

        plot_run(run, fused, args.plot)
        out.write(f"plot written to {args.plot}\n")
    return 0 if rc == 0 else 1


def run_sim(args: argparse.Namespace) -> int:
    return asyncio.run(_sim(args))
