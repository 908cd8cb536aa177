"""π0.5 as a FlowPolicy: the state is tokenised into the prompt, so only the prefix carries it."""

from __future__ import annotations

from typing import Any

from barrierflow.policies.lerobot.adapter import PrefixCondition
from barrierflow.policies.lerobot.paligemma import PaliGemmaFlowPolicy


class PI05FlowPolicy(PaliGemmaFlowPolicy):
    """π0.5: the state is tokenised into the prompt; ``denoise_step`` takes no state."""

    lerobot_modeling = "lerobot.policies.pi05.modeling_pi05"

    def _prefix(self, batch: dict[str, Any]) -> PrefixCondition:
        pad_masks, cache = self._paligemma_prefix(batch)
        return PrefixCondition(pad_masks, cache, batch=batch)
