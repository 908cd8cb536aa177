"""π0 as a FlowPolicy: PaliGemma prefix of images + language, the state in the suffix."""

from __future__ import annotations

from typing import Any

from barrierflow.policies.lerobot.adapter import PrefixCondition
from barrierflow.policies.lerobot.paligemma import PaliGemmaFlowPolicy


class PI0FlowPolicy(PaliGemmaFlowPolicy):
    """π0: images + language in the prefix, state in the suffix (``denoise_step(state, …)``)."""

    lerobot_modeling = "lerobot.policies.pi0.modeling_pi0"

    def _prefix(self, batch: dict[str, Any]) -> PrefixCondition:
        pad_masks, cache = self._paligemma_prefix(batch)
        return PrefixCondition(pad_masks, cache, state=self.policy.prepare_state(batch), batch=batch)
