"""Closed-loop evaluation in MuJoCo with and without a safety filter."""

from barrierflow.evaluation.rollout import EpisodeResult, Safety, SafetyMode, evaluate, summarize

__all__ = ["EpisodeResult", "Safety", "SafetyMode", "evaluate", "summarize"]
