"""The experiment subcommands of ``microvis``: demo, calibrate, explore, servo, sweep, report, replay,
snapshot.

Exit codes (scripts rely on them): 0 everything asked for succeeded (every experiment converged);
1 something ran but did not succeed (an experiment did not converge, the calibration did not fit,
the Jacobian was rejected); 2 usage or configuration error (bad option, rig file or configuration,
nothing moved); 3 a device or run error stopped the run (e.g. the hexapod link was lost); 130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..calibration import Calibration, CalibrationFileError
from ..clock import WALL_CLOCK, VirtualClock
from ..errors import (
    ConnectionLostError,
    FaultLatchedError,
    MotionTimeoutError,
    RigConfigError,
    SafetyError,
)
from ..simulation.scene import SCENE_PRESETS
from .config import PLANTS, ExperimentConfig, load_config
from .live import LiveView, LiveViewError
from .paper_experiments import EXPERIMENTS
from .report import all_converged, rebuild
from .rigs import open_experiment_rig
from .rundir import RunDirectory, read_run
from .runner import GAIN_SETS, Session, default_out, progress, run_experiments

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_ERROR, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_CODES = (
    "exit codes: 0 success (all experiments converged), 1 ran but did not succeed (not converged, "
    "calibration or Jacobian refused), 2 usage or configuration error (nothing moved), "
    "3 device or run error, 130 interrupted"
)


def _common(parser: argparse.ArgumentParser, *, plant: bool = True, experiments: bool = True) -> None:
    parser.add_argument("--out", metavar="DIR", type=Path, help="run directory (default: runs/CMD-TIME)")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an existing run directory given by --out"
    )
    parser.add_argument("--rig", metavar="FILE", help="rig file (TOML; default: the simulated rig)")
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="experiment configuration (TOML: gains, stop tolerances, quick settings)"
        if experiments
        else "experiment configuration (TOML; its [run] seed and plant apply)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="fewer samples and steps (same experiments)" if experiments else "a coarser sweep (faster)",
    )
    parser.add_argument(
        "--clock",
        choices=("virtual", "wall"),
        default="virtual",
        help="rig clock of the in-process simulated rig: virtual (default; waiting is simulated, "
        "results in rig seconds) or wall (real time); other rigs, and continuous mode (its loop "
        "runs on the real-time Ticker), always run on the wall clock",
    )
    parser.add_argument(
        "--scene",
        choices=tuple(SCENE_PRESETS),
        help="what the in-process simulated rig's microscopes see: 'realistic' adds texture, chamfer, "
        "uneven light, dust, occlusion, defocus and sensor defects (simulation/realistic.py); the rig "
        "file's [scene] keys override it (default: the rig file's [scene], else clean images)",
    )
    if plant:
        parser.add_argument(
            "--plant",
            choices=PLANTS,
            help="simulated plant: rendered images through the features and the GCS emulator "
            "(default), or the scene's exact features without images (faster)",
        )


def _live(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--live",
        metavar="FILE.rrd|URL",
        help="also log each step (the three frames with the fitted features, feature and pose errors, "
        "commands) to a Rerun recording FILE.rrd or a running viewer (rerun+http://HOST:PORT/proxy); "
        'needs pip install "microvis-rs[viz]"',
    )


def _record(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--record-frames",
        action="store_true",
        help="keep every frame triple the servo measures, lossless, with its metadata and features, in "
        "DIR/frames/ (rigs with cameras; `microvis replay DIR` re-runs the features on them)",
    )


def add_subcommands(sub: Any) -> None:
    def add(
        name: str, help_text: str, func: Callable[[argparse.Namespace], int], epilog: str = EXIT_CODES
    ) -> argparse.ArgumentParser:
        parser = sub.add_parser(name, help=help_text, description=help_text, epilog=epilog)
        parser.set_defaults(func=func)
        return parser

    demo = add(
        "demo",
        "calibrate, explore and run the paper's five experiments with paper and tuned gains, in step "
        "and in continuous mode (with the push experiments)",
        _demo,
    )
    _common(demo)
    _live(demo)
    _record(demo)
    demo.add_argument(
        "--mode",
        choices=("step", "continuous", "both"),
        default=None,
        help="step mode (look-then-move), continuous mode (its runs in DIR/continuous), or both "
        "(default; with --quick, step: the quick demo keeps its one-minute budget); under --quick, "
        "continuous mode runs the tuned gains only, and the push experiments instead of the "
        "disturbance ones",
    )
    calibrate = add(
        "calibrate",
        "calibrate the clear imaging planes with the sphere (PBVC)",
        _calibrate,
        "exit codes: 0 the calibration fitted, 1 it did not, 2 usage or configuration error (nothing "
        "moved), 3 device or run error, 130 interrupted",
    )
    _common(calibrate, experiments=False)
    explore = add("explore", "estimate and gate the image Jacobian by exploratory motions (IBVC)", _explore)
    _common(explore)
    _record(explore)
    explore.add_argument(
        "--dofs", choices=("3dof", "5dof", "both"), default="both", help="DOF set(s) to explore"
    )
    servo = add("servo", "run servo experiments of one scheme", _servo)
    _common(servo)
    _live(servo)
    _record(servo)
    servo.add_argument("--scheme", choices=("ibvc", "pbvc"), help="control scheme (implied by --experiment)")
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
    _live(sweep)
    sweep.add_argument("--poses", type=int, default=50, help="number of random start poses (default: 50)")
    sweep.add_argument("--seed", type=int, default=0, help="seed of the start poses (default: 0)")
    sweep.add_argument(
        "--workers", type=int, help="local worker processes (default: the core count; 1: this process)"
    )
    sweep.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run each run as a task on this Dask scheduler (needs the [cluster] extra)",
    )
    sweep.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="NAME=V1,V2,...",
        help="cross the starts with these levels of a factor (repeatable; also [sweep.vary] in --config): "
        "noise, calibration_scale, jacobian_scale, jacobian_error",
    )
    sweep.add_argument(
        "--resume", metavar="DIR", type=Path, help="complete the interrupted sweep in DIR (its own settings)"
    )
    replay = add(
        "replay",
        "re-run the feature pipeline on the frames a run recorded (--record-frames) and compare the "
        "features with the recorded ones, bit for bit",
        _replay,
        "exit codes: 0 every triple gives the recorded features, 1 some differ (listed), 2 no usable "
        "recording in DIR",
    )
    replay.add_argument("run", metavar="DIR", type=Path, help="run directory recorded with --record-frames")
    report = add(
        "report", "rebuild summary, figures and report of a run directory (also an interrupted one)", _report
    )
    report.add_argument("run", metavar="DIR", type=Path, help="run directory")
    report.add_argument("--no-figures", action="store_true", help="summary and report only")
    snapshot = add(
        "snapshot",
        "grab one frame per microscope, fit the features, write the annotated frames and print the 16 "
        "features with their std (nothing moves)",
        _snapshot,
    )
    snapshot.add_argument("--rig", metavar="FILE", help="rig file (TOML; default: the simulated rig)")
    snapshot.add_argument(
        "--out", metavar="DIR", type=Path, help="where the frames go (default: ./microvis-snapshot-TIME)"
    )


class _UsageError(Exception):
    pass


def _prepare(args: argparse.Namespace, command: str) -> tuple[ExperimentConfig, Any, str]:
    from ..io.rig import load_rig

    config = load_config(args.config, quick=args.quick)
    mode = getattr(args, "mode", None)
    if mode:  # the demo's "both" starts in step mode (_demo)
        config = replace(config, run=replace(config.run, mode="step" if mode == "both" else mode))
    rig = _with_scene(load_rig(args.rig), args)
    plant = getattr(args, "plant", None) or config.run.plant
    # A rig file that points at a real controller runs the hardware path whatever --plant says.
    plant = plant if rig.hexapod_address.startswith("sim://") else "hardware"
    if getattr(args, "record_frames", False) and plant == "scene":
        raise _UsageError("--record-frames: the scene plant has no images to record (use --plant rendered)")
    return config, rig, plant


def _with_scene(rig: Any, args: argparse.Namespace) -> Any:
    """The rig with ``--scene``'s preset, if given."""
    return rig if getattr(args, "scene", None) is None else rig.with_scene(args.scene)


