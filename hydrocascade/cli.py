"""The ``hydrocascade`` command line: simulate, analyse and replay the hydraulic arm (README.md).

Exit status: 0 success; 2 bad input (nothing written); 3 the simulation diverged
(logs closed, saying why); 130 interrupted (143 on SIGTERM), logs closed; 1 an internal
error (a bug: one line on stderr, the traceback with HYDROCASCADE_DEBUG=1). The logs a
run writes (``run.mcap``, ``run.rrd``) are described in docs/logs.md, the default rig in
docs/rig.md.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import gc
import json
import os
import sys
import time
from pathlib import Path

from .config import ConfigError, GainsConfig, load_config, to_toml

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_DIVERGED = 0, 1, 2, 3
#: the packaged experiments of ``hydrocascade experiment NAME``
EXPERIMENTS = ("paper", "friction-map", "friction-dynamic")


def package_version() -> str:
    """The package's version (that of pyproject.toml)."""
    from . import __version__

    return __version__


SET_HELP = ("override one configuration key (dotted, as printed by 'hydrocascade config'), "
            "e.g. controller.gains.K_D=250 or valve.supply_pressure=21e5; repeatable")


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", help="TOML configuration file, complete or partial "
                   "(start from 'hydrocascade config > my.toml'; default: the paper's "
                   "experiment on the benchmark rig)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help=SET_HELP)
    _add_rig_arg(p)


def _add_rig_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", metavar="NAME|PATH", help="the rig: a bundled rig's name "
                   "(hydrocascade rigs) or a rig TOML (docs/rigs.md); the same as --set rig=...")


def _rig_overrides(args) -> list[str]:
    """--rig as the first override (a --set rig=... given too comes later and wins)."""
    rig = getattr(args, "rig", None)
    return ([f"rig={json.dumps(rig)}"] if rig else []) + list(args.overrides)


def _load(args, extra: list[str] | None = None):
    return load_config(args.config, _rig_overrides(args) + (extra or []))


def cmd_rigs(args) -> int:
    """The bundled rigs, a line each."""
    from .rigs import bundled_rigs

    rigs = bundled_rigs()
    width = max(len(r.name) for r in rigs)
    for r in rigs:
        print(f"{r.name:<{width}}  {r.description}")
    print("\nrun one with `hydrocascade simulate --rig NAME`; write your own: docs/rigs.md")
    return EXIT_OK


class _Progress:
    """A one-line progress display on a terminal (silent otherwise)."""

    def __init__(self, label: str):
        self.label = label
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.last = 0.0

    def __call__(self, t: float, total: float) -> None:
        if not self.tty:
            return
        now = time.perf_counter()
        if now - self.last < 0.2 and t < total:
            return
        self.last = now
        frac = min(t / total, 1.0) if total > 0 else 1.0
        rate = t / max(now - self.t0, 1e-9)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {t:6.2f}/{total:.2f} s "
                         f"({rate:5.1f}x real time)")
        sys.stderr.flush()

    def done(self) -> None:
        if self.tty:
            sys.stderr.write("\n")


GAIN_CONDITIONS = ("Eq. 19", "Eq. 20", "LuGre passivity")


def _failed_text(c) -> str:
    ratio = f"; value/bound = {c.value / c.bound:.3g}" if c.bound else ""
    return f"{c.name} does not hold for {c.cylinder} ({c.direction}): {c.text}{ratio}"


def strict_failures(cfg) -> list[str]:
    """Eq. 19, Eq. 20 (as published) and LuGre passivity where they do not hold."""
    from .gains import evaluate

    if cfg.controller.kind != "cascade":
        return []
    try:
        conds = evaluate(cfg)
    except ArithmeticError as e:  # absurd values overflow the bounds
        return [f"the gain conditions could not be evaluated ({type(e).__name__}: {e})"]
    return [_failed_text(c) for c in conds if c.name in GAIN_CONDITIONS and not c.holds]


