"""Visual servo schemes: IBVC (estimated, gated image Jacobian) and PBVC (calibrated planes).

Typical use (the same code on the simulated rig and a real one)::

    goal = teach(rig)                                   # at the goal pose
    model = identify(rig, "5dof", stop)                 # exploration + gate (raises JacobianRejected)
    gains, _ = tune_gains(model.dofs, model_error=0.1)  # or paper_gains("ibvc-5dof")
    result = IBVC(model, goal).run(rig, gains, stop, log_path="run/steps.jsonl")
"""

from .gains import (
    EXPERIMENTS,
    PAPER_EXPERIMENTS,
    PUSH_EXPERIMENTS,
    Gains,
    PaperExperiment,
    closed_loop_poles,
    paper_gains,
    steps_to_converge,
    tune_gains,
)
from .ibvc import (
    IBVC,
    ExplorationPlan,
    GateSettings,
    JacobianModel,
    explore,
    identify,
    jacobian_from_exploration,
    jacobian_from_matrix,
    teach,
)
from .log import History, StepRecord, read_history
from .loop import LoopSettings, ServoResult, check_goal, run_servo
from .model import (
    DOF_MASKS,
    FEATURE_NAMES,
    POSE_KEYS,
    GoalOutsideWorkspace,
    JacobianRejected,
    Measurement,
    ServoError,
    StopCondition,
)
from .pbvc import PBVC
from .rig import HexapodRig, Rig

__all__ = [
    "DOF_MASKS",
    "EXPERIMENTS",
    "FEATURE_NAMES",
    "IBVC",
    "PAPER_EXPERIMENTS",
    "PBVC",
    "POSE_KEYS",
    "PUSH_EXPERIMENTS",
    "ExplorationPlan",
    "Gains",
    "GateSettings",
    "GoalOutsideWorkspace",
    "HexapodRig",
    "History",
    "JacobianModel",
    "JacobianRejected",
    "LoopSettings",
    "Measurement",
    "PaperExperiment",
    "Rig",
    "ServoError",
    "ServoResult",
    "StepRecord",
    "StopCondition",
    "check_goal",
    "closed_loop_poles",
    "explore",
    "identify",
    "jacobian_from_exploration",
    "jacobian_from_matrix",
    "paper_gains",
    "read_history",
    "run_servo",
    "steps_to_converge",
    "teach",
    "tune_gains",
]