def _load_calibration(args: argparse.Namespace, command: str, plant: str) -> Calibration | None:
    path = getattr(args, "calibration", None)
    if path is None:
        if command == "servo" and args.scheme == "pbvc" and plant == "hardware":
            raise _UsageError(
                "PBVC on hardware needs a calibration: run `microvis calibrate --rig FILE` with the sphere "
                "mounted, then pass --calibration FILE"
            )
        return None
    try:
        return Calibration.load(path)
    except (CalibrationFileError, OSError, ValueError) as exc:
        raise _UsageError(f"--calibration {path}: {exc}") from exc


def _run_directory(args: argparse.Namespace, command: str) -> Path:
    """The run directory: --out, else a new one under runs/. An existing non-empty --out is refused
    unless --overwrite (and then only a microvis run directory is replaced)."""
    out: Path = args.out or default_out(command)
    if getattr(args, "resumed", 0):  # microvis sweep --resume: complete the run in its own directory
        return out
    if out.exists() and not out.is_dir():
        raise OSError(errno.ENOTDIR, "exists and is not a directory", str(out))
    if out.is_dir() and any(out.iterdir()):
        if not args.overwrite:
            raise _UsageError(f"--out {out}: exists and is not empty; pass --overwrite to replace it")
        if not (out / "run.json").is_file():
            raise _UsageError(f"--out {out}: not a microvis run directory (no run.json); not replacing it")
        shutil.rmtree(out)
    return out


