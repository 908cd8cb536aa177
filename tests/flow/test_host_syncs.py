"""GPU readiness of the closed-form condition: no host synchronisation per denoising step.

On a GPU every ``.item()``, ``bool(tensor)``, ``.cpu()``/``.tolist()``/``.numpy()`` or ``float(tensor)``
stalls the CPU until the device catches up. CPU tensors never sync, so the test counts those calls at the
Python level instead: the count of a 10-step and a 30-step sample must be equal. The sampler's finiteness
check is exempt (it is a ``torch._assert_async`` device assertion off the CPU).
"""

import sys

import pytest
import torch

from barrierflow.flow import Sampler
from barrierflow.kinematics import PointKinematics
from barrierflow.plugins import CBFFM, SphereBarrier, WallBarrier

SYNCING = ("item", "tolist", "numpy", "cpu", "__bool__", "__float__", "__int__", "__index__")


@pytest.fixture()
def sync_counter(monkeypatch):
    calls: list[str] = []
    for name in SYNCING:
        original = getattr(torch.Tensor, name)

        def counted(self, *args, _original=original, _name=name, **kwargs):
            if sys._getframe(1).f_code.co_name != "check_finite":
                calls.append(_name)
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(torch.Tensor, name, counted)
    return calls


def test_closed_form_condition_makes_no_host_sync_per_step(sync_counter):
    """Fails if anyone adds an ``.item()`` / ``bool()`` / ``.cpu()`` to the sampler loop or the closed-form filter."""
    kin = PointKinematics(2)
    cb = CBFFM([SphereBarrier([1.5, 0.0], 0.5), WallBarrier([0.0, -1.0], -1.0)], kin, alpha=1.0, kappa=50.0,
               tau_s=0.0, condition="continuous")
    drift = torch.tensor([3.0, 0.2])
    z0 = torch.randn(4, 8, 2, generator=torch.Generator().manual_seed(0))
    counts = []
    for steps in (10, 30):
        sync_counter.clear()
        _z, trace = Sampler(lambda z, tau, c: drift.expand_as(z), steps, callbacks=[cb]).sample(z0=z0.clone())
        counts.append(len(sync_counter))
    assert trace.stack("active").any()  # the filter acted on these steps
    assert counts[0] == counts[1], (counts, sync_counter)
