"""MuJoCo plant base, in the dm_control manner.

State <-> (qpos, qvel), a checked number of physics steps per control step, divergence checks, and
rigid-body quantities computed by MuJoCo itself (no Pinocchio).

MUJOCO_GL must be set before mujoco is imported for offscreen rendering; this module sets it to
``egl`` when the caller has not chosen.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlkit.core import Signal, SignalSpec
from controlkit.core.contracts import PlantSimulator
from controlkit.core.errors import (
    ConfigError,
    DivergenceError,
    ShapeError,
    as_array,
    as_vector,
    check_int,
    unknown_name,
)
from controlkit.core.plant import PlantSignals

__all__ = ["MujocoPlant", "MujocoSimulator"]


class MujocoPlant(PlantSignals):
    """A plant simulated by MuJoCo.

    State x = [qpos, qvel] (hinge and slide joints only, so nq = nv); input u = ``data.ctrl``
    (actuator controls, clamped by MuJoCo to ``ctrlrange`` where ``ctrllimited``).

    Args:
        xml: MJCF model text.
        n_substeps: Physics steps per control step (the control period is n_substeps·timestep).
        state_names: Names of [q..., q̇...]; default from the joint names.
        angle_joints: Joints whose coordinates are angles (default: every hinge).
    """

    name = "mujoco_plant"
    input_kind = "actuators"
    default_camera: str | int = -1
    variants: dict[str, Any] = {}

    @classmethod
    def from_variant(cls, variant: str | None = None, **changes: Any) -> MujocoPlant:
        """The plant (MuJoCo plants have no parameter variants; ``n_substeps`` may be changed)."""
        if variant is not None:
            raise unknown_name(f"{cls.__name__} variant", variant, ["(none)"])
        return cls(**changes)

    def __init__(self, xml: str, n_substeps: int, *, state_names: tuple[str, ...] | None = None) -> None:
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.xml = xml
        m = self.model
        if m.nq != m.nv:
            raise ConfigError("MujocoPlant supports hinge and slide joints only (nq == nv)")
        self.n_substeps = check_int("n_substeps", n_substeps, low=1)
        self.nq = m.nq
        nx = 2 * m.nq
        joints = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
        hinge = [m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE for j in range(m.njnt)]
        names = state_names or tuple(joints) + tuple(f"{j}_dot" for j in joints)
        if len(names) != nx:
            raise ShapeError(f"{len(names)} state names for {nx} states")
        sig = []
        for j in range(m.njnt):
            lo, hi = (m.jnt_range[j] if m.jnt_limited[j] else (-np.inf, np.inf))
            sig.append(Signal(name=names[j], unit="rad" if hinge[j] else "m", low=float(lo), high=float(hi),
                              is_angle=bool(hinge[j])))
        for j in range(m.njnt):
            sig.append(Signal(name=names[m.njnt + j], unit="rad/s" if hinge[j] else "m/s", derivative_of=names[j]))
        self.states = SignalSpec(sig)
        acts = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in range(m.nu)]
        self.inputs = SignalSpec([
            Signal(name=acts[a], unit="-",
                   low=float(m.actuator_ctrlrange[a, 0]) if m.actuator_ctrllimited[a] else -np.inf,
                   high=float(m.actuator_ctrlrange[a, 1]) if m.actuator_ctrllimited[a] else np.inf,
                   description=f"actuator control, gear {m.actuator_gear[a, 0]:g}")
            for a in range(m.nu)])
        self._renderer: Any = None

    # ------------------------------------------------------------------ basics
    @property
    def timestep(self) -> float:
        """Physics step [s]."""
        return float(self.model.opt.timestep)

    @property
    def dt(self) -> float:
        """Control period [s] = n_substeps · timestep."""
        return self.n_substeps * self.timestep

    def set_state(self, x: ArrayLike, data: mujoco.MjData | None = None) -> mujoco.MjData:
        """qpos, qvel from x, then ``mj_forward``."""
        d = self.data if data is None else data
        x = self.check_state(x)
        d.qpos[:] = x[: self.nq]
        d.qvel[:] = x[self.nq :]
        mujoco.mj_forward(self.model, d)
        return d

    def get_state(self, data: mujoco.MjData | None = None) -> NDArray[np.float64]:
        """[qpos, qvel] of ``data``."""
        d = self.data if data is None else data
        return np.concatenate([d.qpos, d.qvel]).astype(np.float64)

    def step(self, x: ArrayLike, u: ArrayLike, n_substeps: int | None = None) -> NDArray[np.float64]:
        """One control step: set the state, hold ``ctrl = u`` over ``n_substeps`` physics steps.

        Raises:
            DivergenceError: the state became non-finite or MuJoCo reported instability.
        """
        u = self.check_input(u)
        d = self.set_state(x)
        d.ctrl[:] = u
        n = self.n_substeps if n_substeps is None else n_substeps
        warn0 = int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)
        for _ in range(n):
            mujoco.mj_step(self.model, d)
        xn = self.get_state(d)
        if not np.all(np.isfinite(xn)) or int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number) > warn0:
            raise DivergenceError(f"{type(self).__name__} diverged from x={np.asarray(x).tolist()} with "
                                  f"u={u.tolist()}: MuJoCo reported bad accelerations or a non-finite state")
        return xn

    def make_simulator(self, *, dt: float | None = None, measurement: Any = None) -> MujocoSimulator:
        """A `MujocoSimulator` at control period ``dt`` (a whole number of physics steps; default ``self.dt``)."""
        n = self.n_substeps
        if dt is not None:
            if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
                raise ConfigError(f"dt must be a finite number > 0, got {dt!r}")
            n = round(dt / self.timestep)
            if n < 1 or abs(n * self.timestep - dt) > 1e-9 * dt:
                raise ConfigError(f"dt {dt} s is not a whole number of {type(self).__name__} physics steps "
                                  f"({self.timestep} s)")
        return MujocoSimulator(self, measurement, n_substeps=n)

    def simulate(self, x0: ArrayLike, U: ArrayLike, n_substeps: int | None = None) -> NDArray[np.float64]:
        """States (T+1, nx) under controls U (T, nu), each held for ``n_substeps`` physics steps."""
        U = as_array("U", U, (None, self.nu), what=f"(T, nu) with actuators {self.input_names}")
        X = np.empty((U.shape[0] + 1, self.nx))
        X[0] = self.check_state(x0, "x0")
        for k in range(U.shape[0]):
            X[k + 1] = self.step(X[k], U[k], n_substeps)
        return X

    # ------------------------------------------------------------------ dynamics from MuJoCo
    def mass_matrix(self, q: ArrayLike) -> NDArray[np.float64]:
        """Joint-space inertia M(q) (nv, nv), armature included (``mj_fullM``)."""
        d = self.set_state(np.concatenate([as_vector("q", q, self.nq), np.zeros(self.nq)]))
        M = np.zeros((self.nq, self.nq))
        mujoco.mj_fullM(self.model, d, M)
        return M

    @property
    def implicit_damping(self) -> bool:
        """True when MuJoCo's Euler integrator treats joint damping implicitly (``eulerdamp`` on)."""
        m = self.model
        return (m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
                and not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP) and bool(np.any(m.dof_damping)))

    def step_mass_matrix(self, q: ArrayLike) -> NDArray[np.float64]:
        """The inertia one physics step actually inverts: M(q) + h·D with implicit Euler damping, else M(q).

        MuJoCo's Euler integrator solves (M + h D) q̈ = τ + passive - c, so an inverse-dynamics
        controller that wants q̈ must use this matrix, not M alone (on the UR5 wrists h·D = 0.045-0.065
        exceeds the link inertia).
        """
        M = self.mass_matrix(q)
        if self.implicit_damping:
            M = M + self.timestep * np.diag(self.model.dof_damping)
        return M

    def bias(self, q: ArrayLike, qd: ArrayLike) -> NDArray[np.float64]:
        """Coriolis, centrifugal and gravity forces c(q, q̇) (nv,) (``qfrc_bias``)."""
        d = self.set_state(np.concatenate([as_vector("q", q, self.nq), as_vector("qd", qd, self.nq)]))
        return d.qfrc_bias.copy()

    def passive(self, q: ArrayLike, qd: ArrayLike) -> NDArray[np.float64]:
        """Passive forces (joint damping, springs) (nv,) (``qfrc_passive``)."""
        d = self.set_state(np.concatenate([as_vector("q", q, self.nq), as_vector("qd", qd, self.nq)]))
        return d.qfrc_passive.copy()

    def inverse_dynamics(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike) -> NDArray[np.float64]:
        """Generalised force τ (nv,) with M q̈ + c - passive = τ (``mj_inverse``)."""
        d = self.data
        d.qpos[:] = as_vector("q", q, self.nq)
        d.qvel[:] = as_vector("qd", qd, self.nq)
        d.qacc[:] = as_vector("qdd", qdd, self.nq)
        mujoco.mj_inverse(self.model, d)
        return d.qfrc_inverse.copy()

    def actuator_moment(self) -> NDArray[np.float64]:
        """Generalised force per unit control (nv, nu) for these joint-space motors (gear)."""
        B = np.zeros((self.nq, self.nu))
        for a in range(self.nu):
            j = self.model.actuator_trnid[a, 0]
            B[self.model.jnt_dofadr[j], a] = self.model.actuator_gear[a, 0]
        return B

    def site_pose(self, q: ArrayLike, site: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World position (3,) and rotation matrix (3, 3) of a site."""
        sid = self._site(site)
        d = self.set_state(np.concatenate([as_vector("q", q, self.nq), np.zeros(self.nq)]))
        return d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy()

    def site_jacobian(self, q: ArrayLike, site: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Translational and rotational Jacobians (3, nv) of a site (``mj_jacSite``)."""
        sid = self._site(site)
        d = self.set_state(np.concatenate([as_vector("q", q, self.nq), np.zeros(self.nq)]))
        jp, jr = np.zeros((3, self.nq)), np.zeros((3, self.nq))
        mujoco.mj_jacSite(self.model, d, jp, jr, sid)
        return jp, jr

    def energy(self, x: ArrayLike) -> float:
        """Kinetic + potential energy [J] (MuJoCo's energy computation)."""
        d = self.set_state(x)
        mujoco.mj_energyPos(self.model, d)
        mujoco.mj_energyVel(self.model, d)
        return float(d.energy[0] + d.energy[1])

    def linearize_discrete(self, x: ArrayLike, u: ArrayLike, *, eps: float = 1e-6,
                           method: str = "auto") -> tuple[NDArray, NDArray]:
        """Ad (nx, nx), Bd (nx, nu) of the control-period map.

        ``method="auto"``: ``"mujoco"`` unless the model integrates with RK4, which
        ``mjd_transitionFD`` does not support; then ``"fd"``.
        ``method="mujoco"``: MuJoCo's ``mjd_transitionFD`` (centred) on each physics step along the
        nominal sub-step trajectory, chained: A = A_n ⋯ A_1, B = Σ_i A_n ⋯ A_{i+1} B_i.
        ``method="fd"``: central finite differences of the whole control step.
        """
        x, u = self.check_state(x), self.check_input(u)
        if method == "auto":
            method = "fd" if self.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 else "mujoco"
        if method == "mujoco":
            m, d = self.model, self.set_state(x)
            d.ctrl[:] = u
            A_tot, B_tot = np.eye(self.nx), np.zeros((self.nx, self.nu))
            Ai, Bi = np.zeros((self.nx, self.nx)), np.zeros((self.nx, self.nu))
            for _ in range(self.n_substeps):
                mujoco.mjd_transitionFD(m, d, eps, True, Ai, Bi, None, None)
                A_tot, B_tot = Ai @ A_tot, Ai @ B_tot + Bi
                mujoco.mj_step(m, d)
            return A_tot, B_tot
        if method != "fd":
            raise unknown_name("linearisation method", method, ["mujoco", "fd"])
        Ad = np.column_stack([(self.step(x + eps * e, u) - self.step(x - eps * e, u)) / (2 * eps)
                              for e in np.eye(self.nx)])
        Bd = np.column_stack([(self.step(x, u + eps * e) - self.step(x, u - eps * e)) / (2 * eps)
                              for e in np.eye(self.nu)])
        return Ad, Bd

    def _site(self, site: str) -> int:
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, site)
        if sid < 0:
            names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_SITE, i) for i in range(self.model.nsite)]
            raise unknown_name("site", site, names)
        return sid

    # ------------------------------------------------------------------ rendering
    def render(self, x: ArrayLike, *, width: int = 480, height: int = 360,
               camera: str | int | None = None) -> NDArray[np.uint8]:
        """An RGB frame (height, width, 3) of state x (offscreen, MUJOCO_GL=egl)."""
        if self._renderer is None or (self._renderer.width, self._renderer.height) != (width, height):
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = mujoco.Renderer(self.model, height=height, width=width)
        self.set_state(x)
        self._renderer.update_scene(self.data, camera=self.default_camera if camera is None else camera)
        return self._renderer.render().copy()

    def save_video(self, X: ArrayLike, path: Any, **kwargs: Any) -> Any:
        """Write the rollout X (T+1, nx) as ``.mp4`` or ``.gif`` (see `plants.render.save_video`)."""
        from .render import save_video

        return save_video(self, np.asarray(X, dtype=np.float64), path, **kwargs)

    def frame_strip(self, X: ArrayLike, path: Any, **kwargs: Any) -> Any:
        """Write a PNG strip of frames of X (see `plants.render.frame_strip`)."""
        from .render import frame_strip

        return frame_strip(self, np.asarray(X, dtype=np.float64), path, **kwargs)

    def describe(self) -> dict[str, Any]:
        """JSON-ready description."""
        m = self.model
        bodies = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b): {"mass": float(m.body_mass[b])}
                  for b in range(1, m.nbody)}
        return {"plant": self.name, "class": type(self).__name__,
                "states": [s.to_dict() for s in self.states],
                "inputs": [s.to_dict(with_angle=False) for s in self.inputs],
                "params": {"timestep": self.timestep, "n_substeps": self.n_substeps, "dt": self.dt,
                           "integrator": int(m.opt.integrator), "bodies": bodies},
                "variants": [], "equilibria": {},
                "reference": {"dt": self.dt, "scheme": "mujoco", "substeps": self.n_substeps, "input_map": None}}