def _halt_quietly(rig: Any, reason: str) -> None:
    """Halt and latch the hexapod where the link still allows it."""
    hexapod = getattr(rig, "hexapod", None)
    # A lost link has had its reconnect attempts (and its halt) already: do not wait for them again.
    if hexapod is not None and getattr(hexapod, "connected", False):
        with contextlib.suppress(Exception):
            hexapod.fault(reason)


def _watchdog(rig: Any, frame_timeout_s: float) -> contextlib.AbstractContextManager[Any]:
    """The frame watchdog on a hardware rig: a camera that stalls halts and latches the hexapod."""
    if rig.plant != "hardware":
        return contextlib.nullcontext()
    return rig.hexapod.watch(rig.rig.cameras, frame_timeout_s)


def _session(
    args: argparse.Namespace,
    command: str,
    experiments: Sequence[str],
    gain_sets: Sequence[str],
    body: Callable[[Session], int],
    info: dict[str, Any] | None = None,
) -> int:
    try:
        config, rig_spec, plant = _prepare(args, command)
        calibration = _load_calibration(args, command, plant)
        out = _run_directory(args, command)
        live = LiveView(args.live) if getattr(args, "live", None) else None
    except (RigConfigError, _UsageError, LiveViewError, ValueError) as exc:
        print(f"microvis {command}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"microvis {command}: {_os_error(exc)}", file=sys.stderr)
        return EXIT_ERROR
    # The push experiments run in continuous mode; in step mode only when asked for by name (refused).
    asked = getattr(args, "experiment", None)
    experiments = [
        e
        for e in experiments
        if e in config.enabled
        and (config.run.mode == "continuous" or not EXPERIMENTS[e].pushes or e == asked)
    ]
    try:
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
                "rig": {"source": rig_spec.source, "raw": rig_spec.raw, "scene": rig_spec.scene},
                **(info or {}),
            },
        )
    except OSError as exc:
        print(f"microvis {command}: cannot write the run directory: {_os_error(exc)}", file=sys.stderr)
        return EXIT_ERROR
    progress(f"{command}: run directory {out} (plant: {plant})")
    started = time.monotonic()
    code, status, fields = EXIT_ERROR, "error", {}
    try:
        in_process = rig_spec.hexapod_address.startswith("sim://")
        # Continuous mode paces itself on the real-time Ticker: its rig must run in real time too.
        virtual = args.clock == "virtual" and in_process and config.run.mode == "step"
        # A sweep learns its models on a clock where computing takes no time: the same every time.
        clock = VirtualClock(measured_compute=command != "sweep") if virtual else WALL_CLOCK
        exposure = config.run.continuous_exposure_us if config.run.mode == "continuous" else None
        try:
            rig = open_experiment_rig(
                rig_spec, plant, seed=config.run.seed, clock=clock, exposure_us=exposure
            )
        except SafetyError as exc:
            if isinstance(exc, FaultLatchedError | ConnectionLostError | MotionTimeoutError):
                raise
            code = EXIT_USAGE  # the rig file asks for what the controller refuses; nothing moved
            raise
        try:
            if getattr(args, "record_frames", False):
                rig.record_frames(out / "frames")
            with _watchdog(rig, rig_spec.frame_timeout_s):
                session = Session(rig, run, config, bool(args.quick), calibration, live)
                if live is not None and rig.views is not None:
                    rig.views.on_capture = live.capture
                code = body(session)
                status = "finished"
        except BaseException as exc:
            _halt_quietly(rig, f"{type(exc).__name__}: {exc}")
            raise
        finally:
            fault = getattr(rig.hexapod, "faulted", None)
            if fault is not None:
                fields["hexapod_fault"] = fault
            rig.close()
            if live is not None:
                live.close()
                progress(f"live view: {live.target}")
    except KeyboardInterrupt:
        progress("interrupted")
        code, status = EXIT_INTERRUPTED, "interrupted"
    except Exception as exc:
        reason = _os_error(exc) if isinstance(exc, OSError) else str(exc)
        progress(f"error: {type(exc).__name__}: {reason}")
        status = f"error: {type(exc).__name__}: {reason}"
        fields["error"] = {
            "type": type(exc).__name__,
            "message": reason,
            "notes": getattr(exc, "__notes__", []),
        }
        code = EXIT_USAGE if code == EXIT_USAGE else EXIT_ERROR
    finally:
        try:
            run.finish(status=status, wall_time_s=round(time.monotonic() - started, 3), **fields)
        except OSError as exc:
            progress(f"cannot write run.json: {_os_error(exc)}")
            code = EXIT_ERROR if code in (EXIT_OK, EXIT_FAILED) else code
    try:
        summary = rebuild(out)
    except OSError as exc:
        progress(f"cannot write the report in {out}: {_os_error(exc)}")
        return EXIT_ERROR if code in (EXIT_OK, EXIT_FAILED) else code
    progress(f"summary: {out / 'summary.json'}, report: {out / 'report.md'}")
    if experiments or "continuous_run" in summary:
        if code == EXIT_OK and not all_converged(summary):
            code = EXIT_FAILED
    progress(f"{command}: done in {time.monotonic() - started:.1f} s (exit code {code})")
    return code


