"""Reference implementation of the filter recursion in plain NumPy matrix form (slow).

An independent formulation of the equations in ``core._kernels`` (dense F, Q and H, scipy
rotations), used by the tests to check the compiled loops on short recordings. Not for use on
long data: it runs at a few thousand samples per second.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from core import _kernels as kern


def _skew_free_tilt(g: float) -> np.ndarray:
    """d(horizontal specific force)/dθ with the heading column zeroed: rows x, y."""
    return np.array([[0.0, -g, 0.0], [g, 0.0, 0.0]])


def reference_run(acc, gyr, dt, prm, method, q0, P0, nc=0, carry0=None):
    """Filter (nseg, N, 3) segment signals from initial quaternions q0 (nseg, 4), P0 and the
    carrying-angle states carry0 (nc,; default zeros).

    Returns quaternions (nseg, N, 4), offsets (nseg, N, 3) and the adduction x_U·y_F (N,).
    """
    nseg, nsamp, _ = acc.shape
    n = 8 * nseg + nc
    velocity = prm[kern.P_MODEL] == 1.0
    g = prm[kern.P_GRAVITY]
    if velocity:
        ca, kc, qa = 1.0, dt * g, (prm[kern.P_ACC_NOISE] * dt) ** 2
    else:
        tau = prm[kern.P_MOVE_TAU]
        ca = math.exp(-dt / tau) if tau > 0 else 0.0
        kc, qa = 0.0, prm[kern.P_MOVE_STD] ** 2 * (1 - ca * ca)
    vel_every = max(1, round(kern.VEL_EVERY_S / dt))
    r_vel = prm[kern.P_MOVE_STD] ** 2 * max(prm[kern.P_MOVE_TAU], dt) / (dt * vel_every)
    since = np.zeros(nseg)
    rots = [Rotation.from_quat(q0[s], scalar_first=True) for s in range(nseg)]
    bias = np.zeros((nseg, 3))
    move = np.zeros((nseg, 2))
    lp = acc[:, 0].copy()
    rest = np.zeros(nseg)
    alpha = 1.0 - math.exp(-dt / kern.REST_LP_TAU)
    carry = np.zeros(nc) if carry0 is None else np.array(carry0, dtype=np.float64)
    P = P0.copy()
    out_q = np.zeros((nseg, nsamp, 4))
    out_b = np.zeros((nseg, nsamp, 3))
    out_add = np.full(nsamp, np.nan)
    Q = np.zeros((n, n))
    for s in range(nseg):
        o = 8 * s
        Q[o, o] = Q[o + 1, o + 1] = prm[kern.P_GYR_NOISE] ** 2 * dt
        Q[o + 2, o + 2] = prm[kern.P_HEAD_NOISE] ** 2 * dt
        Q[o + 3 : o + 6, o + 3 : o + 6] = np.eye(3) * prm[kern.P_BIAS_RW] ** 2 * dt
        Q[o + 6 : o + 8, o + 6 : o + 8] = np.eye(2) * qa
    for i in range(min(nc, 3)):
        Q[8 * nseg + i, 8 * nseg + i] = prm[kern.P_CARRY_RW] ** 2 * dt
    ou_var = prm[kern.P_CARRY_OU_STD] ** 2

    def update(dx, P, h, y, r, active=None):
        s_ = h @ P @ h + r
        k = P @ h / s_
        innov = y - h @ dx
        return dx + k * innov, P - np.outer(k, h @ P)

    for k in range(nsamp):
        if k > 0:
            F = np.eye(n)
            for s in range(nseg):
                o = 8 * s
                F[o : o + 3, o + 3 : o + 6] = -dt * rots[s].as_matrix()
                F[o + 6 : o + 8, o + 6 : o + 8] *= ca
                F[o + 6, o + 1] = kc
                F[o + 7, o + 0] = -kc
            qk = Q.copy()
            if nc >= 4:
                # motion-driven carrying part: decay over the relative rotation of this step
                w_rel = rots[1].apply(gyr[1, k] - bias[1]) - rots[0].apply(gyr[0, k] - bias[0])
                a = math.exp(-np.linalg.norm(w_rel) * dt / prm[kern.P_CARRY_OU_RAD])
                F[8 * nseg + 3, 8 * nseg + 3] = a
                qk[8 * nseg + 3, 8 * nseg + 3] = ou_var * (1.0 - a * a)
                carry[3] *= a
            for s in range(nseg):
                rots[s] = rots[s] * Rotation.from_rotvec((gyr[s, k] - bias[s]) * dt)
                move[s] *= ca
            P = F @ P @ F.T + qk
        dx = np.zeros(n)
        for s in range(nseg):
            o = 8 * s
            fg = rots[s].apply(acc[s, k])
            if velocity:
                lp[s] += alpha * (acc[s, k] - lp[s])
                still = (np.linalg.norm(gyr[s, k] - bias[s]) < prm[kern.P_REST_GYR]) and (
                    np.linalg.norm(acc[s, k] - lp[s]) < prm[kern.P_REST_ACC]
                )
                rest[s] = rest[s] + 1 if still else 1.0
                move[s] += dt * fg[:2]
                since[s] += 1
                if since[s] >= vel_every:
                    since[s] = 0
                    if rest[s] > prm[kern.P_REST_TIME] / dt:
                        tilt = _skew_free_tilt(fg[2])
                        for i in range(2):
                            h = np.zeros(n)
                            h[o : o + 3] = tilt[i]
                            r_rest = prm[kern.P_REST_STD] ** 2 / vel_every
                            dx, P = update(dx, P, h, fg[i], r_rest)
                    for i in range(2):
                        h = np.zeros(n)
                        h[o + 6 + i] = 1.0
                        dx, P = update(dx, P, h, -move[s, i], r_vel)
                continue
            dyn = np.linalg.norm(fg) - g
            r = prm[kern.P_ACC_NOISE] ** 2 + prm[kern.P_DYN_GAIN] * dyn * dyn
            tilt = _skew_free_tilt(fg[2])
            for i in range(2):
                h = np.zeros(n)
                h[o : o + 3] = tilt[i]
                h[o + 6 + i] = 1.0
                dx, P = update(dx, P, h, fg[i] - move[s, i], r)
        if nseg == 2 and method != kern.METHOD_NONE:
            xu = rots[0].as_matrix()[:, 0]
            yf = rots[1].as_matrix()[:, 1]
            hu = np.cross(xu, yf)
            if np.linalg.norm(hu) > prm[kern.P_GATE]:
                h = np.zeros(n)
                h[0:3] = hu
                h[8:11] = -hu
                target = 0.0
                if method == kern.METHOD_JOINT and nc > 0:
                    rel = rots[0].as_matrix().T @ rots[1].as_matrix()  # forearm in upper arm
                    phi = math.atan2(rel[2, 1], rel[1, 1])
                    rho = (math.atan2(rel[0, 2], rel[0, 0]) - 0.5 * math.pi + math.pi) % (
                        2 * math.pi
                    ) - math.pi
                    regress = [1.0, phi, rho, 1.0]
                    target = 0.0
                    for i in range(nc):
                        h[16 + i] = -regress[i]
                        target += carry[i] * regress[i]
                dx, P = update(dx, P, h, target - float(xu @ yf), prm[kern.P_ADD_VAR])
                if method == kern.METHOD_PAPER:
                    P[:8, 8:16] = 0.0
                    P[8:16, :8] = 0.0
        cap2 = prm[kern.P_COMMON_HEAD_CAP] ** 2
        if nseg == 2 and method == kern.METHOD_JOINT and cap2 > 0:
            # gauge of the common heading: shrink its variance back to the cap, moving nothing
            h = np.zeros(n)
            h[2] = h[10] = 0.5
            vc = h @ P @ h
            if vc > cap2:
                dx, P = update(dx, P, h, float(h @ dx), cap2 * vc / (vc - cap2))
        for s in range(nseg):
            o = 8 * s
            rots[s] = Rotation.from_rotvec(dx[o : o + 3]) * rots[s]
            bias[s] += dx[o + 3 : o + 6]
            move[s] += dx[o + 6 : o + 8]
            out_q[s, k] = rots[s].as_quat(canonical=False, scalar_first=True)
            out_b[s, k] = bias[s]
        carry += dx[8 * nseg :]
        if nseg == 2:
            out_add[k] = rots[0].as_matrix()[:, 0] @ rots[1].as_matrix()[:, 1]
    return out_q, out_b, out_add
