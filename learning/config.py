"""Self-play run configuration and its presets: the one place the run's sizes are set.

Only the standard library, the task/planner name tables and the crane's randomisation
ranges are imported, so the command line can list presets without loading PyTorch.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any

from sbnc.infra.validation import check_int, check_positive
from sbnc.planners import PLANNER_NAMES, Planner, make_planner
from sbnc.tasks import TASK_NAMES
from sbnc.tasks.crane import PUBLISHED_RANDOMIZATION, WIDE_RANDOMIZATION, CraneRandomization


@dataclass(frozen=True)
class SelfPlayConfig:
    """Everything that defines a self-play run (stored in every checkpoint).

    Attributes:
        task: task name.
        planner: the SBPC planner pi_SBPC (SBNC in the paper).
        num_samples: N of the planner; None for the task's tuned value.
        noise_level: the planner's (initial) noise level; None for the tuned value.
        planner_iterations: SBPC iterations T per planned state (data and evaluation).
        learning_iterations: N_l.
        states_per_iteration: N_D, states planned per learning iteration.
        batch_size: states per jitted ``plan`` call.
        eval_states: held-out states of the evaluation.
        aggregate: train on every dataset so far (True) or on the newest only.
        hidden: hidden layer widths of the MLP.
        learning_rate: Adam's step size.
        max_epochs: most passes over the training set per learning iteration.
        train_batch_size: minibatch size of the regression.
        patience: epochs without a validation improvement before stopping early.
        val_fraction: share of each dataset held out for validation.
        seed: the run's seed (>= 0); every random stream derives from it.
        backend: rollout backend name; None for the planners' default.
        randomize: plan the self-play data under randomised f_sim, each state under its own
            draw from ``randomization`` (False: every state under the nominal model).
        randomization: the crane's ranges for ``randomize`` (the published ones by
            default; their damping range scales a joint damping of 1e-4, so it changes
            nearly nothing); the other tasks' randomisations are fixed.
        conditioned: the prior reads the model too: its input is the state vector followed
            by the parameter vector each state was planned under (needs ``randomize``,
            since under f_sim alone that vector never changes). In evaluation it reads
            the evaluated model's parameters, as the planner plans with them.
        ood_randomization: the ranges of the out-of-distribution evaluation's f_real
            (one draw per held-out state), by default wider than the published ones in
            payload mass, kp, the servos' kv, the cable's damping and the hoist's force.
        ddp: train the prior data-parallel (PyTorch DDP) over every GPU when it is on a
            GPU and several are visible; an execution setting, since the weights match
            single-device training up to float rounding.
    """

    task: str = "crane"
    planner: str = "sbnc"
    num_samples: int | None = None
    noise_level: float | None = None
    planner_iterations: int = 100
    learning_iterations: int = 8
    states_per_iteration: int = 2048
    batch_size: int = 256
    eval_states: int = 256
    aggregate: bool = True
    hidden: tuple[int, ...] = (256, 256)
    learning_rate: float = 1e-3
    max_epochs: int = 300
    train_batch_size: int = 256
    patience: int = 30
    val_fraction: float = 0.1
    seed: int = 0
    backend: str | None = None
    randomize: bool = False
    randomization: CraneRandomization = PUBLISHED_RANDOMIZATION
    conditioned: bool = False
    ood_randomization: CraneRandomization = WIDE_RANDOMIZATION
    ddp: bool = True

    def __post_init__(self) -> None:
        if self.task not in TASK_NAMES:
            raise ValueError(f"unknown task {self.task!r}; choose one of: {', '.join(TASK_NAMES)}")
        if self.planner not in PLANNER_NAMES:
            raise ValueError(
                f"unknown planner {self.planner!r}; choose one of: {', '.join(PLANNER_NAMES)}"
            )
        for name in (
            "planner_iterations",
            "learning_iterations",
            "batch_size",
            "eval_states",
            "max_epochs",
            "train_batch_size",
            "patience",
        ):
            check_int(name, getattr(self, name), 1)
        # A training and a validation sample at least.
        check_int("states_per_iteration", self.states_per_iteration, 2)
        check_int("seed", self.seed, 0)
        if self.num_samples is not None:
            check_int("num_samples", self.num_samples, 1)
        if self.noise_level is not None:
            check_positive("noise_level", self.noise_level)
        check_positive("learning_rate", self.learning_rate)
        check_positive("val_fraction", self.val_fraction)
        if not self.val_fraction < 1:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction!r}")
        if not isinstance(self.hidden, tuple | list) or not self.hidden:
            raise ValueError(f"hidden must be positive layer widths, got {self.hidden!r}")
        for width in self.hidden:
            check_int("hidden layer width", width, 1)
        if self.conditioned and not self.randomize:
            raise ValueError(
                "a conditioned prior needs randomised self-play (randomize): under the "
                "nominal model alone its parameter input never changes"
            )

    def make_planner(self) -> Planner:
        """pi_SBPC: the planner tuned for the task, ``num_samples`` and ``noise_level`` if set."""
        overrides = {
            k: v
            for k, v in (("num_samples", self.num_samples), ("noise_level", self.noise_level))
            if v is not None
        }
        return make_planner(self.planner, self.task, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """The configuration as JSON-compatible values (tuples become lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))


# Two CPU cores, well under 10 minutes end to end on the crane: few samples and states.
# Planned under randomised f_sim, with as many iterations per state as the quick evaluation
# plans (40) and a 128 x 128 MLP trained with a long patience, its prior brings pi_SBPC+LM
# below pi_SBPC in the quick sim-to-real evaluation, reaching pi_SBPC's final cost in far
# fewer than half the iterations for every training seed measured (docs/results.md).
_QUICK = SelfPlayConfig(
    num_samples=16,
    planner_iterations=40,
    learning_iterations=4,
    states_per_iteration=128,
    batch_size=32,
    eval_states=16,
    hidden=(128, 128),
    max_epochs=600,
    train_batch_size=32,
    patience=150,
    randomize=True,
)

PRESETS: dict[str, SelfPlayConfig] = {
    "quick": _QUICK,
    # Two CPU cores, about 15 minutes: quick with the quick evaluation's own search for the
    # dataset plans (N = 32, T = 40) and 5 x 384 states, conditioned on the model and planned
    # over the wide ranges, so that outside the published ranges the prior alone is close to
    # pi_SBPC.
    "robust": dataclasses.replace(
        _QUICK,
        num_samples=32,
        learning_iterations=5,
        states_per_iteration=384,
        randomization=WIDE_RANDOMIZATION,
        conditioned=True,
    ),
    # One GPU, minutes end to end (docs/results.md): 100 SBNC steps of N = 64 per state,
    # 1024 states per learning iteration (aggregated), N_l = 5.
    "paper": SelfPlayConfig(
        num_samples=64,
        planner_iterations=100,
        learning_iterations=5,
        states_per_iteration=1024,
        batch_size=1024,
        eval_states=256,
        hidden=(256, 256),
        max_epochs=300,
        train_batch_size=256,
        patience=30,
    ),
}


def preset(name: str, **overrides: Any) -> SelfPlayConfig:
    """A preset configuration with fields replaced (e.g. ``task="pendulum"``).

    Raises:
        ValueError: for an unknown preset name or an invalid field value.
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of: {', '.join(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)
