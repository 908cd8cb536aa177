"""``BarrierflowSafePolicy``: the wrapped π0 / π0.5 / SmolVLA, sampled through barrierflow's Sampler.

LeRobot's pre-processor (normalise, tokenise) and post-processor (unnormalise) run outside the
policy, as for the wrapped one: ``select_action`` receives the pre-processed batch and returns a
normalised action. Inside, each chunk is sampled by :class:`barrierflow.flow.Sampler` with the
CBF-FM callback, whose barriers see physical units (degrees, the SO-101 MJCF's kinematics)
through the post-processor's exact affine map; the measured joint state is
``observation.state`` un-normalised with the pre-processor's stats.

A chunk is sent only with a certificate: finite, no relaxed barrier rows, no singular ∇h, and
every waypoint's exact barrier ≥ 0 once clipped to the robot model's joint range (what the
servos will execute). Otherwise the policy holds the last safe command (the measured
state before the first) for one control period, logs why and counts it
(:attr:`BarrierflowSafePolicy.safety_report`), and samples again at the next tick.

Saved layout (``save_pretrained``)::

    config.json                  type barrierflow_safe, safety section, base_path "base"
    model.safetensors            the wrapper's own tensors: action and state affine maps
    policy_{pre,post}processor*  the wrapped policy's LeRobot processors (what lerobot-rollout loads)
    base/                        the wrapped checkpoint (config.json, model.safetensors, tiny spec)
"""

from __future__ import annotations

import copy
import json
import logging
import os
import shutil
import tempfile
from collections import Counter, deque
from pathlib import Path
from typing import Any

import torch
from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE
from safetensors.torch import load_file, save_file

from barrierflow.flow import ActionSpace
from barrierflow.flow.action_space import inverse_affine
from barrierflow.kinematics import ChainKinematics
from barrierflow.policies.lerobot import (
    action_space_of,
    adapter_class,
    load_lerobot_policy,
    make_processors,
    save_lerobot_policy,
)
from barrierflow.policies.lerobot.loading import read_pretrained_config, resolve_pretrained, saved_tokenizer
from barrierflow.sim.robots import ROBOTS
from lerobot_policy_barrierflow.configuration_barrierflow_safe import POLICY_TYPE, BarrierflowSafeConfig, SafetySection

logger = logging.getLogger(__name__)

BASE_DIR = "base"
WEIGHTS_FILE = "model.safetensors"
TOKENIZER_DIR = "tokenizer"
PROCESSOR_GLOB = "policy_*processor*"
SPACE_KEYS = ("action_scale", "action_shift", "state_scale", "state_shift")
CERTIFICATE_TOLERANCE = 1e-9  # exact per-waypoint barrier ≥ −tol counts as safe


