"""An independent solver of the chain's continuum limit with FiPy (benchmark-only dependency).

The continuum equations. Let ``x`` be the depth from the top of the bed (``0 <= x <= H``)
and ``S_a(x, t)`` the volume fraction of component ``a`` (``sum_a S_a = 1``). Taking
``dx -> 0`` in the continuous-time chain of :mod:`markovmix.solvers.continuous` (interface rates
``g = k (S_j - S_{j+1}) + ...`` with ``k = D/dx^2``, ``A = V/dx``) gives the conservation laws

    dS_a/dt + d/dx ( u_a S_a ) = d/dx ( D dS_a/dx ),        a = 0..N-1,

with the velocity of component ``a`` (positive downwards)

    u_a = w_a - lift_a F / Sigma_E,
    w_a = sum_{b>a} V[a, b] S_b           (a sinks into the coarser components present),
    F = sum_c w_c S_c                     (the volume flux carried down by segregation),
    Sigma_E = sum_{b in E} S_b            (the displaceable components, E as in the chain),

i.e. the return flux lifts the volume ``F`` back, shared over ``E`` in proportion to
content (``u_a = w_a`` where ``Sigma_E = 0``). No flux through ``x = 0`` and ``x = H``.
``sum_a u_a S_a = 0``, so the bed stays full.

How FiPy solves it: one ``CellVariable`` per component on a uniform ``Grid1D``, the N
equations ``TransientTerm == DiffusionTerm(D) - CentralDifferenceConvectionTerm(U_a)``.
FiPy's convection terms take a given face velocity, so the nonlinearity (``U_a``
depends on every ``S_b``) is handled by Picard sweeps: at each time step ``U_a`` is
recomputed from the current iterate's face values (arithmetic means) and the N
implicit-Euler systems are re-solved, ``sweeps`` times. With the velocities frozen
during a sweep the N equations are independent, so they are solved one by one (FiPy's
coupled ``eq_0 & eq_1 & ...`` form gives the same iterates at about three times the
assembly cost).
Central differencing of ``u_a S_a`` with the same face values used in ``U_a`` keeps
``sum_a`` of the convective fluxes zero up to the Picard residual (the velocities lag
the fractions by one sweep), so cells stay full to within that residual;
it is stable here because the cell Peclet number ``max|V| dx / D`` is below 2 for
``dx <= 1``. The velocity is set to zero on the two boundary faces (no flux).
Discretisation errors: second order in ``dx``, first order in ``dt`` (implicit Euler).
"""

from __future__ import annotations

import numpy as np


def solve_fipy(
    height: float,
    D: float,
    V: np.ndarray,
    S0: np.ndarray,
    t_out: np.ndarray,
    dt: float,
    sweeps: int = 2,
) -> np.ndarray:
    """Integrate the continuum equations (module docstring) with FiPy.

    Parameters
    ----------
    height : bed height H
    D : dispersion coefficient
    V : array (N, N), segregation velocities (strictly upper)
    S0 : array (N, nx), initial cell averages on ``nx`` uniform cells from the top
    t_out : output times; each must be a whole number of steps ``dt``
    dt : time step (implicit Euler)
    sweeps : Picard sweeps per step (>= 1)

    Returns
    -------
    array (len(t_out), N, nx): the states at ``t_out``
    """
    import fipy as fp

    V = np.asarray(V, dtype=float)
    N, nx = S0.shape
    E = (V.sum(axis=0) > 0).astype(float)
    mesh = fp.Grid1D(nx=nx, dx=height / nx)
    S = [fp.CellVariable(mesh=mesh, value=S0[a], hasOld=True) for a in range(N)]
    U = [fp.FaceVariable(mesh=mesh, rank=1, value=0.0) for _ in range(N)]
    exterior = np.asarray(mesh.exteriorFaces)

    def update_velocities() -> None:
        Sf = np.array([np.asarray(s.arithmeticFaceValue) for s in S])  # (N, faces)
        w = V @ Sf
        F = (w * Sf).sum(axis=0)
        sigma_e = (E[:, None] * Sf).sum(axis=0)
        ratio = np.divide(F, sigma_e, out=np.zeros_like(F), where=sigma_e > 0)
        u = w - E[:, None] * ratio
        u[:, exterior] = 0.0
        for a in range(N):
            U[a].setValue(u[a][None, :])

    eqs = [
        fp.TransientTerm(var=S[a])
        == fp.DiffusionTerm(coeff=D, var=S[a])
        - fp.CentralDifferenceConvectionTerm(coeff=U[a], var=S[a])
        for a in range(N)
    ]
    solver = fp.LinearLUSolver(tolerance=1e-12)
    t_out = np.asarray(t_out, dtype=float)
    marks = np.rint(t_out / dt).astype(int)
    if np.any(np.abs(marks * dt - t_out) > 1e-9 * max(1.0, float(t_out.max()))):
        raise ValueError("every output time must be a whole number of steps dt")
    out = np.empty((len(t_out), N, nx))
    k = 0
    for i, mark in enumerate(marks):
        while k < mark:
            for s in S:
                s.updateOld()
            for _ in range(sweeps):
                update_velocities()
                for a in range(N):
                    eqs[a].sweep(var=S[a], dt=dt, solver=solver)
            k += 1
        out[i] = np.array([np.asarray(s.value) for s in S])
    return out
