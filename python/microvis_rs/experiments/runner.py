"""The demo and its phases: calibrate (sphere, PBVC planes), explore (IBVC Jacobians), servo the
paper's experiments with the paper's and with tuned gains. Everything lands in a run directory
(:mod:`.rundir`) as it happens, so an interrupted run can still be reported.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import Calibration, SweepPlan
from ..errors import ends_the_run
from ..servo import (
    IBVC,
    PBVC,
    ExplorationPlan,
    Gains,
    HexapodRig,
    JacobianModel,
    LoopSettings,
    ServoError,
    ServoResult,
    StopCondition,
    identify,
    tune_gains,
)
from ..servo.approach import FinalApproach, approach_after
from ..servo.budget import precision_budget, standstill_frames
from ..servo.continuous import ContinuousSettings, loop_timing, run_continuous
from ..servo.log import History
from ..servo.loop import average_measurements
from ..servo.rig import measure_settled
from ..vocabulary import POSE_KEYS, Measurement
from .config import ExperimentConfig
from .live import LiveView
from .paper_experiments import PaperExperiment
from .precision import budget_entry, platform_frame, precision_scheme
from .push import Pusher, recovery_times
from .rigs import ExperimentRig
from .rundir import RunDirectory

GAIN_SETS = ("paper", "tuned")
# A single move along a microscope's optical axis stays within its depth of field (paper IV.A:
# microscopes 1 and 3 look along Y, 0.43 mm; microscope 2 along Z, 1.73 mm): along Y tighter
# than the simulated rig's 1 mm per move. The paper's own moves along Y are at most 0.4 mm.
DEPTH_OF_FIELD_STEP_MM = {"ty": 0.43, "tz": 1.73}


def progress(message: str) -> None:
    print(f"[microvis] {message}", file=sys.stderr, flush=True)


def sweep_plan(quick: bool) -> SweepPlan:
    # Quick keeps the 3 x 3 grid (9 points over-determine each homography), fewer depth samples.
    return SweepPlan(lateral_mm=0.3, lateral_n=3, depth_n=7 if quick else 9)


def exploration_plan(samples: int) -> ExplorationPlan:
    # One amplitude per DOF per round: the scene's features are smooth, a second amplitude adds time.
    return ExplorationPlan(translation_mm=(0.05,), rotation_deg=(0.1,), samples=samples)


@dataclass
class Session:
    """What the phases share: the rig, the run directory, the configuration, learnt models."""

    rig: ExperimentRig
    run: RunDirectory
    config: ExperimentConfig
    quick: bool
    calibration: Calibration | None = None
    live: LiveView | None = None  # --live: a Rerun recording of every step

    def __post_init__(self) -> None:
        self.goals: dict[tuple[float, ...], Measurement] = {}
        self.standstill: dict[tuple[float, ...], list[Measurement]] = {}
        self.focus: dict[tuple[float, ...], list[float]] = {}  # the views' sharpness at each goal
        self.models: dict[tuple[str, ...], JacobianModel] = {}
        self.levers: dict[tuple[float, ...], np.ndarray] = {}  # PBVC's, per goal (experiments/precision.py)
        # A phase that failed is not retried for every experiment that needs it.
        self.failures: dict[str, ServoError] = {}

    @property
    def settings(self) -> LoopSettings:
        r = self.config.run
        return LoopSettings(
            max_steps=r.max_steps, samples_per_step=r.samples_per_step, dof_limits=DEPTH_OF_FIELD_STEP_MM
        )

    def stop(self, ex: PaperExperiment, which: str) -> StopCondition:
        """The paper's stop condition for its gains; the tuned gains aim at the tighter goal."""
        return ex.stop if which == "paper" else self.config.run.tuned_stop

    def goal(self, pose: Sequence[float]) -> Measurement:
        """Teach-by-showing at ``pose`` (once per goal pose)."""
        key = tuple(pose)
        gate = getattr(self.rig.rig, "focus_gate", None)  # the views' sharpness is taught with the goal
        if key not in self.goals:
            self.label_frames(f"teach {list(pose)}")
            self.rig.move_to(pose)
            if gate is not None:
                gate.reference = None
            # Teach-by-showing from frames kept for the precision budget's noise (their scatter),
            # with more of them for the final approach.
            frames = [measure_settled(self.rig.rig) for _ in range(self.config.run.teach_samples)]
            self.goals[key] = average_measurements(frames)
            if gate is not None:
                self.focus[key] = list(gate.last)
            if self.config.run.precision:
                frames += standstill_frames(self.rig.rig)
            self.standstill[key] = frames
        if gate is not None:
            gate.teach(self.focus[key])
        return self.goals[key]

    def label_frames(self, label: str) -> None:
        """Note what the next recorded frames (--record-frames) are measured for."""
        if self.rig.recorder is not None:
            self.rig.recorder.label = label

    def device_failed(self, exc: BaseException) -> bool:
        """``exc`` is a device or I/O failure, or it left the hexapod latched: the run must end."""
        hexapod = self.rig.hexapod
        return ends_the_run(exc) or (hexapod is not None and getattr(hexapod, "faulted", None) is not None)

    # -- phases -------------------------------------------------------------------------
    def calibrate(self) -> Calibration:
        started = time.monotonic()
        try:
            self.calibration = self.rig.calibrate(sweep_plan(self.quick))
        except Exception as exc:
            if not ends_the_run(exc):
                self.failures["calibration"] = ServoError(
                    "calibration-failed", f"{type(exc).__name__}: {exc}"
                )
            raise
        path = self.run.path / "calibration.json"
        self.calibration.save(path)
        if self.rig.calibration_points:  # the sphere centres behind the planes, for the report
            (self.run.path / "calibration-points.json").write_text(
                json.dumps(self.rig.calibration_points, indent=1) + "\n", encoding="utf-8"
            )
        self.run.note_calibration(path, self.calibration, time.monotonic() - started)
        return self.calibration

    def explore(self, ex: PaperExperiment) -> JacobianModel:
        """Identify the Jacobian for ``ex``'s DOFs at its goal (once per DOF set)."""
        label = f"{len(ex.dofs)}dof"
        if f"explore-{label}" in self.failures:
            raise self.failures[f"explore-{label}"]
        if ex.dofs not in self.models:
            self.goal(ex.goal)
            self.label_frames(f"explore-{label}")
            history = History(
                self.run.path / "logs" / f"explore-{label}.jsonl", {"phase": "explore", "dofs": ex.dofs}
            )
            try:
                model = identify(
                    self.rig.rig,
                    ex.dofs,
                    ex.stop,
                    plan=exploration_plan(self.config.run.exploration_samples),
                    history=history,
                )
            except BaseException as exc:
                if not isinstance(exc, Exception) or ends_the_run(exc):  # Ctrl-C, a lost device
                    try:
                        history.finish("aborted", type(exc).__name__, message=str(exc))
                    except OSError:  # the log ends if the disk lets it; the file is closed anyway
                        history.close()
                    raise
                failure = exc if isinstance(exc, ServoError) else ServoError(type(exc).__name__, str(exc))
                self.failures[f"explore-{label}"] = failure
                history.finish("rejected", failure.reason, message=str(exc))
                raise failure from exc
            history.finish("accepted", "gate-passed", cond=model.cond)
            self.run.save_jacobian(label, model)
            self.models[ex.dofs] = model
        return self.models[ex.dofs]

    def gains(self, ex: PaperExperiment, which: str) -> Gains:
        if which == "paper":
            return ex.gains
        error = self.config.run.tuned_model_error
        if ex.scheme == "ibvc" and ex.dofs in self.models:
            # The exploration's own residual, with a factor 2 margin, if larger than the default.
            measured = float(np.max(self.models[ex.dofs].relative_error)) * 2.0
            error = min(max(error, measured), 0.5)
        return tune_gains(ex.dofs, model_error=error)[0]

    def scheme(self, ex: PaperExperiment) -> IBVC | PBVC:
        goal = self.goal(ex.goal)
        if ex.scheme == "ibvc":
            return IBVC(self.explore(ex), goal)
        if self.calibration is None:
            failed = self.failures.get("calibration")
            raise failed or ServoError("not-calibrated", "PBVC needs the clear-plane calibration")
        return PBVC(self.calibration, goal, ex.dofs)

    def drive(
        self,
        scheme: IBVC | PBVC,
        gains: Gains,
        stop: StopCondition,
        *,
        settings: LoopSettings | None = None,
        hold_s: float = 0.0,
        **kwargs: Any,
    ) -> ServoResult:
        """One servo run in the configured mode (``settings``: the step loop's, default the session's;
        ``hold_s``: continuous mode stops no sooner than this after its start)."""
        if self.config.run.mode == "step":
            return scheme.run(self.rig.rig, gains, stop, settings=settings or self.settings, **kwargs)
        if not isinstance(self.rig.rig, HexapodRig):
            raise ServoError("unsupported-mode", "continuous mode needs a camera rig (HexapodRig)")
        r = self.config.run
        continuous = ContinuousSettings(
            period_s=r.continuous_period_s, watchdog_periods=r.watchdog_periods, hold_s=hold_s
        )
        approach = None if settings is None else settings.approach
        if approach is None:
            return run_continuous(self.rig.rig, scheme, gains, stop, settings=continuous, **kwargs)
        # Precision: continuous to the 3 um stop, then the final approach at standstill.
        assert settings is not None
        result = run_continuous(self.rig.rig, scheme, gains, r.tuned_stop, settings=continuous, **kwargs)
        log = kwargs.get("log_path")
        return approach_after(
            approach,
            self.rig.rig,
            scheme,
            result,
            limits=settings.limits(scheme.dofs),
            goal_pose=kwargs.get("goal_pose"),
            log_path=None if log is None else Path(log).with_suffix(".approach.jsonl"),
            header=kwargs.get("header"),
        )

    def check_mode(self, ex: PaperExperiment) -> None:
        """Refuse, before anything moves, an experiment the configured mode or the rig cannot run."""
        mode = self.config.run.mode
        if ex.pushes and mode != "continuous":
            raise ServoError(
                "unsupported-mode",
                f"{ex.name} pushes the target during one continuous run: use --mode continuous",
            )
        if ex.pushes:
            self.rig.push([0.0] * 6)  # reads the total push: raises on a rig that cannot push

    def servo(self, ex: PaperExperiment, which: str) -> dict[str, Any]:
        """One experiment with one gain set; never raises for a failure of the experiment itself."""
        started = time.monotonic()
        record: dict[str, Any] = {
            "name": ex.name,
            "scheme": ex.scheme,
            "gains": which,
            "dofs": list(ex.dofs),
            "plant": self.rig.plant,
            "goal": list(ex.goal),
            "mode": self.config.run.mode,
        }
        stop = self.stop(ex, which)
        record["stop"] = {"translation_um": stop.translation_um, "rotation_deg": stop.rotation_deg}
        segments = [ex.start, *ex.disturbances]
        regrabs_before = getattr(self.rig.rig, "regrabs", 0)
        logs: list[str] = []
        views = self.rig.views
        times: list[float | None] = []
        breakdowns: list[dict[str, float]] = []
        record["clock"] = "virtual" if self.rig.clock.virtual else "wall"
        histories: list[History] = []
        try:
            self.check_mode(ex)
            scheme = self.scheme(ex)
            if which == "tuned" and self.config.run.precision:
                scheme = precision_scheme(self, ex, scheme)
            elif which == "tuned" and isinstance(scheme, PBVC):
                scheme = platform_frame(self, ex, scheme)  # the paper's runs keep the paper's frame
            gains = self.gains(ex, which)
            record["kp"], record["ki"] = list(gains.kp), list(gains.ki)
            frames = self.standstill[tuple(ex.goal)]  # taken with the goal, by self.scheme
            budget = None
            if len(frames) >= 2:  # a scatter needs two frames
                budget = precision_budget(scheme, frames, self.rig.rig, self.config.run.teach_samples)
            settings, approach = self.settings, None
            if (
                budget is not None and which == "tuned" and self.config.run.precision
            ):  # the final approach (servo/approach.py)
                approach = FinalApproach.from_budget(budget)
                stop, settings = approach.handover, replace(settings, approach=approach)
                record["precision"] = approach.header()
            result = None
            if views is not None:
                views.start()
            if self.live is not None:
                self.live.start(f"{ex.name}.{which}", self.goal(ex.goal), ex.dofs)
            for i, start in enumerate(segments):
                if i == 0:
                    self.rig.move_to(start)
                else:
                    self.rig.disturb(start)
                log = self.run.step_log(ex.name, which, i)
                logs.append(log.name)
                pusher, hold = None, 0.0
                if ex.pushes:
                    fps = getattr(self.rig.rig.cameras[0], "fps", None)  # the simulated cameras' grid
                    grid = 1.0 / fps if fps else None
                    pusher = Pusher(self.rig.push, ex.pushes, grid).start()
                    # The stop rule waits for frames exposed after the last push (which waits up
                    # to a frame period for the middle between two exposures) and its first frame.
                    hold = ex.pushes[-1][0] + (grid or 0.0) + 2 * self.config.run.continuous_period_s
                self.label_frames(f"logs/{log.name}")
                try:
                    result = self.drive(
                        scheme,
                        gains,
                        stop,
                        settings=settings,
                        hold_s=hold,
                        goal_pose=ex.goal,
                        log_path=log,
                        on_step=None if self.live is None else self.live.step,
                        header={
                            "experiment": ex.name,
                            "gain_set": which,
                            "segment": i,
                            "start": list(start),
                            "goal": list(ex.goal),
                            **({"pushes": [[t, list(d)] for t, d in ex.pushes]} if ex.pushes else {}),
                        },
                    )
                finally:
                    if pusher is not None:
                        pusher.stop()
                if result.extra.get("approach_log"):  # continuous mode's final approach
                    logs.append(Path(result.extra["approach_log"]).name)
                histories.append(result.history)
                if pusher is not None:
                    record["pushes"] = recovery_times(
                        result.history, pusher.times, stop.tolerances(ex.dofs), ex.pushes
                    )
                    if pusher.error is not None:
                        raise ServoError("push-failed", f"{type(pusher.error).__name__}: {pusher.error}")
                times.append(result.time_to_position_s)
                breakdowns.extend([result.time_breakdown] if result.time_breakdown else [])
                if not result.converged:
                    break
            assert result is not None
            recovered = all(p["recovery_s"] is not None for p in record.get("pushes", []))
            pushed = len(record.get("pushes", [])) == len(ex.pushes)
            status, reason, message = result.status, result.reason, result.message
            if result.converged and not (recovered and pushed):
                status, reason = "not-recovered", "push-not-recovered"
                message = f"converged, but not back within the tolerance after every push: {record['pushes']}"
            record.update(
                converged=result.converged and len(logs) == len(segments) and recovered and pushed,
                status=status,
                reason=reason,
                message=message,
                steps=result.steps,
                iterations=result.iterations,
                segments=len(logs),
            )
            record.update(final_errors(result.history, ex.goal))
            record.update(final_estimate(result.history, ex.dofs))
            taught = self.goal(ex.goal).truth
            if taught is not None:
                taught_errors = final_errors(result.history, taught)
                record["final_error_taught_um"] = taught_errors["final_error_um"]
                record["final_error_taught_deg"] = taught_errors["final_error_deg"]
            record["budget"] = (
                None
                if budget is None
                else budget_entry(budget, approach, self.config.run.samples_per_step, record)
            )
        except Exception as exc:
            if self.device_failed(exc):
                raise  # a lost device ends the run (no further experiment drives the rig)
            record.update(
                converged=False,
                status="failed",
                reason=getattr(exc, "reason", type(exc).__name__),
                message=str(exc),
                steps=None,
                iterations=None,
                final_error_um=[None] * 3,
                final_error_deg=[None] * 3,
            )
        record.update(time_result(times, breakdowns, len(segments)))
        if self.config.run.mode == "continuous" and histories:
            record["loop_timing"] = loop_timing(histories)
        record["logs"] = logs
        if self.live is not None:
            self.live.stop()
        record["regrabs"] = getattr(self.rig.rig, "regrabs", 0) - regrabs_before
        record["wall_time_s"] = round(time.monotonic() - started, 3)
        if views is not None:  # after the wall time: drawing is not the experiment's
            record["views"] = views.save(self.run.path / "views", f"{ex.name}.{which}")
        self.run.append_result(record)
        return record