def gain_findings(cfg, converged: bool = True) -> tuple[list[str], list[str]]:
    """(notes, warnings) on the paper's gain conditions for ``cfg``, one line each.

    Eq. 20 is a sufficient condition (Gershgorin's bound on N_2) that the paper's own
    gains do not meet (docs/errata.md, E9): where it fails and the exact N_2 block
    condition holds, that is a note. Eq. 19, LuGre passivity, and Eq. 20 together with
    the exact condition, when they fail, are warnings.
    """
    from .gains import evaluate

    if cfg.controller.kind != "cascade":
        return [], []
    try:
        conds = evaluate(cfg)
    except (ArithmeticError, ValueError) as e:
        return [], [f"the gain conditions could not be evaluated for this configuration "
                    f"({type(e).__name__}: {e})"]
    block = {(c.cylinder, c.direction): c.holds for c in conds
             if c.name == "N_2 block positive definite"}
    eq20, warnings = [], []
    for c in conds:
        if c.holds or c.name not in GAIN_CONDITIONS:
            continue
        if c.name == "Eq. 20" and block.get((c.cylinder, c.direction)):
            eq20.append(c)
        elif c.name == "Eq. 20":
            warnings.append(_failed_text(c) + ", and neither does the exact N_2 block "
                            "condition it bounds")
        else:
            warnings.append(_failed_text(c))
    notes = []
    if eq20:
        where = " and ".join(f"{c.cylinder} ({c.direction})" for c in eq20)
        bounds = ", ".join(f"{c.bound:.4g}" for c in eq20)
        kd = f"K_D = {cfg.controller.gains.K_D:g}, bound{'s' if len(eq20) > 1 else ''} {bounds}"
        if cfg.controller.gains == GainsConfig():
            tail = ", and the loop converges anyway" if converged else ""
            notes.append(f"the paper's own gains do not meet Eq. 20 for {where} ({kd}); Eq. 20 "
                         f"is only a sufficient condition{tail} (docs/errata.md, E9)")
        else:
            notes.append(f"these gains do not meet Eq. 20 for {where} ({kd}), nor do the "
                         "paper's own; Eq. 20 is only a sufficient condition and the exact "
                         "N_2 block condition holds (docs/errata.md, E9)")
    return notes, warnings


#: whether :func:`main` paused Python's cyclic garbage collector for the start-up
_GC_PAUSED = False


def _pause_gc() -> None:
    """The start-up allocates objects that live as long as the process (numba, MuJoCo,
    the kernels): the cyclic garbage collector would scan them again and again (15 % of
    the start-up's CPU). It is off until the run starts (:func:`_resume_gc`)."""
    global _GC_PAUSED
    if gc.isenabled():
        gc.disable()
        _GC_PAUSED = True


def _resume_gc() -> None:
    """The run starts: the cyclic garbage collector back on, with what the start-up
    allocated (modules, kernels, the model: objects that live as long as the process)
    frozen, so that no collection scans them again."""
    global _GC_PAUSED
    if _GC_PAUSED:
        _GC_PAUSED = False
        gc.freeze()
        gc.enable()


def cmd_simulate(args) -> int:
    from .recorders.process import background_logs_default, prestart

    if not args.no_rerun and background_logs_default():
        # the log writer imports rerun while this process sets up the run; forked from
        # this process (nothing else runs yet), it shares its numpy import
        prestart("rerun", fork=True)
    from ._jit import cold, warm_up
    from .runner import check_out_dir, run_to_directory

    extra = []
    if args.duration is not None:
        extra.append(f"simulation.duration={args.duration!r}")
    if args.no_compensation:
        extra.append("controller.friction_compensation=false")
    cfg = _load(args, extra)
    if args.out:
        out = Path(args.out)
    else:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        out = Path("runs") / f"{cfg.scenario}-{stamp}"
        n = 2
        while out.exists():  # two runs within one second
            out = Path("runs") / f"{cfg.scenario}-{stamp}-{n}"
            n += 1
    if args.strict:
        check_out_dir(out, args.force)  # an unusable --out is reported first
        failed = strict_failures(cfg)
        if failed:
            raise ConfigError("--strict: " + "; ".join(failed))
    prog = _Progress(f"simulate {cfg.scenario}")
    logs = not args.no_mcap
    if cold([cfg], logs=logs):
        # a cold cache: compile first, the plant's and the logs' kernels in a second process
        # while this one compiles the controller's and the loop (an unusable --out is
        # reported before that)
        from .batch import compiling_beside

        check_out_dir(out, args.force)
        with compiling_beside([cfg], logs=logs):
            warm_up([cfg], logs=logs)
    outcome = run_to_directory(cfg, out, mcap=logs, rerun=not args.no_rerun,
                               progress=prog, force=args.force, on_start=_resume_gc)
    prog.done()
    res = outcome.result
    m = res.metrics.get("joints", {})
    print(f"{res.status}: {res.t_end:.3f} s simulated in {res.wall_time:.2f} s wall "
          f"({res.t_end / max(res.wall_time, 1e-9):.1f}x real time) -> {out}")
    for name, jd in m.items():
        print(f"  {name}: RMS |q - q_d| = {jd['rms_error']:.4g} rad, "
              f"max = {jd['max_abs_error']:.4g} rad")
    sys.stdout.flush()
    if res.reason:
        print(f"  reason: {res.reason}", file=sys.stderr)
    if res.status != "interrupted":  # an interrupted run leaves at once
        notes, warnings = gain_findings(cfg, converged=res.status == "ok" and
                                        not outcome.warnings)
        for n in notes:
            print(f"note: {n}", file=sys.stderr)
        for w in warnings:
            print(f"warning: {w}", file=sys.stderr)
    for f in outcome.warnings:
        print(f"warning: {f['message']}", file=sys.stderr)
    return outcome.exit_code


