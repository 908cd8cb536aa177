"""One safety callback instance shared by interleaved sampling runs (evaluation modes, threads)."""

import threading

import torch

from barrierflow.flow import Sampler
from barrierflow.kinematics import PointKinematics
from barrierflow.plugins import CBFFM, Smoothing, SphereBarrier, VelocityBox

KIN = PointKinematics(2)


def make_cbf(condition):
    return CBFFM(SphereBarrier([1.5, 0.0], 0.5), KIN, alpha=5.0, kappa=100.0, tau_s=0.3, condition=condition,
                 recovery="finite_time",
                 terms=[Smoothing(1.0, 0.1), VelocityBox([-4.0, -3.0], [4.0, 3.0], 0.1, from_state=True)])


def run_case(cb, batch, seed):
    """A concentrated flow into the sphere; the batch size and noise differ between the cases."""
    gen = torch.Generator().manual_seed(seed)
    target = torch.stack([torch.linspace(0.5, 2.5, 8), torch.full((8,), 0.1 * seed)], -1).double()
    z0 = torch.randn(batch, 8, 2, generator=gen, dtype=torch.float64)
    state = torch.tensor([[0.4, 0.1 * seed]], dtype=torch.float64).expand(batch, 2).clone()
    return target, z0, state


def interleave(shared, cases):
    """Run one sampler per case on threads, all with the callback ``shared``, strictly alternating steps."""
    turn, lock = [0], threading.Condition()
    results: list = [None] * len(cases)

    def worker(i, target, z0, state):
        def flow(z, tau, c):  # strict hand-off: the runs alternate step by step
            with lock:
                lock.wait_for(lambda: turn[0] % len(cases) == i, timeout=5)
                turn[0] += 1
                lock.notify_all()
            return (target - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)

        results[i] = Sampler(flow, 10, callbacks=[shared]).sample(z0=z0.clone(), robot_state=state)

    threads = [threading.Thread(target=worker, args=(i, *case)) for i, case in enumerate(cases)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return results, turn[0]


def test_interleaved_samplers_on_one_instance_match_separate_instances():
    """Bug caught: per-sample state on the callback (today a batch-3 run between the steps of a batch-8 run
    raised RuntimeError, size 3 vs 8) and a box written into the shared QP by on_sample_start."""
    for condition in ("discrete", "continuous"):
        cases = [run_case(None, 8, 1), run_case(None, 3, 2)]
        expected = []
        for target, z0, state in cases:
            flow = lambda z, tau, c, t=target: (t - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)  # noqa: E731
            expected.append(Sampler(flow, 10, callbacks=[make_cbf(condition)]).sample(z0=z0.clone(), robot_state=state))

        results, turns = interleave(make_cbf(condition), cases)
        assert turns == 20  # both runs took all their steps, alternately
        for (z_exp, tr_exp), (z, tr) in zip(expected, results, strict=True):
            assert torch.equal(z, z_exp)
            for key in ("h_end", "h_tau_s", "cbf_relaxed_steps", "cbf_braked_steps", "cbf_certified"):
                assert torch.equal(tr.summary[key], tr_exp.summary[key]), key
        assert (expected[0][1].summary["h_tau_s"] < 0).any() or expected[0][1].stack("active").any()  # filter acted
