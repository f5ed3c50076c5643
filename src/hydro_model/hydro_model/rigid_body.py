"""Rigid-body dynamics ``M(y) y_ddot + C(y, y_dot) y_dot + G(y) = tau`` (eq. 1) from a URDF.

Everything is computed by pinocchio from the URDF shipped in ``hydro_model/urdf``, the one source
of kinematics and inertia. A payload (a point mass at a named frame) can be added on top, so the
plant's true load and the controller's nominal one come from the same file.

pinocchio is imported, and its model built, when a method first needs it: a serial revolute chain
is read by :mod:`hydro_model.urdf` (checked against pinocchio's model in the tests), which is all
the compiled engine needs, so a compiled ``hydro-sim`` run never loads pinocchio.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

import numpy as np

from hydro_common.errors import ConfigError
from hydro_model.urdf import UnsupportedURDFError, URDFChain, read_chain


class LazyModule:
    """A module imported at its first attribute access; each attribute, once read, is kept here.

    Not a ``LazyLoader`` module in ``sys.modules``: ``inspect.getmodule``, which rclpy's logger calls
    on a process's first warning, touches every module there, and would import it then (pinocchio:
    0.2 s of CPU and 50 MB, inside a node's loop).
    """

    def __init__(self, name: str) -> None:
        self.__dict__["_name"] = name

    def __getattr__(self, attr: str) -> Any:
        value = getattr(importlib.import_module(self.__dict__["_name"]), attr)
        self.__dict__[attr] = value
        return value


def lazy_pinocchio() -> Any:
    """The ``pinocchio`` module, imported at its first use (importing it costs 0.1 s)."""
    if importlib.util.find_spec("pinocchio") is None:
        raise ImportError("pinocchio is not installed")
    return sys.modules.get("pinocchio") or LazyModule("pinocchio")


pin = lazy_pinocchio()

URDF_DIR = Path(__file__).resolve().parent / "urdf"
DEFAULT_URDF = "wrist_3dof.urdf"


def default_urdf_path() -> Path:
    """The URDF of the paper's 3-DOF wrist, installed with the package (package data)."""
    return URDF_DIR / DEFAULT_URDF


def resolve_urdf(path: str) -> Path:
    """A URDF path from a parameter: empty means the shipped wrist, relative names look in urdf/."""
    if not path:
        return default_urdf_path()
    p = Path(path)
    if not p.is_absolute() and not p.exists():
        p = default_urdf_path().parent / path
    if not p.exists():
        raise ConfigError("robot_description_file", f"URDF not found: {path}")
    return p


def check_urdf_joints(urdf_joints: list[str], joint_names: list[str]) -> None:
    """Raise :class:`ConfigError` naming ``joint_names`` unless it lists the URDF's movable joints in order."""
    if list(urdf_joints) != list(joint_names):
        raise ConfigError("joint_names", f"must equal the URDF's movable joints in order, {list(urdf_joints)}; "
                          f"got {list(joint_names)}")


def urdf_joint_names(urdf_path: str | Path) -> list[str]:
    """The movable joints of a URDF, in order (without pinocchio where :mod:`hydro_model.urdf` reads it)."""
    try:
        return list(read_chain(urdf_path).joint_names)
    except Exception:  # not a chain hydro_model.urdf reads: pinocchio's model says
        try:
            model = pin.buildModelFromUrdf(str(urdf_path))
        except (RuntimeError, ValueError) as exc:
            raise ConfigError("robot_description_file", f"cannot load URDF {urdf_path}: {exc}") from exc
        return [str(name) for name in model.names[1:]]


