"""Rail beam elements: Euler-Bernoulli (Hermite cubic) and Timoshenko (interdependent).

Each node carries two DOFs, the vertical displacement w (m, positive downward) and
the section rotation theta (rad); for the Euler-Bernoulli element theta = dw/dx.

The Timoshenko element uses the interdependent interpolation of Friedman and
Kosmatka (Computers & Structures 47 (1993) 473-481): with
Phi = 12 EI / (kappa G A L^2) the shape functions of w and theta solve the
homogeneous Timoshenko equations exactly, so the element is free of shear locking
and exact for nodal loads; Phi = 0 gives back the Hermite cubic of the
Euler-Bernoulli element. Matrices are integrated from the shape functions:

    K = int EI N_theta'^T N_theta' + kappa G A (N_w' - N_theta)^T (N_w' - N_theta) dx
    M = int rho A N_w^T N_w + rho I N_theta^T N_theta dx

(rotary inertia rho I only for the Timoshenko element, i.e. the Rayleigh-Timoshenko
beam of the seed's Table 1). Local DOF order: (w1, theta1, w2, theta2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# 5-point Gauss-Legendre on [0, 1]: exact for the degree-6 integrands of a cubic element.
_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(5)
_GAUSS_XI = 0.5 * (_GAUSS_X + 1.0)
_GAUSS_WXI = 0.5 * _GAUSS_W


@dataclass(frozen=True)
class Shape:
    """Shape functions of elements at local coordinates, each array shaped (k, 4).

    ``w``: displacement; ``theta``: rotation; ``dtheta``: d theta/dx (1/m per DOF
    unit, the bending curvature); ``d2theta``: d^2 theta/dx^2 (gives the shear force
    V = -EI d2theta); ``dw``: dw/dx.
    """

    w: np.ndarray
    dw: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    d2theta: np.ndarray


def shape(xi: np.ndarray, length_m: float, phi: np.ndarray) -> Shape:
    """Shape functions at local coordinates ``xi`` in [0, 1].

    Parameters
    ----------
    xi : (k,) local coordinate x / L of each point in its element.
    length_m : element length L (m).
    phi : (k,) shear parameter 12 EI / (kappa G A L^2) of each point's element
        (0 for Euler-Bernoulli).
    """
    xi = np.asarray(xi, dtype=float)
    phi = np.asarray(phi, dtype=float)
    L = length_m
    mu = 1.0 / (1.0 + phi)
    xi2, xi3 = xi * xi, xi * xi * xi
    w = np.stack(
        [
            mu * (2 * xi3 - 3 * xi2 - phi * xi + 1 + phi),
            mu * L * (xi3 - (2 + phi / 2) * xi2 + (1 + phi / 2) * xi),
            mu * (-2 * xi3 + 3 * xi2 + phi * xi),
            mu * L * (xi3 - (1 - phi / 2) * xi2 - (phi / 2) * xi),
        ],
        axis=-1,
    )
    dw = np.stack(
        [
            mu * (6 * xi2 - 6 * xi - phi) / L,
            mu * (3 * xi2 - (4 + phi) * xi + 1 + phi / 2),
            mu * (-6 * xi2 + 6 * xi + phi) / L,
            mu * (3 * xi2 - (2 - phi) * xi - phi / 2),
        ],
        axis=-1,
    )
    theta = np.stack(
        [
            6 * mu * (xi2 - xi) / L,
            mu * (3 * xi2 - (4 + phi) * xi + 1 + phi),
            -6 * mu * (xi2 - xi) / L,
            mu * (3 * xi2 - (2 - phi) * xi),
        ],
        axis=-1,
    )
    dtheta = np.stack(
        [
            6 * mu * (2 * xi - 1) / L**2,
            mu * (6 * xi - (4 + phi)) / L,
            -6 * mu * (2 * xi - 1) / L**2,
            mu * (6 * xi - (2 - phi)) / L,
        ],
        axis=-1,
    )
    one = np.ones_like(xi)
    d2theta = np.stack(
        [12 * mu / L**3 * one, 6 * mu / L**2 * one, -12 * mu / L**3 * one, 6 * mu / L**2 * one],
        axis=-1,
    )
    return Shape(w=w, dw=dw, theta=theta, dtheta=dtheta, d2theta=d2theta)


def element_matrices(
    length_m: float,
    ei_nm2: np.ndarray,
    kga_n: np.ndarray | None,
    rho_a_kg_per_m: np.ndarray,
    rho_i_kg_m: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness and consistent mass matrices of n beam elements.

    Parameters
    ----------
    length_m : element length (m), the same for all elements.
    ei_nm2 : (n,) bending stiffness EI (N m^2).
    kga_n : (n,) shear stiffness kappa G A (N), or None for Euler-Bernoulli.
    rho_a_kg_per_m : (n,) mass per length (kg/m).
    rho_i_kg_m : (n,) rotary inertia per length rho I (kg m), or None (none).

    Returns
    -------
    K, M : (n, 4, 4) element matrices in local DOF order (w1, theta1, w2, theta2).
    """
    ei = np.asarray(ei_nm2, dtype=float)
    n = ei.size
    phi = np.zeros(n) if kga_n is None else 12.0 * ei / (np.asarray(kga_n) * length_m**2)
    K = np.zeros((n, 4, 4))
    M = np.zeros((n, 4, 4))
    for xi, wq in zip(_GAUSS_XI, _GAUSS_WXI, strict=True):
        s = shape(np.full(n, xi), length_m, phi)
        dx = wq * length_m
        K += dx * ei[:, None, None] * s.dtheta[:, :, None] * s.dtheta[:, None, :]
        if kga_n is not None:
            gam = s.dw - s.theta
            K += dx * np.asarray(kga_n)[:, None, None] * gam[:, :, None] * gam[:, None, :]
        M += dx * np.asarray(rho_a_kg_per_m)[:, None, None] * s.w[:, :, None] * s.w[:, None, :]
        if rho_i_kg_m is not None:
            th = s.theta
            M += dx * np.asarray(rho_i_kg_m)[:, None, None] * th[:, :, None] * th[:, None, :]
    return K, M


def phi_of(length_m: float, ei_nm2: np.ndarray, kga_n: np.ndarray | None) -> np.ndarray:
    """Shear parameter Phi = 12 EI / (kappa G A L^2) per element (zeros if ``kga_n`` is None)."""
    ei = np.asarray(ei_nm2, dtype=float)
    if kga_n is None:
        return np.zeros_like(ei)
    return 12.0 * ei / (np.asarray(kga_n, dtype=float) * length_m**2)
