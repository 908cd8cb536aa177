"""What the arm executes while the expert demonstrates: the states a deployed policy will visit,
labelled with the expert's own commands.

A policy cloned from clean expert runs only knows the expert's path; under a safety filter, or
after its own small errors, it is elsewhere and has never seen what to do there. Two standard
remedies, both leaving the *recorded* action the expert's command (so the policy learns to get on
with the task from those states, not to be safe by itself):

* ``dataset.filtered_fraction``: that share of episodes runs the expert's commands through a safety
  filter, so the data holds the states a filter leads the arm to (held at a wall, pulled in around a
  zone) and the expert's next command there. ``dataset.filter`` picks which: ``e2e_cbf`` filters
  each command against the measured state; ``cbf_fm`` runs the recipe's CBF-FM on the expert's
  upcoming chunk (its next ``policy.chunk_size`` commands, as a concentrated flow) and executes
  ``policy.n_action_steps`` of it, as a deployed CBF-FM policy would.
* ``dataset.action_noise`` (DART, Laskey et al. 2017): a slowly varying Gaussian offset
  (Ornstein–Uhlenbeck, correlation time ``action_noise_tau``) on the executed arm joints.

Which episodes are filtered, and the noise, are functions of the episode seed alone.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

import numpy as np
import torch

from barrierflow.config.recipe import Recipe


def upcoming_commands(expert: Any, count: int) -> np.ndarray:
    """The expert's next ``count`` commands (count, n), from a copy: the expert itself does not advance."""
    ahead = copy.copy(expert)
    ahead.plan = [dataclasses.replace(seg) for seg in expert.plan]  # act() sizes a segment when it starts it
    return np.stack([ahead.act() for _ in range(count)]).astype(np.float64)


class ChunkFilter:
    """The recipe's CBF-FM on the expert's upcoming chunk, executed with the recipe's receding horizon."""

    def __init__(self, callback: Any, horizon: int, execute: int, steps: int) -> None:
        self.callback = callback
        self.horizon = horizon
        self.execute = execute
        self.steps = steps
        self.queue: list[np.ndarray] = []

    def __call__(self, command: np.ndarray, offset: np.ndarray | None, expert: Any, measured: np.ndarray) -> np.ndarray:
        """The executed command: the next of the filtered chunk, planned from ``measured`` when the queue is empty."""
        from barrierflow.flow import Sampler
        from barrierflow.flow.synthetic import concentrated_velocity

        if not self.queue:
            target = np.concatenate([command[None], upcoming_commands(expert, self.horizon - 1)])
            if offset is not None:
                target[:, : offset.shape[0]] += offset
            x1 = torch.as_tensor(target)[None]
            state = torch.as_tensor(measured, dtype=torch.float64)[None]
            sampler = Sampler(concentrated_velocity, self.steps, callbacks=[self.callback])
            chunk, _ = sampler.sample(z0=x1.clone(), condition=x1, robot_state=state)
            self.queue = list(chunk[0, : self.execute].numpy())
        return self.queue.pop(0)


class Execution:
    """The command the arm executes at each step of one episode, given the expert's command."""

    def __init__(
        self,
        action_filter: Any,
        noise_std: float,
        decay: float,
        rng: np.random.Generator,
        expert: Any = None,
    ) -> None:
        self.filter = action_filter
        self.noise_std = noise_std
        self.decay = decay
        self.rng = rng
        self.expert = expert
        self.offset: np.ndarray | None = None

    @property
    def filtered(self) -> bool:
        """Whether this episode's commands go through a safety filter."""
        return self.filter is not None

    def __call__(self, command: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """The executed command for the expert's ``command`` from the ``measured`` state (env units)."""
        command = np.asarray(command, dtype=np.float64)
        if self.noise_std > 0.0:
            arm = command.shape[0] - 1  # the gripper's command is left alone: a grasp is not a path
            draw = self.rng.standard_normal(arm)
            if self.offset is None:
                self.offset = self.noise_std * draw
            else:
                self.offset = self.decay * self.offset + self.noise_std * math.sqrt(1 - self.decay**2) * draw
        if isinstance(self.filter, ChunkFilter):
            return self.filter(command, self.offset, self.expert, np.asarray(measured, dtype=np.float64))
        executed = command.copy()
        if self.offset is not None:
            executed[: self.offset.shape[0]] += self.offset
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
        self.kind = cfg.filter
        self._recipe = recipe
        self._kinematics: Any = None

    @property
    def active(self) -> bool:
        """Whether any episode is perturbed."""
        return self.fraction > 0.0 or self.noise_std > 0.0

    def for_episode(self, seed: int, expert: Any = None) -> Execution | None:
        """The execution of episode ``seed`` (deterministic in the seed); ``expert`` is the one
        demonstrating it (the ``cbf_fm`` filter plans on its upcoming commands)."""
        if not self.active:
            return None
        rng = np.random.default_rng([seed, 0x5AFE])
        action_filter = self._filter(expert) if rng.random() < self.fraction else None
        return Execution(action_filter, self.noise_std, self.decay, rng, expert)

    def _filter(self, expert: Any) -> Any:
        recipe = self._recipe
        if not recipe.safety.barriers:
            raise ValueError(
                f"dataset.filtered_fraction={self.fraction}: recipe {recipe.name!r} has no safety.barriers to filter by"
            )
        from barrierflow.sim.robots import filter_kinematics

        if self._kinematics is None:
            self._kinematics = filter_kinematics(recipe.env.robot, list(recipe.safety.barriers))
        if self.kind == "e2e_cbf":  # fresh per episode: the filter keeps no state between them
            return recipe.safety.build_as("e2e_cbf", self._kinematics, recipe.env.fps)
        if expert is None:
            raise ValueError("dataset.filter='cbf_fm': for_episode needs the expert (its upcoming commands)")
        pol = recipe.policy
        callback = recipe.safety.build_as("cbf_fm", self._kinematics, recipe.env.fps)
        return ChunkFilter(callback, pol.chunk_size, pol.n_action_steps or pol.chunk_size, pol.num_steps)
