"""The coupled structure–vehicle system both integrators solve: its matrices and kinematic vectors."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .loads import StepInput
from .vehicle import TrainModel


def block_diag(structural: sp.spmatrix, vehicle_blocks: np.ndarray) -> sp.csr_matrix:
    if vehicle_blocks.shape[1] == 0:
        return sp.csr_matrix(structural)
    return sp.block_diag([structural, *vehicle_blocks], format="csr")


def vehicle_block(train: TrainModel, mass_coefficient: float, damping_coefficient: float) -> np.ndarray:
    """The cars' effective matrices K + mass_coefficient·M + damping_coefficient·C, (cars, d, d)."""
    return train.K + mass_coefficient * train.M + damping_coefficient * train.C


def contact_vectors(inp: StepInput, train: TrainModel, n_s: int) -> sp.csc_matrix:
    """Full kinematic vectors B ((n_s + n_v) × m) of all contacts: gap = Bᵀ x − ρ."""
    c = train.contacts
    m, w = inp.dofs.shape
    rows = np.concatenate([inp.dofs.ravel(), (n_s + c.vehicle_dofs).ravel()])
    cols = np.concatenate([np.repeat(np.arange(m), w), np.repeat(np.arange(m), c.vehicle_dofs.shape[1])])
    vals = np.concatenate([-inp.coefs.ravel(), c.vehicle_coefs.ravel()])
    return sp.csc_matrix((vals, (rows, cols)), shape=(n_s + train.n, m))