def _state_affine(preprocessor: Any, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(scale, shift)`` with ``state = normalised · scale + shift``: the inverse of LeRobot's state normaliser."""
    from lerobot.processor import NormalizerProcessorStep

    ones, zeros = torch.ones(dim, dtype=torch.float64), torch.zeros(dim, dtype=torch.float64)
    step = next((s for s in getattr(preprocessor, "steps", []) if isinstance(s, NormalizerProcessorStep)), None)
    mode = NormalizationMode.IDENTITY if step is None else step.norm_map.get(FeatureType.STATE)
    stats = None if step is None else step._tensor_stats.get(OBS_STATE)
    if mode in (None, NormalizationMode.IDENTITY) or stats is None:
        return ones, zeros

    return inverse_affine(stats, mode, step.eps, OBS_STATE, std_eps=step.eps)  # normalised = (x − mean)/(std + eps)


def _joint_range(robot: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """The actuators' ranges of the robot's MJCF in LeRobot units (what the simulated servos accept)."""
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(robot.mjcf))
    ids = [model.actuator(j).id for j in robot.joints] + [model.actuator(robot.gripper_actuator).id]
    lo, hi = model.actuator_ctrlrange[ids, 0], model.actuator_ctrlrange[ids, 1]
    g_lo, g_hi = float(lo[-1]), float(hi[-1])
    a, b = robot.from_joint(lo, g_lo, g_hi), robot.from_joint(hi, g_lo, g_hi)
    return torch.as_tensor(a.clip(max=b), dtype=torch.float64), torch.as_tensor(b.clip(min=a), dtype=torch.float64)


def _resolve_base(config: BarrierflowSafeConfig) -> Path:
    """``base_path`` relative to the safe checkpoint's directory when it lies there, else as given."""
    if config.pretrained_path is not None and not Path(config.base_path).is_absolute():
        local = Path(config.pretrained_path) / config.base_path
        if local.is_dir():
            return local
    return resolve_pretrained(config.base_path)


class BarrierflowSafePolicy(PreTrainedPolicy):
    """A LeRobot π0 / π0.5 / SmolVLA whose chunks are sampled with CBF-FM and sent only when certified."""

    config_class = BarrierflowSafeConfig
    name = POLICY_TYPE

    def __init__(
        self,
        config: BarrierflowSafeConfig,
        *,
        base: Any = None,
        preprocessor: Any = None,
        postprocessor: Any = None,
        tokenizer: Any = None,
        spaces: dict[str, torch.Tensor] | None = None,
    ) -> None:
        config.validate()
        super().__init__(config)
        directory = None
        if base is None:
            directory = _resolve_base(config)
            base = load_lerobot_policy(directory, device=config.device or "cpu")
        adapter = adapter_class(getattr(base.config, "type", None), f"policy.base_path ({POLICY_TYPE} wraps it)")
        self.base = base
        self._sync_config(base.config)
        robot = ROBOTS[config.safety.robot]
        action_dim = base.config.output_features[ACTION].shape[0]
        if action_dim != robot.dof:
            raise ValueError(
                f"policy.safety.robot={robot.name!r}: the wrapped policy's action has {action_dim} dims, the robot "
                f"model has {robot.dof} ({', '.join(robot.names)}); wrap a policy trained on this robot"
            )
        state = base.config.input_features.get(OBS_STATE)
        self.state_dim = 0 if state is None else state.shape[0]
        needs_state = config.safety.e2e or any(spec.get("from_state") for spec in config.safety.terms)
        if needs_state and self.state_dim != action_dim:
            raise ValueError(
                f"policy.safety: e2e / from_state terms need {OBS_STATE} in action units ({action_dim} dims), "
                f"the wrapped policy's state has {self.state_dim}"
            )
        self.tokenizer = tokenizer
        self.processors = (preprocessor, postprocessor)
        if spaces is None:
            spaces = self._spaces_from_processors(directory, action_dim)
        self._register_spaces(spaces, action_dim)
        self.joint_low, self.joint_high = _joint_range(robot)
        self.kinematics = ChainKinematics.from_mjcf(
            robot.mjcf, config.safety.frames(), joints=[*robot.joints, None], units=robot.units,
            root_body=robot.base_body,
        )
        self.cbf = config.safety.as_safety_config("cbf_fm").build(self.kinematics) if config.safety.cbf_fm else None
        self.e2e = config.safety.as_safety_config("e2e_cbf").build(self.kinematics) if config.safety.e2e else None
        self.flow = adapter(base, self.action_space)
        self._source_dir: Path | None = None
        self.last_trace = None
        self._reset_report()
        self.reset()

    # -- construction helpers --------------------------------------------------------------
    @classmethod
    def wrap(
        cls,
        base: Any,
        safety: SafetySection,
        *,
        tokenizer: Any = None,
        stats: Any = None,
        preprocessor: Any = None,
        postprocessor: Any = None,
        n_action_steps: int | None = None,
        device: str = "cpu",
    ) -> BarrierflowSafePolicy:
        """Wrap ``base`` (a π0/π0.5/SmolVLA object, a local directory or a hub id) with ``safety``.

        The processors come from ``preprocessor``/``postprocessor``, else are built from ``stats``
        or loaded from the checkpoint directory (``tokenizer`` replaces the one LeRobot downloads).
        """
        directory = None
        if isinstance(base, str | Path):
            directory = resolve_pretrained(base)
            tokenizer = tokenizer if tokenizer is not None else saved_tokenizer(directory)
            base = load_lerobot_policy(directory, device=device)
        if preprocessor is None or postprocessor is None:
            preprocessor, postprocessor = make_processors(base, stats, tokenizer, pretrained_dir=directory)
        config = BarrierflowSafeConfig(
            base_path=BASE_DIR, safety=safety, n_action_steps=n_action_steps, device=device
        )
        return cls(config, base=base, preprocessor=preprocessor, postprocessor=postprocessor, tokenizer=tokenizer)

    def _sync_config(self, base_config: Any) -> None:
        """Features, chunking and type of the wrapped policy, copied into this config."""
        config = self.config
        config.base_type = base_config.type
        config.input_features = copy.deepcopy(base_config.input_features)
        config.output_features = copy.deepcopy(base_config.output_features)
        config.chunk_size = int(base_config.chunk_size)
        config.n_action_steps = int(config.n_action_steps or base_config.n_action_steps)
        if config.n_action_steps > config.chunk_size:
            raise ValueError(
                f"policy.n_action_steps={config.n_action_steps}: at most the chunk size {config.chunk_size}"
            )

    def _spaces_from_processors(self, directory: Path | None, action_dim: int) -> dict[str, torch.Tensor]:
        preprocessor, postprocessor = self.processors
        if postprocessor is None:
            if directory is None:
                raise ValueError("pass preprocessor= and postprocessor= with an in-memory base policy")
            self.tokenizer = self.tokenizer if self.tokenizer is not None else saved_tokenizer(directory)
            preprocessor, postprocessor = make_processors(self.base, None, self.tokenizer, pretrained_dir=directory)
            self.processors = (preprocessor, postprocessor)
        space = action_space_of(self.base, postprocessor)
        state_scale, state_shift = _state_affine(preprocessor, self.state_dim)
        return {
            "action_scale": space.scale, "action_shift": space.shift,
            "state_scale": state_scale, "state_shift": state_shift,
        }

    def _register_spaces(self, spaces: dict[str, torch.Tensor], action_dim: int) -> None:
        missing = sorted(set(SPACE_KEYS) - set(spaces))
        unexpected = sorted(set(spaces) - set(SPACE_KEYS))
        if missing or unexpected:
            raise ValueError(
                f"{WEIGHTS_FILE}: missing tensors {missing}, unexpected {unexpected}; expected {SPACE_KEYS}"
            )
        for key in SPACE_KEYS:
            want = action_dim if key.startswith("action") else self.state_dim
            if spaces[key].numel() != want:
                raise ValueError(f"{WEIGHTS_FILE}: {key} has {spaces[key].numel()} values, expected {want}")
            self.register_buffer(key, spaces[key].to(torch.float64).flatten().clone())
        self.action_space = ActionSpace(self.action_scale, self.action_shift, self.base.config.max_action_dim)

    # -- LeRobot's policy API ---------------------------------------------------------------
    def reset(self) -> None:
        """Clear the action queue and the held command (called when an episode starts)."""
        self.base.reset()
        self._queue: deque[torch.Tensor] = deque()
        self._last_safe: torch.Tensor | None = None

    def get_optim_params(self) -> dict:
        raise NotImplementedError(f"{POLICY_TYPE} is an inference wrapper: fine-tune the wrapped policy instead")

    def forward(self, batch: dict[str, torch.Tensor]) -> Any:
        raise NotImplementedError(f"{POLICY_TYPE} is an inference wrapper: train the wrapped policy instead")

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, torch.Tensor], **kwargs: Any) -> torch.Tensor:
        """The certified chunk ``(B, chunk_size, action_dim)``, normalised like the wrapped policy's.

        Rows whose certificate fails hold their last safe command for the whole chunk.
        LeRobot's RTC arguments (``inference_delay``, ``prev_chunk_left_over``) are refused.
        """
        noise = kwargs.pop("noise", None)
        if kwargs:
            raise NotImplementedError(
                f"{POLICY_TYPE}.predict_action_chunk: {sorted(kwargs)} are LeRobot RTC arguments; RTC guidance "
                "is not composed with CBF-FM's certificate. Use --inference.type=sync"
            )
        chunk, certified = self._sample_certified(batch, noise)
        hold = self._hold(batch, chunk)
        return self._normalise(torch.where(certified[:, None, None], chunk, hold[:, None]))

    @torch.no_grad()
    def select_action(self, batch: dict[str, torch.Tensor], **kwargs: Any) -> torch.Tensor:
        """One normalised action ``(B, action_dim)``: from the queue of certified chunks, E2E-filtered if on."""
        self.eval()
        if not self._queue:
            chunk, certified = self._sample_certified(batch, kwargs.pop("noise", None))
            if bool(certified.all()):
                self._queue.extend(chunk[:, : self.config.n_action_steps].transpose(0, 1))
            else:  # hold for one control period, then sample again
                self._queue.append(torch.where(certified[:, None], chunk[:, 0], self._hold(batch, chunk)))
        action = self._queue.popleft()
        if self.e2e is not None:
            measured = self.measured_state(batch)
            filtered = self.e2e.filter(action, measured)
            self.safety_report["e2e_corrected_actions"] += int(((filtered - action).abs().amax(-1) > 1e-9).sum())
            action = filtered
        self._last_safe = action
        return self._normalise(action)

    def supports_rtc(self) -> bool:
        """False: LeRobot's RTC guidance would act outside CBF-FM's certificate (lerobot-rollout refuses rtc)."""
        return False

    # -- sampling and the certificate ---------------------------------------------------------
    def measured_state(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The robot's measured joint state in physical units, from the pre-processed ``observation.state``."""
        if OBS_STATE not in batch or self.state_dim == 0:
            raise ValueError(f"batch: no {OBS_STATE!r}; the measured state is needed for e2e / from_state terms")
        state = batch[OBS_STATE].to(torch.float64)
        return state[..., : self.state_dim] * self.state_scale + self.state_shift

    def _sample_certified(
        self, batch: dict[str, torch.Tensor], noise: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One physical chunk ``(B, H, dim)`` and which rows carry a certificate ``(B,)``."""
        report = self.safety_report
        report["chunks"] += 1
        same_units = self.state_dim == self.action_space.dim and OBS_STATE in batch
        robot_state = self.measured_state(batch).to(torch.float32) if same_units else None
        callbacks = [self.cbf] if self.cbf is not None else []
        try:
            chunk, trace = self.flow.sample(
                batch, callbacks, noise=noise, kinematics=self.kinematics, robot_state=robot_state
            )
        except ValueError as err:  # the Sampler refuses NaN/inf from the policy
            if "non-finite" not in str(err):
                raise
            batch_size = next(v.shape[0] for v in batch.values() if isinstance(v, torch.Tensor))
            self._reject(torch.ones(batch_size, dtype=torch.bool), f"the policy returned NaN/inf ({err})")
            empty = torch.zeros(batch_size, self.config.chunk_size, self.action_space.dim, dtype=torch.float64)
            return empty, torch.zeros(batch_size, dtype=torch.bool)
        self.last_trace = trace
        # the servos cannot go beyond their range: certify the chunk as it will be executed
        chunk = torch.minimum(torch.maximum(chunk.to(torch.float64), self.joint_low), self.joint_high)
        certified = torch.ones(chunk.shape[0], dtype=torch.bool)
        if self.cbf is not None:
            summary = trace.summary
            min_h = self.cbf.waypoint_h(chunk, self.kinematics).flatten(1).amin(1)
            checks = (
                (summary["cbf_relaxed_steps"] > 0, "relaxed barrier rows (the box and the barrier are incompatible)"),
                (summary["cbf_singular_steps"] > 0, "a vanishing barrier gradient (singular ∇h)"),
                (min_h < -CERTIFICATE_TOLERANCE, "a waypoint ends inside a barrier (min h < 0)"),
            )
            reasons = [(failed.cpu().bool(), why) for failed, why in checks]
            for failed, _ in reasons:
                certified &= ~failed
            if not bool(certified.all()):
                self._reject(~certified, "; ".join(why for failed, why in reasons if bool(failed.any())), reasons)
        return chunk, certified

    def _reject(self, rows: torch.Tensor, summary: str, reasons: list | None = None) -> None:
        """Count the rejected samples once, each failed check separately, and log why."""
        report = self.safety_report
        report["rejected_chunks"] += int(rows.sum())
        for failed, why in reasons or [(rows, summary)]:
            report["reasons"][why] += int(failed.sum())
        logger.warning("%s: chunk not sent for %d sample(s): %s; holding the last safe command", POLICY_TYPE,
                       int(rows.sum()), summary)

    def _hold(self, batch: dict[str, torch.Tensor], chunk: torch.Tensor) -> torch.Tensor:
        """The command to hold ``(B, dim)``: the last one sent, else the measured state."""
        if self._last_safe is not None:
            return self._last_safe.to(chunk)
        if self.state_dim != self.action_space.dim or OBS_STATE not in batch:
            raise RuntimeError(
                f"{POLICY_TYPE}: the first chunk has no certificate and there is no measured joint state "
                f"({OBS_STATE} in action units) to hold; refusing to send an uncertified command"
            )
        return self.measured_state(batch).to(chunk)

    def _normalise(self, physical: torch.Tensor) -> torch.Tensor:
        """Physical action(s) → the normalised space the post-processor expects (float32)."""
        return ((physical - self.action_shift) / self.action_scale).to(torch.float32)

    def _reset_report(self) -> None:
        """Counters over the policy's life (not reset per episode): chunks, rejected chunks and why."""
        self.safety_report = {"chunks": 0, "rejected_chunks": 0, "e2e_corrected_actions": 0, "reasons": Counter()}

    # -- save / load (safetensors + JSON) ---------------------------------------------------------
    def _save_pretrained(self, save_directory: Path, state_dict: Any = None) -> None:
        save_directory = Path(save_directory)
        config = copy.copy(self.config)
        config.base_path, config.pretrained_path = BASE_DIR, None
        config._save_pretrained(save_directory)
        save_lerobot_policy(self.base, save_directory / BASE_DIR)
        self._save_processors(save_directory)
        tmp = save_directory / f".{WEIGHTS_FILE}.tmp"
        save_file({key: getattr(self, key).contiguous() for key in SPACE_KEYS}, str(tmp))
        os.replace(tmp, save_directory / WEIGHTS_FILE)

    def _save_processors(self, directory: Path) -> None:
        """The wrapped policy's processors next to config.json, where LeRobot's scripts load them."""
        preprocessor, postprocessor = self.processors
        if preprocessor is not None:
            preprocessor.save_pretrained(str(directory))
            postprocessor.save_pretrained(str(directory))
        elif self._source_dir is not None and self._source_dir.resolve() != directory.resolve():
            for path in self._source_dir.glob(PROCESSOR_GLOB):
                shutil.copy2(path, directory / path.name)
        if self.tokenizer is not None:
            self.tokenizer.save_pretrained(str(directory / TOKENIZER_DIR))
        elif self._source_dir is not None and (self._source_dir / TOKENIZER_DIR).is_dir():
            shutil.copytree(self._source_dir / TOKENIZER_DIR, directory / TOKENIZER_DIR, dirs_exist_ok=True)
        if (directory / TOKENIZER_DIR).is_dir():
            _point_tokenizer_step_at(directory / "policy_preprocessor.json", directory / TOKENIZER_DIR)

    @classmethod
    def from_pretrained(
        cls, pretrained_name_or_path: str | Path, *, config: PreTrainedConfig | None = None, **kwargs: Any
    ) -> BarrierflowSafePolicy:
        """Load a saved safe policy (a local directory or a hub id); every tensor is checked."""
        directory = resolve_pretrained(pretrained_name_or_path, kwargs.get("revision"))
        if config is None:
            config = read_pretrained_config(directory)
        if not isinstance(config, BarrierflowSafeConfig):
            raise ValueError(f"{directory}: config.json has type={config.type!r}, expected {POLICY_TYPE!r}")
        config.pretrained_path = directory
        weights = directory / WEIGHTS_FILE
        if not weights.is_file():
            raise FileNotFoundError(f"{directory}: no {WEIGHTS_FILE} (the action/state maps of {POLICY_TYPE})")
        policy = cls(config, spaces=load_file(str(weights)))
        policy._source_dir = directory
        return policy.to(config.device or "cpu").eval()


def _point_tokenizer_step_at(config_file: Path, tokenizer_dir: Path) -> None:
    """Name the tokenizer saved with the checkpoint in LeRobot's tokenizer step, so it loads offline.

    LeRobot's processor JSON knows no path relative to the checkpoint, so the name is absolute:
    re-save the policy after moving its directory.
    """
    if not config_file.is_file():
        return
    payload = json.loads(config_file.read_text())
    name = str(tokenizer_dir.resolve())
    steps = [s for s in payload.get("steps", []) if s.get("registry_name") == "tokenizer_processor"]
    if not steps or all(s.get("config", {}).get("tokenizer_name") == name for s in steps):
        return
    for step in steps:
        step.setdefault("config", {})["tokenizer_name"] = name
    with tempfile.NamedTemporaryFile("w", dir=config_file.parent, delete=False, suffix=".tmp") as f:
        json.dump(payload, f, indent=2)
    os.replace(f.name, config_file)
