"""3-D Euler-Bernoulli beam element (12 DOFs) and its Hermite shape functions, vectorized over elements.

Node DOFs, in this order: u (axial), v (vertical), w (lateral), θx (torsion), v' = dv/dx, w' = dw/dx.
Using the slopes v', w' as rotational DOFs (instead of rotations about y and z) makes both bending
planes use the same Hermite matrices and avoids sign conventions that differ between planes.
"""

from __future__ import annotations

import numpy as np

NODE_DOFS = 6
U, V, W, TX, DV, DW = range(NODE_DOFS)


def hermite_bending(length: np.ndarray, flexural_rigidity: np.ndarray, mass: np.ndarray):
    """Stiffness and consistent mass (n, 4, 4) of one bending plane for DOFs (v1, v1', v2, v2')."""
    L = np.asarray(length, float)[:, None, None]
    k_unit = np.array([[12, 6, -12, 6], [6, 4, -6, 2], [-12, -6, 12, -6], [6, 2, -6, 4]], float)
    m_unit = np.array([[156, 22, 54, -13], [22, 4, 13, -3], [54, 13, 156, -22], [-13, -3, -22, 4]], float)
    # Scale rows/columns of slope DOFs by L: K_ij = EI/L³ k_ij L^(p_i+p_j), M_ij = mL/420 m_ij L^(p_i+p_j).
    powers = np.array([0, 1, 0, 1])
    scale = L ** (powers[:, None] + powers[None, :])
    K = np.asarray(flexural_rigidity, float)[:, None, None] / L**3 * k_unit * scale
    M = np.asarray(mass, float)[:, None, None] * L / 420.0 * m_unit * scale
    return K, M


def bar(length: np.ndarray, rigidity: np.ndarray, inertia: np.ndarray):
    """Stiffness and consistent mass (n, 2, 2) of a two-node bar (axial or torsion)."""
    L = np.asarray(length, float)[:, None, None]
    K = np.asarray(rigidity, float)[:, None, None] / L * np.array([[1.0, -1.0], [-1.0, 1.0]])
    M = np.asarray(inertia, float)[:, None, None] * L / 6.0 * np.array([[2.0, 1.0], [1.0, 2.0]])
    return K, M


def element_matrices(
    length: np.ndarray,
    youngs_modulus: float,
    shear_modulus: float,
    area: float,
    inertia_vertical: float,
    inertia_lateral: float,
    torsion_constant: float,
    mass_per_length: float,
    torsional_mass_per_length: float,
):
    """Stiffness and consistent mass (n, 12, 12) of 12-DOF beam elements of the given lengths."""
    length = np.asarray(length, float)
    n = length.size
    ones = np.ones(n)
    K = np.zeros((n, 12, 12))
    M = np.zeros((n, 12, 12))

    def place(block_K, block_M, local):
        idx = np.array(local)
        K[:, idx[:, None], idx[None, :]] += block_K
        M[:, idx[:, None], idx[None, :]] += block_M

    ax_K, ax_M = bar(length, youngs_modulus * area * ones, mass_per_length * ones)
    place(ax_K, ax_M, [U, NODE_DOFS + U])
    tx_K, tx_M = bar(length, shear_modulus * torsion_constant * ones, torsional_mass_per_length * ones)
    place(tx_K, tx_M, [TX, NODE_DOFS + TX])
    v_K, v_M = hermite_bending(length, youngs_modulus * inertia_vertical * ones, mass_per_length * ones)
    place(v_K, v_M, [V, DV, NODE_DOFS + V, NODE_DOFS + DV])
    w_K, w_M = hermite_bending(length, youngs_modulus * inertia_lateral * ones, mass_per_length * ones)
    place(w_K, w_M, [W, DW, NODE_DOFS + W, NODE_DOFS + DW])
    return K, M


def hermite(xi: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Cubic Hermite shape functions (n, 4) for (v1, v1', v2, v2') at local coordinates xi in [0, 1]."""
    xi = np.asarray(xi, float)
    L = np.asarray(length, float)
    xi2, xi3 = xi * xi, xi * xi * xi
    out = np.empty((*np.broadcast_shapes(xi.shape, L.shape), 4))  # filled by columns: no stacked temporaries
    out[..., 0] = 1 - 3 * xi2 + 2 * xi3
    out[..., 1] = L * (xi - 2 * xi2 + xi3)
    out[..., 2] = 3 * xi2 - 2 * xi3
    out[..., 3] = L * (xi3 - xi2)
    return out


def linear(xi: np.ndarray) -> np.ndarray:
    """Linear shape functions (n, 2) at local coordinates xi in [0, 1]."""
    xi = np.asarray(xi, float)
    return np.stack([1 - xi, xi], axis=-1)


def hermite_curvature(xi: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Second x-derivatives (n, 4) of the Hermite shape functions at xi in [0, 1]: v''(x) = Σ coef·(v1, v1', v2, v2').
    Linear in xi (Euler–Bernoulli elements carry a linear bending moment M = EI·v'')."""
    xi = np.asarray(xi, float)
    L = np.asarray(length, float)
    return np.stack([-6 + 12 * xi, L * (-4 + 6 * xi), 6 - 12 * xi, L * (6 * xi - 2)], axis=-1) / (L * L)[..., None]