def cmd_config(args) -> int:
    cfg = _load(args)
    sys.stdout.write(to_toml(cfg, comments=not args.no_comments))
    return EXIT_OK


def cmd_check_gains(args) -> int:
    from . import gains

    if args.from_run is None:
        cfg = _load(args)
        conds = gains.evaluate(cfg, ydot_max=args.ydot_max)
        if args.json:
            print(json.dumps([c.as_dict() for c in conds], indent=2))
        else:
            print(gains.format_report(conds))
        return EXIT_OK
    if args.config:
        raise ConfigError(f"check-gains: give a configuration ({args.config}) or --from "
                          f"{args.from_run}, not both (--from uses the run's own config.toml; "
                          "--set still applies)")
    mcap, toml = gains.run_files(args.from_run)
    cfg = load_config(toml, _rig_overrides(args))
    motion, ref = gains.run_motion(mcap, cfg), gains.reference_motion(cfg)
    conds = gains.evaluate(cfg, ydot_max=args.ydot_max, motion=motion)
    if args.json:
        print(json.dumps({"motion": motion.as_dict(), "reference": ref.as_dict(),
                          "conditions": [c.as_dict() for c in conds]}, indent=2))
    else:
        print(gains.format_motion(motion, ref) + "\n\n" + gains.format_report(conds))
    return EXIT_OK


def cmd_linearize(args) -> int:
    from .linearize import format_report, linearize

    cfg = _load(args)
    load = None
    if args.friction_load is not None:
        try:
            load = [float(v) for v in args.friction_load.split(",")]
        except ValueError:
            raise ConfigError(f"--friction-load {args.friction_load!r}: expected numbers in N, "
                              "one per cylinder, separated by commas") from None
    model = linearize(cfg, args.at, source=args.source, valve=args.valve,
                      friction=args.friction, direction=args.direction, friction_load=load,
                      spool_lag=args.spool_lag)
    if args.json:
        print(json.dumps(model.as_dict(matrices=not args.no_matrices), indent=1))
    else:
        print(format_report(model))
    return EXIT_OK


def cmd_analyze(args) -> int:
    from .report import analyze_main

    return analyze_main(args.runs, as_json=args.json, plots=args.plots)


def cmd_replay(args) -> int:
    from .replay import replay

    p = Path(args.run)
    if not (p.is_file() or (p / "run.rrd").is_file()):
        raise ConfigError(f"{p}: no such recording (expected a run.rrd, or a run directory "
                          "holding one)")
    for name, port in (("--port", args.port), ("--web-port", args.web_port)):
        if not 1 <= port <= 65535:
            raise ConfigError(f"{name} {port}: not a TCP port (1-65535)")
    if args.web and args.port == args.web_port:
        raise ConfigError(f"--port and --web-port are both {args.port}: they must differ")
    try:
        return int(replay(str(p), web=args.web, port=args.port, web_port=args.web_port) or 0)
    except (RuntimeError, TimeoutError) as e:  # the server did not start (a port taken, ...)
        print(f"error: the rerun web viewer did not start: {e} (choose other ports with "
              "--port and --web-port)", file=sys.stderr)
        return EXIT_INTERNAL


