"""Closed-loop evaluation in MuJoCo with and without a safety filter: episodes (``rollout``),
worlds (``worlds``), parallel runs (``runner``), statistics (``stats``), result files
(``results``), plots and videos (``media``) and the pre-flight checks (``checks``)."""

from barrierflow.evaluation.rollout import EpisodeResult, Safety, SafetyMode, run_episode, run_episodes
from barrierflow.evaluation.runner import EvalSpec, evaluate
from barrierflow.evaluation.stats import summarize, wilson_interval

__all__ = [
    "EpisodeResult",
    "EvalSpec",
    "Safety",
    "SafetyMode",
    "evaluate",
    "run_episode",
    "run_episodes",
    "summarize",
    "wilson_interval",
]
