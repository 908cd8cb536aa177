"""What the arm executes while the expert demonstrates: the states a deployed policy will visit,
labelled with the expert's own commands.

A policy cloned from clean expert runs only knows the expert's path; under a safety filter, or
after its own small errors, it is elsewhere and has never seen what to do there. Two standard
remedies, both leaving the *recorded* action the expert's command (so the policy learns to get on
with the task from those states, not to be safe by itself):

* ``dataset.filtered_fraction``: that share of episodes runs the expert's commands through the
  recipe's E2E-CBF filter against the measured state, so the data holds the states a safety filter
  leads the arm to (held at a wall, pulled in around a zone) and the expert's next command there.
* ``dataset.action_noise`` (DART, Laskey et al. 2017): a slowly varying Gaussian offset
  (Ornstein–Uhlenbeck, correlation time ``action_noise_tau``) on the executed arm joints.

Which episodes are filtered, and the noise, are functions of the episode seed alone.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch

from barrierflow.config.recipe import Recipe


class Execution:
    """The command the arm executes at each step of one episode, given the expert's command."""

    def __init__(self, action_filter: Any, noise_std: float, decay: float, rng: np.random.Generator) -> None:
        self.filter = action_filter
        self.noise_std = noise_std
        self.decay = decay
        self.rng = rng
        self.offset: np.ndarray | None = None

    @property
    def filtered(self) -> bool:
        """Whether this episode's commands go through the safety filter."""
        return self.filter is not None

    def __call__(self, command: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """The executed command for the expert's ``command`` from the ``measured`` state (env units)."""
        executed = np.array(command, dtype=np.float64)
        if self.noise_std > 0.0:
            arm = executed.shape[0] - 1  # the gripper's command is left alone: a grasp is not a path
            draw = self.rng.standard_normal(arm)
            if self.offset is None:
                self.offset = self.noise_std * draw
            else:
                self.offset = self.decay * self.offset + self.noise_std * math.sqrt(1 - self.decay**2) * draw
            executed[:arm] += self.offset
        if self.filter is not None:
            q = torch.as_tensor(measured, dtype=torch.float64)
            executed = self.filter.filter(torch.as_tensor(executed), q).numpy()
        return executed


class Perturbation:
    """Builds each episode's :class:`Execution` from the recipe's ``dataset`` settings; ``None``
    where the episode executes the expert's commands unchanged."""

    def __init__(self, recipe: Recipe) -> None:
        cfg = recipe.dataset
        self.fraction = float(cfg.filtered_fraction)
        self.noise_std = float(cfg.action_noise)
        self.decay = math.exp(-1.0 / (recipe.env.fps * cfg.action_noise_tau))
        self._recipe = recipe
        self._kinematics: Any = None

    @property
    def active(self) -> bool:
        """Whether any episode is perturbed."""
        return self.fraction > 0.0 or self.noise_std > 0.0

    def for_episode(self, seed: int) -> Execution | None:
        """The execution of episode ``seed`` (deterministic in the seed)."""
        if not self.active:
            return None
        rng = np.random.default_rng([seed, 0x5AFE])
        action_filter = self._filter() if rng.random() < self.fraction else None
        return Execution(action_filter, self.noise_std, self.decay, rng)

    def _filter(self) -> Any:
        recipe = self._recipe
        if not recipe.safety.barriers:
            raise ValueError(
                f"dataset.filtered_fraction={self.fraction}: recipe {recipe.name!r} has no safety.barriers to filter by"
            )
        from barrierflow.sim.robots import filter_kinematics

        if self._kinematics is None:
            self._kinematics = filter_kinematics(recipe.env.robot, list(recipe.safety.barriers))
        spec = dataclasses.replace(recipe.safety, method="e2e_cbf", dt=1.0 / recipe.env.fps)
        return spec.build(self._kinematics)  # fresh per episode: the filter keeps no state between them
