"""The float64 reference controller: the same law as the ECU, with no quantisation.

Per sample period (the order of the fixed-point step, :mod:`firmware_model.replica`)::

    u[k]     = sat(K [x[k]; eta[k]])          sat clamps each force to [-umax, +umax] (N)
    eta[k+1] = Ad eta[k] + Bd dzrf[k]         exact ZOH preview filter (Controllers I and III), eta[0] = 0

``K`` is the SI gain of the design, ``Ad, Bd`` the exact ZOH filter
(:func:`synthesis.discretize.preview_filter_zoh`, held by the
:class:`~codegen.fixedpoint.FixedPointDesign`).  This is the ``u_float`` of
:func:`codegen.fixedpoint.output_error_bound`: fed with the physical values of the *same* raw sensor
integers as the fixed-point step (:meth:`FloatController.step_raw`), ``|u_fixed - u_float|`` stays
within that bound at every step.  Fail-safe logic is not modelled: this is the control law only.

Examples
--------
>>> import numpy as np
>>> from codegen.fixedpoint import design_fixed_point
>>> d = design_fixed_point(np.full((2, 8), 1000.0), ["x"] * 8, Ts=1e-3, preview_delay=0.224,
...                        umax=1500.0, preview=False)
>>> c = FloatController.from_design(d)
>>> c.step([1e-3, 0, 0, 0, 0, 0, 0, 0], 0.0).tolist()
[1.0, 1.0]
>>> c.step([10.0, 0, 0, 0, 0, 0, 0, 0], 0.0).tolist()      # saturated
[1500.0, 1500.0]
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from codegen.fixedpoint import FixedPointDesign

__all__ = ["FloatLaw", "FloatController"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class FloatLaw:
    """The control law's data in SI units.

    Attributes
    ----------
    K : ndarray (2, 8 + n_eta)
        gain, N per SI unit of each state (the 8 plant states, then eta1, eta2).
    Ad, Bd : ndarray (n_eta, n_eta), (n_eta, 1)
        ZOH preview filter (empty without preview).
    umax : float
        force limit, N.
    input_lsb : tuple of float
        SI value of one LSB of each of the nine raw inputs (for :meth:`FloatController.step_raw`).
    """

    K: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    umax: float
    input_lsb: tuple[float, ...]

    @property
    def n_eta(self) -> int:
        return int(self.Ad.shape[0])


class FloatController:
    """``u = sat(K [x; eta])``, ``eta' = Ad eta + Bd dzrf`` in float64.

    Parameters
    ----------
    law : FloatLaw
    """

    def __init__(self, law: FloatLaw) -> None:
        self.law = law
        self._K = np.asarray(law.K, dtype=float)
        self._Kx = self._K[:, :8].copy()
        self._Ke = self._K[:, 8:].copy()
        self._Ad = np.asarray(law.Ad, dtype=float)
        self._Bd = np.asarray(law.Bd, dtype=float).reshape(-1)
        self._lsb = np.asarray(law.input_lsb, dtype=float)
        if self._K.shape != (2, 8 + law.n_eta):
            raise ValueError(f"K of shape {self._K.shape}: expected (2, {8 + law.n_eta})")
        self.reset()

    @classmethod
    def from_design(cls, design: FixedPointDesign) -> FloatController:
        """The float law of a fixed-point design (its SI gain and exact filter)."""
        return cls(FloatLaw(np.asarray(design.K, float), np.asarray(design.Ad, float),
                            np.asarray(design.Bd, float).reshape(design.n_eta, 1), float(design.umax),
                            tuple(design.input_lsb)))

    def reset(self) -> None:
        """eta = 0."""
        self.eta = np.zeros(self.law.n_eta)

    def output(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """``sat(K [x; eta])`` for the current eta, without advancing the filter (N)."""
        u = self._Kx @ np.asarray(x, dtype=float)
        if self.law.n_eta:
            u = u + self._Ke @ self.eta
        return np.clip(u, -self.law.umax, self.law.umax)

    def step(self, x: Sequence[float] | np.ndarray, road_vel: float) -> np.ndarray:
        """One period: the forces from ``x`` (8 states, SI) and eta, then eta advances with ``road_vel``.

        Returns
        -------
        ndarray (2,)
            ``[uf, ur]`` in N, saturated.
        """
        u = self.output(x)
        if self.law.n_eta:
            self.eta = self._Ad @ self.eta + self._Bd * float(road_vel)
        return u

    def step_raw(self, inputs: Sequence[int]) -> np.ndarray:
        """:meth:`step` on the physical values of the nine raw sensor integers (``raw * lsb``)."""
        v = np.asarray(inputs, dtype=float) * self._lsb
        return self.step(v[:8], float(v[8]))