def time_result(
    times: Sequence[float | None], breakdowns: Sequence[dict[str, float]], segments: int
) -> dict[str, Any]:
    """``time_to_position_s``: rig seconds to position the part, summed over the segments (after
    each push the servo positions it again); None unless every segment converged. Its breakdown
    by cause, summed alike, and the time of each segment."""
    done = len(times) == segments and all(t is not None for t in times)
    total = sum(t for t in times if t is not None)
    parts = {k: round(sum(b[k] for b in breakdowns), 4) for k in (breakdowns[0] if breakdowns else {})}
    return {
        "time_to_position_s": round(total, 4) if done else None,
        "time_breakdown": parts if done else None,
        "time_to_position_segments_s": [None if t is None else round(t, 4) for t in times],
    }


def final_errors(history: Any, goal: Sequence[float] | np.ndarray) -> dict[str, list[float | None]]:
    """Signed ground truth of the last step: pose minus goal, translations in um, rotations in deg."""
    truth = next((r.truth for r in reversed(history.records) if r.truth is not None), None)
    if truth is None:
        return {"final_error_um": [None] * 3, "final_error_deg": [None] * 3}
    error = np.asarray(truth, float) - np.asarray(goal, float)
    return {
        "final_error_um": [round(float(v) * 1e3, 3) for v in error[:3]],
        "final_error_deg": [round(float(v), 5) for v in error[3:]],
    }


