"""Independent float64 re-implementations of the reference simulators, straight from PLANTS.md.

Plain numpy and Python scalars, one step at a time, written without looking at the CasADi models:
these are the "hand-computed steps" the plants' reference mode is checked against.
"""

from __future__ import annotations

import math

import numpy as np

# ----------------------------------------------------------------------------------- Qube
QUBE = dict(g=9.81, Rm=8.4, km=0.042, Mr=0.095, Lr=0.085, Dr=5e-6, Mp=0.024, Lp=0.129, Dp=1e-6)


def qube_limiter(th, thd, a):
    relu = lambda v: max(v, 0.0)
    th_min, th_max = 1.5, 1.75
    k = 5.0 / (th_max - th_min)
    if (th > th_min and thd > 0) or (th < -th_min and thd < 0):
        force = k * (relu(th - th_max) - relu(th - th_min) - relu(-th - th_max) + relu(-th - th_min))
        if force != 0:
            # np.clip(force, float32 low, float32 high) under NumPy 1.x returns a float32
            return float(np.float32(min(max(force, -5.0), 5.0)))
    return min(max(a, -5.0), 5.0)


def qube_acc(x, V, p=QUBE):
    th, al, thd, ald = x
    Jr = p["Mr"] * p["Lr"] ** 2 / 12
    Jp = p["Mp"] * p["Lp"] ** 2 / 12
    c0 = Jr + p["Mp"] * p["Lr"] ** 2
    c1 = p["Mp"] * p["Lp"] ** 2 / 4
    c2 = p["Mp"] * p["Lp"] * p["Lr"] / 2
    c3 = Jp + c1
    c4 = p["Mp"] * p["Lp"] * p["g"] / 2
    tau = p["km"] * (V - p["km"] * thd) / p["Rm"]
    M = np.array([[c0 + c1 * math.sin(al) ** 2, c2 * math.cos(al)], [c2 * math.cos(al), c3]])
    r = np.array([
        tau - p["Dr"] * thd - (c1 * math.sin(2 * al) * thd * ald - c2 * math.sin(al) * ald**2),
        -p["Dp"] * ald - (-0.5 * c1 * math.sin(2 * al) * thd**2 + c4 * math.sin(al)),
    ])
    return np.linalg.solve(M, r)


def qube_ctrl_step(x, a, dt=0.005, n_sub=2):
    th, al, thd, ald = (float(v) for v in x)
    for _ in range(n_sub):
        V = qube_limiter(th, thd, float(a))
        thdd, aldd = qube_acc((th, al, thd, ald), V)
        ald += dt * aldd
        thd += dt * thdd
        al += dt * ald
        th += dt * thd
    return np.array([th, al, thd, ald])


# ---------------------------------------------------------------------------- Ball Balancer
BB = dict(g=9.81, m_ball=0.003, r_ball=0.019625, l_plate=0.275, r_arm=0.0254, K_g=70, eta_g=0.9,
          eta_m=0.69, J_l=5.2822e-5, J_m=4.6063e-7, k_m=0.0077, R_m=2.6, B_eq=0.015, c_frict=0.05,
          V_thold_x_pos=0.365, V_thold_x_neg=-0.145, V_thold_y_pos=0.325, V_thold_y_neg=-0.125)


def bb_effective(a, p=BB):
    v = np.clip(np.asarray(a, float), -5.0, 5.0).copy()
    if p["V_thold_x_neg"] <= v[0] <= p["V_thold_x_pos"]:
        v[0] = 0.0
    if p["V_thold_y_neg"] <= v[1] <= p["V_thold_y_pos"]:
        v[1] = 0.0
    return v


