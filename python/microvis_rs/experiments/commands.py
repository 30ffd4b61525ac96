"""The experiment subcommands of ``microvis``: demo, calibrate, explore, servo, report.

Exit codes (scripts rely on them): 0 everything asked for succeeded (every experiment converged);
1 something ran but did not succeed (an experiment did not converge, the calibration did not fit,
the Jacobian was rejected); 2 usage or configuration error (bad option, rig file or configuration,
nothing moved); 3 a device or run error stopped the run (e.g. the hexapod link was lost); 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..calibration import Calibration, CalibrationFileError
from ..errors import RigConfigError
from ..servo import EXPERIMENTS
from .config import PLANTS, ExperimentConfig, load_config
from .report import all_converged, rebuild
from .rigs import open_experiment_rig
from .rundir import RunDirectory
from .runner import GAIN_SETS, Session, default_out, progress, run_experiments

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_ERROR, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_CODES = (
    "exit codes: 0 success (all experiments converged), 1 ran but did not succeed (not converged, "
    "calibration or Jacobian refused), 2 usage or configuration error (nothing moved), "
    "3 device or run error, 130 interrupted"
)


def _common(parser: argparse.ArgumentParser, *, plant: bool = True) -> None:
    parser.add_argument(
        "--out", metavar="DIR", type=Path, help="run directory (default: ./microvis-CMD-TIME)"
    )
    parser.add_argument("--rig", metavar="FILE", help="rig file (TOML; default: the simulated rig)")
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="experiment configuration (TOML: gains, stop tolerances, quick settings)",
    )
    parser.add_argument("--quick", action="store_true", help="fewer samples and steps (same experiments)")
    if plant:
        parser.add_argument(
            "--plant",
            choices=PLANTS,
            help="simulated plant: rendered images through the features and the GCS emulator "
            "(default), or the scene's exact features without images (faster)",
        )


def add_subcommands(sub: Any) -> None:
    def add(name: str, help_text: str, func: Callable[[argparse.Namespace], int]) -> argparse.ArgumentParser:
        parser = sub.add_parser(name, help=help_text, description=help_text, epilog=EXIT_CODES)
        parser.set_defaults(func=func)
        return parser

    demo = add(
        "demo", "calibrate, explore and run the paper's five experiments with paper and tuned gains", _demo
    )
    _common(demo)
    calibrate = add("calibrate", "calibrate the clear imaging planes with the sphere (PBVC)", _calibrate)
    _common(calibrate)
    explore = add("explore", "estimate and gate the image Jacobian by exploratory motions (IBVC)", _explore)
    _common(explore)
    explore.add_argument(
        "--dofs", choices=("3dof", "5dof", "both"), default="both", help="DOF set(s) to explore"
    )
    servo = add("servo", "run servo experiments of one scheme", _servo)
    _common(servo)
    servo.add_argument("--scheme", choices=("ibvc", "pbvc"), required=True, help="control scheme")
    servo.add_argument(
        "--experiment",
        choices=sorted(EXPERIMENTS),
        help="one paper experiment (default: all of the scheme)",
    )
    servo.add_argument("--gains", choices=(*GAIN_SETS, "both"), default="both", help="gain set(s)")
    servo.add_argument(
        "--mode",
        choices=("step", "continuous"),
        help="look-then-move steps, or continuous at the camera rate (default: the config's run.mode)",
    )
    servo.add_argument(
        "--calibration", metavar="FILE", help="PBVC: a calibration.json to use instead of calibrating"
    )
    sweep = add(
        "sweep",
        "robustness: random start poses inside the depth of field (both schemes, 5 DOF, tuned gains), "
        "and sensitivity to calibration and Jacobian errors",
        _sweep,
    )
    _common(sweep)
    sweep.add_argument("--poses", type=int, default=50, help="number of random start poses (default: 50)")
    sweep.add_argument("--seed", type=int, default=0, help="seed of the start poses (default: 0)")
    report = add(
        "report", "rebuild summary, figures and report of a run directory (also an interrupted one)", _report
    )
    report.add_argument("run", metavar="DIR", type=Path, help="run directory")
    report.add_argument("--no-figures", action="store_true", help="summary and report only")


class _UsageError(Exception):
    pass


def _prepare(args: argparse.Namespace, command: str) -> tuple[ExperimentConfig, Any, str]:
    from ..io.rig import load_rig

    config = load_config(args.config, quick=args.quick)
    if getattr(args, "mode", None):
        config = replace(config, run=replace(config.run, mode=args.mode))
    rig = load_rig(args.rig)
    plant = getattr(args, "plant", None) or config.run.plant
    # A rig file that points at a real controller runs the hardware path whatever --plant says.
    return config, rig, plant if rig.hexapod_address.startswith("sim://") else "hardware"


def _session(
    args: argparse.Namespace,
    command: str,
    experiments: Sequence[str],
    gain_sets: Sequence[str],
    body: Callable[[Session], int],
) -> int:
    try:
        config, rig_spec, plant = _prepare(args, command)
        calibration = Calibration.load(args.calibration) if getattr(args, "calibration", None) else None
    except (RigConfigError, CalibrationFileError, ValueError, OSError) as exc:
        print(f"microvis {command}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    experiments = [e for e in experiments if e in config.enabled]
    out = args.out or default_out(command)
    run = RunDirectory(
        out,
        {
            "command": command,
            "argv": sys.argv[1:],
            "plant": plant,
            "quick": bool(args.quick),
            "mode": config.run.mode,
            "experiments": list(experiments),
            "gain_sets": list(gain_sets),
            "config": {"source": args.config or "<defaults>", "raw": config.raw, "run": vars(config.run)},
            "rig": {"source": rig_spec.source, "raw": rig_spec.raw},
        },
    )
    progress(f"{command}: run directory {out} (plant: {plant})")
    started = time.monotonic()
    code = EXIT_ERROR
    status = "error"
    try:
        rig = open_experiment_rig(rig_spec, plant, seed=config.run.seed)
        try:
            session = Session(rig, run, config, bool(args.quick), calibration)
            code = body(session)
            status = "finished"
        finally:
            rig.close()
    except KeyboardInterrupt:
        progress("interrupted")
        code, status = EXIT_INTERRUPTED, "interrupted"
    except Exception as exc:
        progress(f"error: {type(exc).__name__}: {exc}")
        status = f"error: {type(exc).__name__}: {exc}"
    finally:
        run.finish(status=status, wall_time_s=round(time.monotonic() - started, 3))
    summary = rebuild(out)
    progress(f"summary: {out / 'summary.json'}, report: {out / 'report.md'}")
    if experiments:
        if code == EXIT_OK and not all_converged(summary):
            code = EXIT_FAILED
    progress(f"{command}: done in {time.monotonic() - started:.1f} s (exit code {code})")
    return code


def _calibrate_phase(session: Session) -> bool:
    t0 = time.monotonic()
    progress("calibrating the clear imaging planes with the sphere ...")
    try:
        calibration = session.calibrate()
    except Exception as exc:
        progress(f"calibration failed: {type(exc).__name__}: {exc}")
        return False
    tilts = ", ".join(
        f"{n} {c.theta_deg:.3f} deg / {c.rms_px:.3f} px" for n, c in calibration.cameras.items()
    )
    progress(f"calibrated in {time.monotonic() - t0:.1f} s: {tilts}")
    if session.rig.calibration_fallback:
        progress(f"NOTE: {session.rig.calibration_fallback}")
    return True


def _explore_phase(session: Session, names: Sequence[str]) -> bool:
    ok = True
    for name in names:
        ex = session.config.experiments[name]
        t0 = time.monotonic()
        progress(f"exploring the {len(ex.dofs)}-DOF Jacobian at the goal of {name} ...")
        try:
            model = session.explore(ex)
        except Exception as exc:
            progress(f"exploration refused: {exc}")
            ok = False
            continue
        progress(
            f"Jacobian {len(ex.dofs)} DOF: cond(W L T) = {model.cond:.3g}, "
            f"{len(model.selected_names)} features, {time.monotonic() - t0:.1f} s"
        )
    return ok


def _demo(args: argparse.Namespace) -> int:
    names = list(EXPERIMENTS)

    def body(session: Session) -> int:
        _calibrate_phase(session)
        _explore_phase(
            session, [n for n in ("ibvc-3dof", "ibvc-5dof") if n in session.run.info["experiments"]]
        )
        run_experiments(session, session.run.info["experiments"])
        return EXIT_OK

    return _session(args, "demo", names, GAIN_SETS, body)


def _calibrate(args: argparse.Namespace) -> int:
    return _session(args, "calibrate", [], [], lambda s: EXIT_OK if _calibrate_phase(s) else EXIT_FAILED)


def _explore(args: argparse.Namespace) -> int:
    names = {"3dof": ["ibvc-3dof"], "5dof": ["ibvc-5dof"], "both": ["ibvc-3dof", "ibvc-5dof"]}[args.dofs]
    return _session(args, "explore", [], [], lambda s: EXIT_OK if _explore_phase(s, names) else EXIT_FAILED)


def _servo(args: argparse.Namespace) -> int:
    if args.experiment is not None:
        if EXPERIMENTS[args.experiment].scheme != args.scheme:
            print(
                f"microvis servo: --experiment {args.experiment} is not a {args.scheme} experiment",
                file=sys.stderr,
            )
            return EXIT_USAGE
        names = [args.experiment]
    else:
        names = [n for n, e in EXPERIMENTS.items() if e.scheme == args.scheme]
    gain_sets = GAIN_SETS if args.gains == "both" else (args.gains,)

    def body(session: Session) -> int:
        if args.scheme == "pbvc" and session.calibration is None:
            _calibrate_phase(session)
        run_experiments(session, session.run.info["experiments"], gain_sets)
        return EXIT_OK

    return _session(args, "servo", names, gain_sets, body)


def _sweep(args: argparse.Namespace) -> int:
    from .sweep import SWEEP_EXPERIMENTS, run_sweep

    if args.poses < 1:
        print(f"microvis sweep: --poses: expected at least 1, got {args.poses}", file=sys.stderr)
        return EXIT_USAGE

    def body(session: Session) -> int:
        if session.rig.scene is None:  # before anything moves
            progress("sweep: simulation only (start poses are drawn inside the simulated depth of field)")
            return EXIT_USAGE
        if not _calibrate_phase(session):
            return EXIT_FAILED
        if not _explore_phase(session, [n for n in SWEEP_EXPERIMENTS if n.startswith("ibvc")]):
            return EXIT_FAILED
        rows = run_sweep(session, args.poses, args.seed)
        return EXIT_OK if all(r["success"] for r in rows) else EXIT_FAILED

    return _session(args, "sweep", [], [], body)


def _report(args: argparse.Namespace) -> int:
    try:
        summary = rebuild(args.run, figures=not args.no_figures)
    except (FileNotFoundError, ValueError) as exc:
        print(f"microvis report: {exc}", file=sys.stderr)
        return EXIT_USAGE
    progress(f"report: {args.run / 'report.md'} ({len(summary['experiments'])} experiments)")
    return EXIT_OK if all_converged(summary) else EXIT_FAILED