def final_estimate(history: Any, dofs: Sequence[str]) -> dict[str, Any]:
    """What the rig itself sees at the last step: the estimated pose error (current minus goal, um
    and deg; None for an axis the experiment does not servo) and the controller's pose (POS?)."""
    if not history.records:
        return {}
    last = history.records[-1]
    estimate = dict(zip(dofs, (-np.asarray(last.error, float)).tolist(), strict=True))
    return {
        "estimated_error_um": [
            None if k not in estimate else round(estimate[k] * 1e3, 3) for k in POSE_KEYS[:3]
        ],
        "estimated_error_deg": [None if k not in estimate else round(estimate[k], 5) for k in POSE_KEYS[3:]],
        "final_position": [round(float(v), 6) for v in last.position],
    }


def format_vector(values: Sequence[float | None] | None, digits: int = 1) -> str:
    """``[+1.0, -2.0, -]`` (a None entry as ``-``); ``-`` when there is no value at all."""
    if not values or all(v is None for v in values):
        return "-"
    return "[" + ", ".join("-" if v is None else f"{v:+.{digits}f}" for v in values) + "]"


def outcome_text(record: Mapping[str, Any]) -> str:
    """The final error for a progress line: the true one in simulation, else what the rig sees."""
    if any(v is not None for v in record.get("final_error_um") or []):
        return f"error {format_vector(record['final_error_um'], 3)} um"
    if record.get("estimated_error_um") is None:
        return "no final error (no step was measured)"
    return (
        f"estimated error {format_vector(record['estimated_error_um'], 3)} um, "
        f"{format_vector(record['estimated_error_deg'], 4)} deg (no ground truth), "
        f"final POS? {format_vector(record['final_position'], 4)} mm/deg"
    )