def bb_step(s, plate, a, dt=0.004, simplified=False, p=BB):
    """One reference step. s: 8 states, plate: [a, b]. Returns (s_next, plate_next)."""
    g, m, r = p["g"], p["m_ball"], p["r_ball"]
    J_ball = 2 / 5 * m * r**2
    J_eq = p["eta_g"] * p["K_g"] ** 2 * p["J_m"] + p["J_l"]
    c_kin = 2 * p["r_arm"] / p["l_plate"]
    A_m = p["eta_g"] * p["K_g"] * p["eta_m"] * p["k_m"] / p["R_m"]
    B_eq_v = (p["eta_g"] * p["K_g"] ** 2 * p["eta_m"] * p["k_m"] ** 2 + p["B_eq"] * p["R_m"]) / p["R_m"]
    zeta = m * r**2 + J_ball
    Vx, Vy = bb_effective(a, p)
    thx, thy, x, y, thxd, thyd, xd, yd = (float(v) for v in s)
    A, B = (float(v) for v in plate)
    thxdd = (A_m * Vx - B_eq_v * thxd) / J_eq
    thydd = (A_m * Vy - B_eq_v * thyd) / J_eq
    Ad = c_kin * thxd * math.cos(thx) / math.cos(A)
    Bd = -c_kin * thyd * math.cos(-thy) / math.cos(B)
    if simplified:
        xdd = c_kin * m * g * r**2 * math.sin(thx) / zeta
        ydd = c_kin * m * g * r**2 * math.sin(thy) / zeta
    else:
        Add = (c_kin * (thxdd * math.cos(thx) - thxd**2 * math.sin(thx)) + Ad**2 * math.sin(A)) / math.cos(A)
        Bdd = (c_kin * (-thydd * math.cos(-thy) - thyd**2 * math.sin(-thy)) + Bd**2 * math.sin(B)) / math.cos(B)
        xdd = (-p["c_frict"] * xd * r**2 - J_ball * r * Add + m * x * Ad**2 * r**2
               + c_kin * m * g * r**2 * math.sin(thx)) / zeta
        ydd = (-p["c_frict"] * yd * r**2 - J_ball * r * Bdd + m * y * Bd**2 * r**2
               + c_kin * m * g * r**2 * math.sin(thy)) / zeta
    acc = np.array([thxdd, thydd, xdd, ydd])
    vel = np.array([thxd, thyd, xd, yd]) + dt * acc
    pos = np.array([thx, thy, x, y]) + dt * vel
    plate_next = np.array([A + dt * Ad, B + dt * Bd])
    return np.concatenate([pos, vel]), plate_next


# ------------------------------------------------------------------------ Quanser cart-pole
def qcp_params(long_pole=False):
    p = dict(g=9.81, eta_m=1.0, eta_g=1.0, Kg=3.71, Jm=3.9e-7, r_mp=6.35e-3, Rm=2.6, Kt=0.00767,
             Km=0.00767, mc=0.37, mp=0.127, pl=0.3365 / 2, Beq=5.4, Bp=0.0024)
    if long_pole:
        p.update(mp=0.23, pl=0.641 / 2)
    p["Jp"] = p["pl"] ** 2 * p["mp"] / 3
    p["Jeq"] = p["mc"] + p["eta_g"] * p["Kg"] ** 2 * p["Jm"] / p["r_mp"] ** 2
    return p


def qcp_step(s, V, p, dt=0.002):
    x, th, xd, thd = (float(v) for v in s)
    F = (p["eta_g"] * p["Kg"] * p["eta_m"] * p["Kt"]) / (p["Rm"] * p["r_mp"]) * (
        -p["Kg"] * p["Km"] * xd / p["r_mp"] + p["eta_m"] * V)
    A = np.array([[p["mp"] + p["Jeq"], p["mp"] * p["pl"] * math.cos(th)],
                  [p["mp"] * p["pl"] * math.cos(th), p["Jp"] + p["mp"] * p["pl"] ** 2]])
    b = np.array([F - p["Beq"] * xd - p["mp"] * p["pl"] * math.sin(th) * thd**2,
                  -p["Bp"] * thd - p["mp"] * p["pl"] * p["g"] * math.sin(th)])
    xdd, thdd = np.linalg.solve(A, b)
    xd += dt * xdd
    x += dt * xd
    thd += dt * thdd
    th += dt * thd
    return np.array([x, th, xd, thd])


# ---------------------------------------------------------------------- MC-PILCO cart-pole
def mcpilco_rhs(t, s, u, m1=0.5, m2=0.5, l=0.5, b=0.1, g=9.81):
    p, pd, th, thd = s
    den = 4 * (m1 + m2) - 3 * m2 * math.cos(th) ** 2
    pdd = (2 * m2 * l * thd**2 * math.sin(th) + 3 * m2 * g * math.sin(th) * math.cos(th) + 4 * u - 4 * b * pd) / den
    thdd = (-3 * m2 * l * thd**2 * math.sin(th) * math.cos(th) - 6 * (m1 + m2) * g * math.sin(th)
            - 6 * (u - b * pd) * math.cos(th)) / (l * den)
    return [pd, pdd, thd, thdd]