def _os_error(exc: OSError) -> str:
    """One line: what failed and where (``Permission denied: 'out/run.json'``)."""
    where = f": {exc.filename!r}" if exc.filename else ""
    return f"{exc.strerror or exc}{where}"


def _calibrate_phase(session: Session) -> bool:
    t0 = time.monotonic()
    progress("calibrating the clear imaging planes with the sphere ...")
    try:
        calibration = session.calibrate()
    except Exception as exc:
        if session.device_failed(exc):
            raise
        progress(f"calibration failed: {type(exc).__name__}: {exc}")
        return False
    tilts = ", ".join(
        f"{n} {c.theta_deg:.3f} deg / {c.rms_px:.3f} px" for n, c in calibration.cameras.items()
    )
    progress(f"calibrated in {time.monotonic() - t0:.1f} s: {tilts}")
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
            if session.device_failed(exc):
                raise
            progress(f"exploration refused: {exc}")
            ok = False
            continue
        progress(
            f"Jacobian {len(ex.dofs)} DOF: cond(W L T) = {model.cond:.3g}, "
            f"{len(model.selected_names)} features, {time.monotonic() - t0:.1f} s"
        )
    return ok


def demo_mode(mode: str | None, quick: bool) -> str:
    """The demo's ``--mode``: as given, else both modes, or step mode alone under ``--quick`` (the
    quick demo's one-minute budget; its continuous part adds about 40 s)."""
    return mode or ("step" if quick else "both")