def run_experiments(
    session: Session,
    names: Sequence[str],
    gain_sets: Sequence[str] = GAIN_SETS,
    report: Callable[[str], None] = progress,
) -> list[dict[str, Any]]:
    results = []
    for name in names:
        ex = session.config.experiments[name]
        for which in gain_sets:
            record = session.servo(ex, which)
            state = "converged" if record["converged"] else f"NOT converged ({record['reason']})"
            if record["status"] == "failed":
                state += f": {record['message']}"
            report(
                f"{name} ({which} gains): {state}, "
                + (
                    ""
                    if record["steps"] is None
                    else f"{record['steps']} moves ({record['iterations']} iterations), "
                )
                + f"{outcome_text(record)}, "
                + (
                    f"{record['time_to_position_s']:.2f} s to position ({record['clock']} clock), "
                    if record.get("time_to_position_s") is not None
                    else ""
                )
                + f"{record['wall_time_s']:.1f} s wall"
                + (f", {record['regrabs']} re-grabs" if record.get("regrabs") else "")
            )
            results.append(record)
    return results


def default_out(command: str) -> Path:
    """Runs without --out go under ``runs/`` (ignored by git), never loose in the working directory."""
    return Path("runs") / f"{command}-{time.strftime('%Y%m%d-%H%M%S')}"