def cmd_experiment(args) -> int:
    if args.quick and args.name == "paper":
        raise ConfigError("--quick: only the identification experiments (friction-map, "
                          "friction-dynamic) have a reduced version")
    if args.name == "paper":
        from .experiments.paper import run_paper_experiment

        return run_paper_experiment(Path(args.out) if args.out else None,
                                    overrides=_rig_overrides(args), force=args.force)
    if args.name == "friction-map":
        from .experiments.friction_map import run_friction_map

        return run_friction_map(Path(args.out) if args.out else None, _rig_overrides(args),
                                force=args.force, quick=args.quick)
    if args.name == "friction-dynamic":
        from .experiments.friction_dynamic import run_friction_dynamic

        return run_friction_dynamic(Path(args.out) if args.out else None, _rig_overrides(args),
                                    force=args.force, quick=args.quick)
    raise ConfigError(f"experiment {args.name!r}: unknown (available: {', '.join(EXPERIMENTS)})")


def cmd_sweep(args) -> int:
    from .studies.execution import sweep_main

    return sweep_main(args, _rig_overrides(args))


def cmd_compare(args) -> int:
    from .compare import compare_main

    return compare_main(args)


def cmd_sweep_plot(args) -> int:
    from .studies.plot import sweep_plot_main

    return sweep_plot_main(args)


EPILOG = """\
getting started:
  hydrocascade simulate                      the paper's experiment (24 s) into runs/
  hydrocascade config > my.toml              every parameter, with units and ranges
  hydrocascade simulate my.toml --set controller.gains.K_D=250 --duration 12
  hydrocascade analyze runs/*/run.mcap       metrics of runs side by side
  hydrocascade replay RUN/run.rrd --web      the recording in a browser
  hydrocascade COMMAND --help                the options of one command

exit status: 0 success, 2 bad input (nothing written), 3 the simulation diverged
(logs closed, saying why), 130/143 interrupted, 1 an internal error
(HYDROCASCADE_DEBUG=1 shows the traceback).
"""


def _fill(text: str) -> str:
    import textwrap

    return textwrap.fill(text, 79)