def _demo(args: argparse.Namespace) -> int:
    names = list(EXPERIMENTS)
    args.mode = demo_mode(args.mode, args.quick)

    def body(session: Session) -> int:
        _calibrate_phase(session)
        _explore_phase(session, [n for n in ("ibvc-3dof", "ibvc-5dof") if n in session.config.enabled])
        run_experiments(session, session.run.info["experiments"])
        if args.mode == "both" and session.rig.plant == "scene":
            progress("continuous mode: needs a camera rig (the scene plant has no images); not run")
        elif args.mode == "both":
            _continuous_part(session, args)
        return EXIT_OK

    return _session(args, "demo", names, GAIN_SETS, body)


def _continuous_part(session: Session, args: argparse.Namespace) -> None:
    """The demo's continuous mode after its step mode: the experiments and the push experiments
    in DIR/continuous (its own run directory and report). An
    in-process simulated rig is opened again on the wall clock (continuous mode's Ticker runs in
    real time) with the continuous cameras' exposure; calibration and Jacobians are the step part's."""
    from ..io.rig import load_rig

    config = replace(session.config, run=replace(session.config.run, mode="continuous"))
    names = list(config.enabled)
    gain_sets = ("tuned",) if session.quick else GAIN_SETS
    if session.quick:  # the time budget: the push experiments stand for the disturbance ones
        names = [n for n in names if not EXPERIMENTS[n].disturbances]
    out = session.run.path / "continuous"
    info = dict(session.run.info, mode="continuous", experiments=names, gain_sets=list(gain_sets))
    info = {k: v for k, v in info.items() if k not in ("started", "finished", "calibration")}
    run = RunDirectory(out, info)
    progress(f"continuous mode: run directory {out}")
    rig = session.rig
    if rig.clock.virtual:
        rig = open_experiment_rig(
            load_rig(args.rig),
            rig.plant,
            seed=config.run.seed,
            clock=WALL_CLOCK,
            exposure_us=config.run.continuous_exposure_us,
        )
    status = "error"
    try:
        part = Session(rig, run, config, session.quick, session.calibration, session.live)
        part.models.update(session.models)  # identified on the same (simulated) hardware
        part.failures.update(session.failures)
        run_experiments(part, names, gain_sets)
        status = "finished"
    finally:
        run.finish(status=status)
        if rig is not session.rig:
            rig.close()
    summary = rebuild(out, figures=not session.quick)
    converged = sum(1 for e in summary["experiments"] if e["converged"])
    session.run.note(
        "continuous_run", {"path": "continuous", "runs": len(summary["experiments"]), "converged": converged}
    )


def _calibrate(args: argparse.Namespace) -> int:
    return _session(args, "calibrate", [], [], lambda s: EXIT_OK if _calibrate_phase(s) else EXIT_FAILED)


def _explore(args: argparse.Namespace) -> int:
    names = {"3dof": ["ibvc-3dof"], "5dof": ["ibvc-5dof"], "both": ["ibvc-3dof", "ibvc-5dof"]}[args.dofs]
    return _session(args, "explore", [], [], lambda s: EXIT_OK if _explore_phase(s, names) else EXIT_FAILED)


