"""``msd700d`` command line: run, sim, replay, tune, export, decode, check-config,
default-config."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Sequence
from typing import IO

from .. import __version__
from .. import config as config_mod


def _load_config(
    path: str | None, err: IO[str], *, secrets: bool = False
) -> config_mod.Config | None:
    """The config, or None after printing the error. ``secrets``: also check that the
    files holding secrets are readable and private (for run and check-config)."""
    try:
        cfg = config_mod.load(path)
        if secrets and cfg.ntrip.caster:
            config_mod.ntrip_password(cfg.ntrip)
        return cfg
    except config_mod.ConfigError as e:
        err.write(f"msd700d: config error: {e}\n")
        return None


def log_error(verb: str, path: str, e: Exception) -> int:
    """One line on stderr for a log that cannot be read (or written); exit status 2."""
    if isinstance(e, OSError):
        sys.stderr.write(f"msd700d: cannot {verb} {path!r}: {e.strerror or e}\n")
    else:
        sys.stderr.write(f"msd700d: {path}: {e}\n")
    return 2


def _cmd_replay(args: argparse.Namespace) -> int:
    from ..recording.rawlog import LogFormatError
    from .replay import replay_file, summary

    cfg = _load_config(args.config, sys.stderr)
    if cfg is None:
        return 2
    pacer = None
    if args.realtime:
        from ..transport.pacer import Pacer

        pacer = Pacer(args.speed)
    out: IO[bytes] | None = None
    try:
        if args.out == "-":
            out = sys.stdout.buffer
        elif args.out:
            out = open(args.out, "wb")  # noqa: SIM115 - closed below
        res = replay_file(
            args.log,
            cfg,
            out,
            keep=bool(args.plot),
            progress=sys.stderr.isatty() and not args.quiet,
            pacer=pacer,
        )
    except (OSError, LogFormatError) as e:
        return log_error("replay", args.log, e)
    finally:
        if out is not None and out is not sys.stdout.buffer:
            out.close()
    if not args.quiet:
        sys.stderr.write(summary(res) + "\n")
    if args.plot:
        from ..sim.plot import plot_replay

        plot_replay(res, args.plot, truth_csv=args.truth)
        sys.stderr.write(f"plot written to {args.plot}\n")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from ..recording.rawlog import LogFormatError
    from .export import MissingExtra, export_mcap, require_writer

    cfg = _load_config(args.config, sys.stderr)
    if cfg is None:
        return 2
    try:
        require_writer()
        with open(args.mcap, "wb") as out:
            res, counts = export_mcap(
                args.log, cfg, out, progress=sys.stderr.isatty() and not args.quiet
            )
    except MissingExtra as e:
        sys.stderr.write(f"msd700d: {e}\n")
        return 2
    except (OSError, LogFormatError) as e:
        return log_error("export", args.log, e)
    if not args.quiet:
        per = ", ".join(f"{t} {n}" for t, n in counts.items() if n)
        sys.stderr.write(
            f"{args.mcap}: {sum(counts.values())} messages ({per}); "
            f"{res.frames} frames, {res.n_poses} poses\n"
        )
    return 0


def _cmd_decode(args: argparse.Namespace) -> int:
    from .decode import run_decode

    return run_decode(
        args.file,
        csv=args.csv,
        out=sys.stdout,
        err=sys.stderr,
        require_checksum=not args.no_checksum,
    )


def _cmd_check_config(args: argparse.Namespace) -> int:
    cfg = _load_config(args.file, sys.stderr, secrets=True)
    if cfg is None:
        return 2
    print(f"{args.file}: OK")
    return 0


def _cmd_default_config(args: argparse.Namespace) -> int:
    sys.stdout.write(config_mod.render_markdown() if args.markdown else config_mod.render_toml())
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from ..service.daemon import run_daemon

    cfg = _load_config(args.config, sys.stderr, secrets=True)
    if cfg is None:
        return 2
    return run_daemon(cfg)


def _cmd_sim(args: argparse.Namespace) -> int:
    from .sim import run_sim

    return run_sim(args)


def _cmd_tune(args: argparse.Namespace) -> int:
    from .tune import run_tune

    return run_tune(args)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The full parser; given the ``command`` about to run, the simulator's arguments (which
    import the simulator, numpy and the HIL bench: ~0.2 s) only when it is ``sim``, and the
    tuner's only when it is ``tune``."""
    p = argparse.ArgumentParser(
        prog="msd700d",
        description="GPS + wheel-odometry EKF position daemon for the MSD700 robot.",
    )
    p.add_argument("--version", action="version", version=f"msd700d {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="run the daemon on the configured serial ports")
    r.add_argument("--config", "-c", help="TOML config file (default: built-in defaults)")
    r.set_defaults(func=_cmd_run)

    s = sub.add_parser("sim", help="run the daemon against a simulated robot on ptys")
    if command in (None, "sim"):
        from .sim import add_sim_arguments

        add_sim_arguments(s)
    s.set_defaults(func=_cmd_sim)

    rp = sub.add_parser("replay", help="replay a raw log through the estimator")
    rp.add_argument("log", help="raw log file (# msd700d-log 1)")
    rp.add_argument("--config", "-c", help="TOML config file")
    rp.add_argument("--out", "-o", help="write poses as JSON lines to this file ('-': stdout)")
    rp.add_argument("--realtime", action="store_true", help="pace frames by their log times")
    rp.add_argument("--speed", type=float, default=1.0, help="with --realtime: speed factor")
    rp.add_argument("--plot", metavar="FILE.png", help="plot the replay (needs matplotlib)")
    rp.add_argument("--truth", metavar="CSV", help="with --plot: ground truth t,x,y,yaw CSV")
    rp.add_argument("--quiet", "-q", action="store_true", help="no progress bar or summary")
    rp.set_defaults(func=_cmd_replay)

    t = sub.add_parser("tune", help="tune the noise settings on recorded logs (no ground truth)")
    if command in (None, "tune"):
        from .tune import add_tune_arguments  # numpy, the estimator: only when tuning

        add_tune_arguments(t)
    t.set_defaults(func=_cmd_tune)

    ex = sub.add_parser(
        "export", help="a raw log as an MCAP recording for Foxglove/Lichtblick/PlotJuggler"
    )
    ex.add_argument("log", help="raw log file (# msd700d-log 1)")
    ex.add_argument("--config", "-c", help="TOML config file (the one the run used)")
    ex.add_argument("--mcap", required=True, metavar="OUT.mcap", help="write an MCAP file")
    ex.add_argument("--quiet", "-q", action="store_true", help="no progress bar or summary")
    ex.set_defaults(func=_cmd_export)

    d = sub.add_parser("decode", help="decode an NMEA capture or raw log, one row per epoch")
    d.add_argument("file")
    d.add_argument("--csv", action="store_true", help="CSV output")
    d.add_argument(
        "--no-checksum", action="store_true", help="accept sentences without a *hh checksum"
    )
    d.set_defaults(func=_cmd_decode)

    c = sub.add_parser("check-config", help="validate a config file")
    c.add_argument("file")
    c.set_defaults(func=_cmd_check_config)

    dc = sub.add_parser("default-config", help="print the documented default config")
    dc.add_argument("--markdown", action="store_true", help="the reference as Markdown")
    dc.set_defaults(func=_cmd_default_config)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else list(argv)
    command = next((w for w in words if not w.startswith("-")), None)
    args = build_parser(command).parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader of our stdout went away (| head): exit quietly, as cat does.
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keep the interpreter quiet at exit
        return 0


def entry() -> None:
    sys.exit(main())
