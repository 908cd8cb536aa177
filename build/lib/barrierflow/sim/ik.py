"""Damped-least-squares inverse kinematics on MuJoCo's own Jacobians (``mj_jacSite``)."""

from __future__ import annotations

import mujoco
import numpy as np


class SiteIK:
    """IK for one site of a model: position plus optional axis alignments.

    Works on a private ``MjData`` so it never disturbs the simulation. ``qpos_ids`` are the
    qpos addresses of the controlled joints (their dof addresses are looked up too).
    """

    def __init__(self, model: mujoco.MjModel, site: str, joints: list[str]) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_id = model.site(site).id
        ids = [model.joint(j).id for j in joints]
        self.qpos_ids = np.array([model.jnt_qposadr[i] for i in ids])
        self.dof_ids = np.array([model.jnt_dofadr[i] for i in ids])
        self.lo = model.jnt_range[ids, 0].copy()
        self.hi = model.jnt_range[ids, 1].copy()
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Site position (3,) and rotation matrix (3, 3) at joint values ``q``."""
        self.data.qpos[self.qpos_ids] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        return self.data.site_xpos[self.site_id].copy(), self.data.site_xmat[self.site_id].reshape(
            3, 3
        )

    def solve(
        self,
        q0: np.ndarray,
        pos: np.ndarray,
        axes: list[tuple[int, np.ndarray, float]] = (),
        iters: int = 30,
        tol: float = 1e-4,
        damping: float = 1e-4,
        max_step: float = 0.2,
    ) -> tuple[np.ndarray, float]:
        """Joint values reaching ``pos`` with site axis ``k`` along world vector ``v`` for each
        ``(k, v, weight)`` in ``axes``; returns (q, position error in metres)."""
        q = np.clip(np.asarray(q0, dtype=np.float64).copy(), self.lo, self.hi)
        err_p = np.inf
        for _ in range(iters):
            p, R = self.forward(q)
            err_p_vec = pos - p
            err_p = float(np.linalg.norm(err_p_vec))
            rows_e = [err_p_vec]
            mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site_id)
            rows_j = [self._jacp[:, self.dof_ids]]
            err_r = 0.0
            for k, v, w in axes:
                a = R[:, k]
                e = np.cross(a, v)
                err_r = max(err_r, float(np.linalg.norm(e)))
                rows_e.append(w * e)
                rows_j.append(w * self._jacr[:, self.dof_ids])
            if err_p < tol and err_r < 1e-3:
                break
            J = np.vstack(rows_j)
            e = np.concatenate(rows_e)
            dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(J.shape[0]), e)
            step = float(np.abs(dq).max())
            if step > max_step:
                dq *= max_step / step
            q = np.clip(q + dq, self.lo, self.hi)
        p, _ = self.forward(q)
        return q, float(np.linalg.norm(pos - p))