def _sub(sub, name: str, help_: str, description: str | None = None, epilog: str | None = None):
    return sub.add_parser(name, help=help_, description=_fill(description or help_),
                          epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hydrocascade", epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description=_fill("A MuJoCo physics-in-the-loop testbed for hydraulically driven "
                          "arms: the paper 'Cascade control of hydraulically driven manipulators "
                          "with friction compensation' on a simulated rig, logged to MCAP and "
                          "rerun."))
    p.add_argument("--version", action="version", version=f"hydrocascade {package_version()}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND",
                           title="commands")

    s = _sub(sub, "simulate", "run one simulation headless",
             "Run one simulation headless and write its run directory (config.toml, run.mcap, "
             "run.rrd, summary.json). At the end it prints the tracking error, notes on the "
             "paper's gain conditions and warnings for physical findings (valve saturated, end "
             "stops, cavitation, tracking lost; also under 'warnings' in summary.json).")
    _add_config_args(s)
    s.add_argument("--out", metavar="DIR",
                   help="run directory (default: runs/<scenario>-<timestamp>/); refused if it "
                   "already holds a run, unless --force")
    s.add_argument("--duration", type=float, metavar="SECONDS",
                   help="simulated time in s (sets simulation.duration; the paper's "
                   "experiment: 24)")
    s.add_argument("--no-compensation", action="store_true",
                   help="run without friction compensation (f_f hat = 0; sets "
                   "controller.friction_compensation=false)")
    s.add_argument("--no-rerun", action="store_true", help="do not write run.rrd")
    s.add_argument("--no-mcap", action="store_true", help="do not write run.mcap")
    s.add_argument("--force", action="store_true",
                   help="overwrite the run already in --out")
    s.add_argument("--strict", action="store_true",
                   help="refuse to run (exit 2) unless Eq. 19, Eq. 20 as published and LuGre "
                   "passivity all hold (the paper's own gains fail Eq. 20, docs/errata.md)")
    s.set_defaults(func=cmd_simulate)

    e = _sub(sub, "experiment", "run a packaged experiment")
    e.add_argument("name", choices=list(EXPERIMENTS), help="paper: section 4, with and without "
                   "friction compensation, comparison table and Figs. 4-9; friction-map: the "
                   "static friction map of cylinder 1 (Fig. 7) and its fit; friction-dynamic: "
                   "presliding excursions, sigma0 and sigma1 (docs/identification.md)")
    e.add_argument("--out", metavar="DIR",
                   help="output directory (default: runs/<name>-<timestamp>/)")
    e.add_argument("--quick", action="store_true",
                   help="friction-map, friction-dynamic: a reduced grid (a minute or less)")
    e.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help=SET_HELP + " (applied to every run of the experiment)")
    _add_rig_arg(e)
    e.add_argument("--force", action="store_true", help="overwrite runs already in --out")
    e.set_defaults(func=cmd_experiment)

    a = _sub(sub, "analyze", "metrics of MCAP logs, side by side (no simulation)")
    a.add_argument("runs", nargs="+", metavar="RUN",
                   help="run.mcap files or run directories")
    a.add_argument("--json", action="store_true",
                   help="print the metrics as JSON instead of a table")
    a.add_argument("--plots", metavar="DIR", help="also write PNG figures into this directory")
    a.set_defaults(func=cmd_analyze)

    r = _sub(sub, "replay", "open a recording in the rerun viewer")
    r.add_argument("run", metavar="RRD", help="a run.rrd (or its run directory)")
    r.add_argument("--web", action="store_true",
                   help="serve it to rerun's web viewer on 127.0.0.1 and print the address to "
                   "open (no display or GPU needed; over SSH, forward the two ports it prints)")
    r.add_argument("--port", type=int, default=9090,
                   help="--web: port of the recording's gRPC proxy (default 9090)")
    r.add_argument("--web-port", type=int, default=9091,
                   help="--web: port of the viewer's web page (default 9091)")
    r.set_defaults(func=cmd_replay)

    g = _sub(sub, "check-gains", "evaluate Eq. 19, Eq. 20 and LuGre passivity",
             "Evaluate the paper's gain conditions Eq. 19 and Eq. 20 (as printed and as Eq. A20 "
             "gives it), the exact N_2 block condition that Eq. 20 bounds, and LuGre "
             "passivity, per cylinder and direction, for the reference's motion or a run's "
             "(--from), with pressure-dependent friction at its worst (docs/errata.md, E9: "
             "the paper's own gains fail Eq. 20, a sufficient condition).",
             "example:\n  hydrocascade check-gains --rig paper-2dof\n"
             "  hydrocascade check-gains --from runs/paper/with_compensation")
    _add_config_args(g)
    g.add_argument("--from", dest="from_run", metavar="RUN_DIR",
                   help="use a run's own motion: its largest piston speeds per cylinder and "
                   "direction, |J-bar| over its joint angles and its mean chamber pressures "
                   "(from RUN_DIR/run.mcap, with RUN_DIR/config.toml)")
    g.add_argument("--ydot-max", type=float, metavar="M_PER_S",
                   help="actuator speed bound in m/s for Eq. 20 (default: the largest "
                   "speed of the reference, or of the run with --from, in each direction)")
    g.add_argument("--json", action="store_true",
                   help="print the conditions as a JSON list (name, cylinder, direction, holds, "
                   "applicable, status, value, bound, text, ...); with --from an object with "
                   "the run's motion, the reference's and the conditions")
    g.set_defaults(func=cmd_check_gains)

    li = _sub(sub, "linearize", "the sampled closed loop linearised about a hold point",
              "Linearise the loop (arm from MuJoCo's transition matrices, valve with spool lag, "
              "chambers, friction, the cascade controller and observer, the zero-order hold) "
              "about a hold point, as a discrete-time state-space model at the controller "
              "period: its eigenvalues (|z|, frequency, damping), the margins of the loop "
              "opened at each valve command, the matrices (docs/linearization.md).",
              "examples:\n  hydrocascade linearize                      the paper run's state "
              "at 9 s\n  hydrocascade linearize --json > hold.json\n"
              "  hydrocascade linearize --source equilibrium --valve open --friction presliding "
              "\\\n      --set controller.gains.K_obs=20      unstable with the 5 ms spool "
              "lag\n  ... --spool-lag 0                          stable without it")
    _add_config_args(li)
    li.add_argument("--at", type=float, metavar="SECONDS",
                    help="time of the operating point (default: the middle of the reference's "
                    "first hold, 9 s in the paper's experiment), rounded to a controller sample")
    li.add_argument("--source", choices=["run", "equilibrium"], default="run",
                    help="run: the state of a run of the configuration at --at (default); "
                    "equilibrium: the exact rest state at the reference's value there")
    li.add_argument("--valve", choices=["actual", "open", "closed"], default="actual",
                    help="actual: the kernels as they are; open: the branch's linear extension "
                    "through the overlap (the dead-zone inverse cancelling it); closed: the spool "
                    "inside the overlap, no valve gain")
    li.add_argument("--friction", choices=["actual", "presliding", "sliding", "off"],
                    default="actual", help="presliding: elastic bristles (sigma0, sigma1: the "
                    "hold); sliding: the viscous slope sigma2; off: frictionless")
    li.add_argument("--direction", choices=["auto", "+", "-", "mean"], default="auto",
                    help="friction parameter set: auto (dy/dt's sign; the mean where dy/dt = 0), "
                    "+, - or the mean of both")
    li.add_argument("--spool-lag", type=float, metavar="SECONDS",
                    help="the spool time constant of the plant and the controller's model "
                    "(default: the configuration's; 0: no lag)")
    li.add_argument("--friction-load", metavar="N[,N...]",
                    help="--source equilibrium: the friction force each cylinder holds at rest "
                    "(default 0)")
    li.add_argument("--json", action="store_true",
                    help="print the model as JSON: operating point, regime, eigenvalues, margins, "
                    "A, B, C, D")
    li.add_argument("--no-matrices", action="store_true", help="--json without A, B, C, D")
    li.set_defaults(func=cmd_linearize)

    c = _sub(sub, "config", "print the fully resolved configuration as TOML",
             "Print every parameter with its value, as TOML, each with its unit, allowed range "
             "and meaning as a comment. The output is a valid configuration: save it, edit it "
             "and run it.",
             "example:\n  hydrocascade config --set valve.supply_pressure=21e5 > my.toml\n"
             "  hydrocascade simulate my.toml")
    _add_config_args(c)
    c.add_argument("--no-comments", action="store_true",
                   help="plain TOML without the unit/range comments (as in a run's config.toml)")
    c.set_defaults(func=cmd_config)

    w = _sub(sub, "sweep", "a study: parameter sweep / Monte Carlo over many runs "
             "(docs/studies.md)")
    w.add_argument("spec", help="study spec (TOML; examples in studies/)")
    w.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local worker processes (default) or a Ray cluster")
    w.add_argument("--address", help="ray: join this cluster (default: start a local one)")
    w.add_argument("--jobs", type=int, help="workers (default: one per core)")
    w.add_argument("--out", metavar="DIR", help="study directory (default runs/sweeps/<name>); "
                   "the same --out again resumes")
    w.add_argument("--logs", choices=["none", "summary", "mcap", "full"], default="none",
                   help="per-sample run directories: none, summary (config.toml, "
                   "summary.json), mcap (also run.mcap) or full (also run.mcap, run.rrd)")
    w.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the study's base configuration (repeatable)")
    _add_rig_arg(w)
    w.add_argument("--force", action="store_true", help="discard results already in --out")
    w.add_argument("--quiet", action="store_true", help="no progress bar")
    w.set_defaults(func=cmd_sweep)

    cp = _sub(sub, "compare", "several controllers side by side across conditions "
              "(docs/controllers.md)",
              "Run several controllers on the same rig, reference and sensor set across "
              "conditions (ideal, realistic sensors, model error in payload, friction and dead "
              "zone, a disturbance force) through the sweep machinery, and write compare.md, "
              "compare.json and figures (error traces side by side, a bar chart per metric).",
              "example:\n  hydrocascade compare --jobs 2 --out runs/compare\n"
              "  hydrocascade compare --controllers cascade,pid --conditions ideal,friction "
              "--duration 12")
    cp.add_argument("spec", nargs="?", help="compare spec (TOML: [compare], [base], "
                    "[[controller]], [[condition]]; default: every built-in controller and "
                    "condition)")
    cp.add_argument("--controllers", metavar="A,B,...", help="controllers by name, comma "
                    "separated (cascade, cascade_nocomp, cascade_static, cascade_lischinsky, "
                    "cascade_adaptive, pid, backstepping)")
    cp.add_argument("--conditions", metavar="A,B,...", help="conditions by name (ideal, "
                    "sensors, payload, friction, deadzone, disturbance)")
    cp.add_argument("--duration", type=float, metavar="SECONDS", help="simulated time per run")
    cp.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of the base configuration (repeatable)")
    _add_rig_arg(cp)
    cp.add_argument("--backend", choices=["local", "ray"], default="local",
                    help="local worker processes (default) or a Ray cluster")
    cp.add_argument("--address", help="ray: join this cluster (default: start a local one)")
    cp.add_argument("--jobs", type=int, help="workers (default: one per core)")
    cp.add_argument("--out", metavar="DIR", help="output directory (default "
                    "runs/compare/<name>); the same --out again resumes")
    cp.add_argument("--force", action="store_true", help="discard results already in --out")
    cp.add_argument("--quiet", action="store_true", help="no progress bar")
    cp.set_defaults(func=cmd_compare)

    rg = _sub(sub, "rigs", "list the bundled rigs (docs/rigs.md)")
    rg.set_defaults(func=cmd_rigs)

    wp = _sub(sub, "sweep-plot", "figures from a sweep's results table")
    wp.add_argument("results", help="results.parquet, results.csv or the study directory")
    wp.add_argument("--x", help="parameter on the x axis (default: the study's first)")
    wp.add_argument("--y", help="second parameter (heat map)")
    wp.add_argument("--metric", help="column to plot (default: the rest-phase RMS error)")
    wp.add_argument("--by", help="one curve (or panel) per value of this parameter")
    wp.add_argument("--where", action="append", metavar="COLUMN=VALUE",
                    help="only the rows with this value (repeatable)")
    wp.add_argument("--gain-map", action="store_true",
                    help="metric over (K_obs, K_D) with the Eq. 19 / Eq. 20 regions")
    wp.add_argument("--threshold", type=float,
                    help="gain map: mark samples whose metric exceeds this as not converged")
    wp.add_argument("--title", help="figure title (default: made from the metric and axes)")
    wp.add_argument("--out", metavar="PNG", help="PNG file (default: <study>/plots/...)")
    wp.set_defaults(func=cmd_sweep_plot)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: 2 on bad usage, 0 on --help
        return int(e.code or 0)
    if argv is None:
        # nothing in the command reads MuJoCo's profiling timers (MjData.timer), which
        # read the clock 34 times a step of the paper rig: off unless the user chose
        # (hydrocascade._mjc)
        os.environ.setdefault("HYDROCASCADE_MUJOCO_TIMERS", "0")
    if argv is None and args.command == "simulate":
        # a simulate process draws nothing with MuJoCo: skip its OpenGL set-up on import
        # (GLFW's library search, 40-150 ms), unless the user chose a backend
        os.environ.setdefault("MUJOCO_GL", "disable")
        # nor does it multiply matrices large enough for BLAS threads (the kernels call no
        # BLAS): one OpenBLAS thread spares numpy's import in this process and in the log
        # writer 30-90 ms of CPU each, unless the user chose a number
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        _pause_gc()
    try:
        rc = int(args.func(args))
        if argv is None and args.command == "simulate":
            # The run is over: its logs and summary.json are closed and written, and
            # tearing down numba, LLVM and MuJoCo would take another 0.2-1 s. Leave now.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(rc)
        return rc
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head & co.
        return EXIT_OK
    except OSError as e:  # the disk filled up, a file vanished under the run, ...
        if os.environ.get("HYDROCASCADE_DEBUG"):
            raise
        print(f"error: {e} (the logs written so far are closed)", file=sys.stderr)
        return EXIT_INTERNAL
    except Exception as e:  # a bug: say so in one line (the traceback on request)
        if os.environ.get("HYDROCASCADE_DEBUG"):
            raise
        print(f"error: internal error: {type(e).__name__}: {e} (this is a bug in hydrocascade;"
              " set HYDROCASCADE_DEBUG=1 for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