class RigidBodyModel:
    """Joint-space dynamics of a serial arm, with one revolute joint per named joint [rad, N*m]."""

    def __init__(self, urdf_path: str | Path, joint_names: list[str], payload_mass: float = 0.0,
                 payload_frame: str = "tool_flange") -> None:
        self.urdf_path = str(urdf_path)
        self.payload_mass = float(payload_mass)
        self.payload_frame = payload_frame
        self._model: Any = None
        self._below: tuple[np.ndarray, np.ndarray] | None = None  # mass_matrix: the indices under the diagonal
        self._data: Any = None
        #: the chain as :mod:`hydro_model.urdf` reads it, payload included (``None``: not a serial
        #: revolute chain it handles, pinocchio read the file)
        self.chain: URDFChain | None = None
        try:
            chain = read_chain(urdf_path)
        except UnsupportedURDFError:
            chain = None
        except Exception:
            chain = None
        if chain is None:
            model = self.model
            urdf_joints = [str(name) for name in model.names[1:]]
            lower, upper = model.lowerPositionLimit, model.upperPositionLimit
        else:
            urdf_joints, lower, upper = chain.joint_names, chain.lower, chain.upper
        check_urdf_joints(urdf_joints, joint_names)
        if chain is not None and payload_mass > 0.0:
            if payload_frame not in chain.frames:
                raise ConfigError("payload.frame", f"no frame {payload_frame!r} in the URDF")
            chain = chain.with_payload(payload_mass, payload_frame)
        self.chain = chain
        self.n = len(urdf_joints)
        self.joint_names = list(joint_names)
        self.lower_limit = np.array(lower, dtype=float)
        self.upper_limit = np.array(upper, dtype=float)

    def _build(self) -> None:
        """pinocchio's model of the URDF, payload included (the reference of every method)."""
        try:
            model = pin.buildModelFromUrdf(self.urdf_path)
        except (RuntimeError, ValueError) as exc:
            raise ConfigError("robot_description_file", f"cannot load URDF {self.urdf_path}: {exc}") from exc
        if model.nq != model.nv:
            raise ConfigError("robot_description_file", "only serial arms of revolute joints are supported")
        if self.payload_mass > 0.0:
            if not model.existFrame(self.payload_frame):
                raise ConfigError("payload.frame", f"no frame {self.payload_frame!r} in the URDF")
            frame = model.frames[model.getFrameId(self.payload_frame)]
            point = pin.Inertia(self.payload_mass, np.zeros(3), np.zeros((3, 3)))
            model.inertias[frame.parentJoint] += frame.placement.act(point)
        self._model = model
        self._data = model.createData()

    @property
    def model(self) -> Any:
        """pinocchio's ``Model`` (built at the first use)."""
        if self._model is None:
            self._build()
        return self._model

    @property
    def data(self) -> Any:
        """pinocchio's ``Data`` of :attr:`model`."""
        if self._data is None:
            self._build()
        return self._data

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """``M(q)`` [kg*m^2], symmetric (pinocchio fills only the upper triangle)."""
        M: np.ndarray = np.array(pin.crba(self.model, self.data, q))
        below = self._below
        if below is None:
            below = self._below = np.tril_indices(M.shape[0], -1)
        M[below] = M.T[below]  # the same numbers as triu(M) + triu(M, 1).T, without numpy's 10 us per triu
        return M

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``C(q, v)`` [N*m*s/rad], the factorisation with ``M_dot - 2C`` skew-symmetric."""
        C: np.ndarray = pin.computeCoriolisMatrix(self.model, self.data, q, v)
        return C.copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """``G(q)`` [N*m]."""
        G: np.ndarray = pin.computeGeneralizedGravity(self.model, self.data, q)
        return G.copy()

    def nonlinear_effects(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``C(q, v) v + G(q)`` [N*m]."""
        nle: np.ndarray = pin.nonLinearEffects(self.model, self.data, q, v)
        return nle.copy()

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """``M a + C v + G`` [N*m] (RNEA)."""
        tau: np.ndarray = pin.rnea(self.model, self.data, q, v, a)
        return tau.copy()

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """``M^-1 (tau - C v - G)`` [rad/s^2] (ABA)."""
        a: np.ndarray = pin.aba(self.model, self.data, q, v, tau)
        return a.copy()

    def inverse_dynamics_derivatives(self, q: np.ndarray, v: np.ndarray, a: np.ndarray
                                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``tau = M a + C v + G`` and its partial derivatives w.r.t. q and v, and ``M``."""
        dq, dv, M = pin.computeRNEADerivatives(self.model, self.data, q, v, a)
        M = np.triu(M) + np.triu(M, 1).T
        return self.data.tau.copy(), dq.copy(), dv.copy(), M

    def kinetic_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """``0.5 v^T M v`` [J]."""
        return float(pin.computeKineticEnergy(self.model, self.data, q, v))

    def potential_energy(self, q: np.ndarray) -> float:
        """Gravitational potential energy [J] (zero at the base frame's height)."""
        return float(pin.computePotentialEnergy(self.model, self.data, q))