class MujocoSimulator(PlantSimulator):
    """The `Simulator` interface (``step``, ``measure``, ``dt``, ``plant``) over a `MujocoPlant`, for ``rollout``.

    Args:
        plant: The MuJoCo plant.
        measurement: Measurement model (default: every state, noise-free).
        n_substeps: Physics steps per control step (default: the plant's).
    """

    def __init__(self, plant: MujocoPlant, measurement: Any = None, *, n_substeps: int | None = None) -> None:
        from controlkit.core import MeasurementModel

        self.plant = plant
        self.measurement = measurement or MeasurementModel(plant.states)
        self.n_substeps = plant.n_substeps if n_substeps is None else check_int("n_substeps", n_substeps, low=1)

    @property
    def dt(self) -> float:
        """Control period [s] = n_substeps · timestep."""
        return self.n_substeps * self.plant.timestep

    def step(self, x: ArrayLike, u: ArrayLike, rng: np.random.Generator | None = None) -> NDArray[np.float64]:
        """One control step."""
        return self.plant.step(x, u, self.n_substeps)

    def measure(self, x: ArrayLike, rng: np.random.Generator | None = None) -> NDArray[np.float64]:
        """Measurement of x."""
        return self.measurement.measure(x, rng)

    def simulate(self, x0: ArrayLike, U: ArrayLike, rng: np.random.Generator | None = None) -> NDArray[np.float64]:
        """Open loop (T+1, nx)."""
        return self.plant.simulate(x0, U, n_substeps=self.n_substeps)