def _servo(args: argparse.Namespace) -> int:
    if args.experiment is not None:
        implied = EXPERIMENTS[args.experiment].scheme
        if args.scheme not in (None, implied):
            article = "an" if implied[0] in "aeiou" else "a"
            print(
                f"microvis servo: --experiment {args.experiment} is {article} {implied} experiment, "
                f"not {args.scheme}",
                file=sys.stderr,
            )
            return EXIT_USAGE
        args.scheme = implied
        names = [args.experiment]
    elif args.scheme is None:
        print("microvis servo: give --scheme ibvc|pbvc or --experiment NAME", file=sys.stderr)
        return EXIT_USAGE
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
    from ..io.rig import load_rig
    from .parallel import ClusterUnavailable, check_cluster, default_workers
    from .sweep import (
        SWEEP_EXPERIMENTS,
        SWEEP_FILE,
        check_plant,
        config_grid,
        parse_vary,
        resumed_arguments,
        run_sweep,
    )

    try:
        if args.resume is not None:
            args = resumed_arguments(args)
        elif args.out is not None and not args.overwrite and (args.out / SWEEP_FILE).exists():
            raise ValueError(
                f"--out {args.out}: already holds a sweep (complete it with --resume {args.out})"
            )
        if args.poses < 1:
            raise ValueError(f"--poses: expected at least 1, got {args.poses}")
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers: expected at least 1, got {args.workers}")
        if args.live and (args.scheduler is not None or (args.workers or 1) > 1):
            raise ValueError("--live records the runs of this process: use it with --workers 1")
        grid = config_grid(load_config(args.config, quick=args.quick).raw)
        grid.update(parse_vary(args.vary))
        if args.scheduler is not None:
            check_cluster()
        rig_spec = _with_scene(load_rig(args.rig), args)
    except (RigConfigError, ClusterUnavailable, ValueError, OSError) as exc:
        print(f"microvis sweep: {exc}", file=sys.stderr)
        return EXIT_USAGE
    workers = args.workers or (1 if args.live else default_workers())
    settings = {"poses": args.poses, "seed": args.seed, "vary": {k: list(v) for k, v in grid.items()}}
    settings.update(resumed=getattr(args, "resumed", 0), context=getattr(args, "context", None))

    def body(session: Session) -> int:
        if session.rig.scene is None:  # before anything moves
            progress("sweep: simulation only (start poses are drawn inside the simulated depth of field)")
            return EXIT_USAGE
        try:
            check_plant(grid, session.rig.plant)
        except ValueError as exc:
            progress(f"sweep: {exc}")
            return EXIT_USAGE
        calibrated = _calibrate_phase(session)
        _explore_phase(session, [n for n in SWEEP_EXPERIMENTS if n.startswith("ibvc")])
        rows = run_sweep(
            session,
            rig_spec,
            args.poses,
            args.seed,
            grid,
            calibrated=calibrated,
            workers=workers,
            scheduler=args.scheduler,
            resume=settings["resumed"] > 0,
        )
        return EXIT_OK if all(r["success"] for r in rows) else EXIT_FAILED

    return _session(args, "sweep", [], [], body, info={"sweep": settings})


def _report(args: argparse.Namespace) -> int:
    try:
        summary = rebuild(args.run, figures=not args.no_figures)
    except (FileNotFoundError, ValueError) as exc:
        print(f"microvis report: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(
            f"microvis report: cannot write the report in {args.run}: {_os_error(exc)} "
            "(copy the run directory somewhere writable and run `microvis report` there)",
            file=sys.stderr,
        )
        return EXIT_ERROR
    progress(f"report: {args.run / 'report.md'} ({len(summary['experiments'])} experiments)")
    info = read_run(args.run)
    if info.get("command") == "sweep":  # a sweep's runs are data: failed runs are in its report
        from .sweep import unfinished

        problem = unfinished(args.run, info)
        if problem is not None:
            print(f"microvis report: {problem}", file=sys.stderr)
        return EXIT_OK if problem is None else EXIT_FAILED
    return EXIT_OK if all_converged(summary) else EXIT_FAILED


def _replay(args: argparse.Namespace) -> int:
    from .replay import ReplayError, replay, report_lines

    try:
        result = replay(args.run)
    except ReplayError as exc:
        print(f"microvis replay: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"microvis replay: {_os_error(exc)}", file=sys.stderr)
        return EXIT_USAGE
    print("\n".join(report_lines(result)))
    return EXIT_OK if result.identical else EXIT_FAILED


def _snapshot(args: argparse.Namespace) -> int:
    from ..errors import CameraError
    from ..io.rig import load_rig
    from .snapshot import feature_lines, take_snapshot

    try:
        spec = load_rig(args.rig)
    except (RigConfigError, ValueError, OSError) as exc:
        print(f"microvis snapshot: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out = args.out or default_out("snapshot")
    try:
        shot = take_snapshot(spec, out)
    except (CameraError, OSError, TimeoutError) as exc:
        print(f"microvis snapshot: cannot grab from the rig's cameras: {exc}", file=sys.stderr)
        return EXIT_ERROR
    for error in shot.errors:
        print(f"microvis snapshot: {error}", file=sys.stderr)
    if shot.features is not None:
        print("\n".join(feature_lines(shot.features)))
    print(f"annotated frames: {', '.join(str(f) for f in shot.files)}")
    return EXIT_FAILED if shot.errors else EXIT_OK
