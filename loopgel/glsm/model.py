"""Total gel energy of a lattice, eq. (13), its nodal forces, eq. (14), and its tangent.

U_tot = sum_m size^3 u(m), with u the energy per lattice volume of
:meth:`loopgel.core.energy.GelLaw.lattice_energy` (eq. 23, the element's as-prepared
reference being the lattice shrunk by ``lattice.pre``).  The law is evaluated once
per material on all of its elements (a loop over materials, never over elements).

Forces are exact gradients with p_U held fixed (the stress of eq. 11 is the p_U-fixed
derivative, docs/model.md section 4).  The tangent (for Newton) is the exact Hessian with
p_U fixed plus, at steady state, the non-symmetric term from p_U = p_U(I1_avg) of
eq. (6) inside the residual.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from loopgel.core import chains
from loopgel.core.energy import FractionLaw, GelLaw
from loopgel.core.errors import EXIT_BAD_INPUT, LoopgelError, MemoryLimitError
from loopgel.core.lattice import Lattice
from loopgel.core.rupture import RuptureMeasure
from loopgel.glsm import fastkernel
from loopgel.glsm.domain import InvalidState
from loopgel.glsm.element import Geometry, HexKernel
from loopgel.glsm.linear import memory_budget

__all__ = ["GelEnergy", "InvalidState", "MODES", "KERNELS", "KernelUnavailable"]

MODES = ("average", "gauss")
KERNELS = ("auto", "numpy", "numba")  # solver.glsm.kernel: compiled element kernels (glsm.fastkernel) or numpy


class KernelUnavailable(LoopgelError):
    """``kernel = "numba"`` asked for, numba not importable."""

    exit_code = EXIT_BAD_INPUT


BLOCK = 1024  # elements per block in the average-mode force path (temporaries stay in cache)


@dataclass
class AvgState:
    """Average-mode kinematics from the fast path: I1, J per element and, per block of
    elements, (start, e, dV/de), both (3, B, 8) (:meth:`glsm.element.HexKernel.avg_block`)."""

    I1: np.ndarray
    J: np.ndarray
    blocks: list[tuple[int, np.ndarray, np.ndarray]]
    gen: int = 0  # the blocks live in reused buffers: valid while gen is the model's latest


def _scatter_matrix(rows: np.ndarray, n_rows: int) -> sp.csr_matrix:
    """The 0/1 matrix summing slot k of a flat vector into row rows[k]."""
    return sp.csr_matrix((np.ones(rows.size), (rows, np.arange(rows.size))), shape=(n_rows, rows.size))


# peak memory of a solve per element (the tangent's pattern and values, kinematics, forces, the
# linear solver), measured with tracemalloc on a 16^3 gel (4096 elements, GAMG): numpy kernels
# 64 kB, the compiled ones 28 kB; the pattern grows linearly in the elements
BYTES_PER_ELEMENT = {"numpy": 64e3, "numba": 28e3}


def check_memory(n_elements: int, compiled: bool, shape: str = "") -> None:
    """Refuse (MemoryLimitError, before anything is allocated) a lattice whose solve needs more
    memory than the budget of :func:`loopgel.glsm.linear.memory_budget`."""

    need = BYTES_PER_ELEMENT["numba" if compiled else "numpy"] * n_elements
    budget = memory_budget()
    if need > budget:
        what = f"the {shape} lattice ({n_elements} elements)" if shape else f"{n_elements} elements"
        raise MemoryLimitError(
            f"glsm: {what} needs about {need / 1e9:.3g} GB, more than the {budget / 1e9:.3g} GB "
            "available (a coarser grid, or LOOPGEL_MEMORY_BUDGET in bytes on a larger machine)")


class GelEnergy:
    """Energy, forces and tangent of the lattice ``lat`` in evaluation ``mode``.

    ``kernel``: ``"numba"`` evaluates forces, energy, average-mode kinematics and steady p_U
    with the compiled kernels of :mod:`glsm.fastkernel` (the same law, compiled), ``"numpy"``
    with the vectorised numpy below, ``"auto"`` numba when it can be imported (``backend``
    says which one is used).  The tangent is numpy in every case.  A lattice with a loop
    fraction (``lat.frac``, per-element laws) always runs numpy: ``"auto"`` picks it,
    ``"numba"`` is refused (:class:`KernelUnavailable`)."""

    def __init__(self, lat: Lattice, mode: str = "average", kernel: str = "auto") -> None:
        if mode not in MODES:
            raise ValueError(f"unknown gLSM mode {mode!r} (one of {', '.join(MODES)})")
        if kernel not in KERNELS:
            raise ValueError(f"unknown gLSM kernel {kernel!r} (one of {', '.join(KERNELS)})")
        self.lat, self.mode = lat, mode
        self.kernel = HexKernel(lat.size)
        self.N, self.E = lat.n_nodes, lat.n_cells
        check_memory(self.E, kernel != "numpy" and lat.frac is None and fastkernel.available(),
                     "x".join(map(str, lat.scene.shape)))
        self.cells = np.ascontiguousarray(lat.cells)
        # (material, its elements); with a loop fraction (lat.frac) one group -1 of every element
        # whose law and pre are per element, shaped like the invariants ((E,) or (E, 1))
        self.groups: list[tuple[int, slice | np.ndarray]] = []
        self._flaw: FractionLaw | None = None
        if lat.frac_law is not None:
            shape = (self.E, 1) if mode == "gauss" else (self.E,)
            fl = lat.frac_law
            self._flaw = FractionLaw.bound(GelLaw(fl.mat, fl.finite, True), np.asarray(lat.frac).reshape(shape))
            self._fpre = np.asarray(lat.pre, dtype=float).reshape(shape)
            self.groups.append((-1, slice(None)))
        for m in range(len(lat.laws) if self._flaw is None else 0):
            idx = np.flatnonzero(lat.cell_mat == m)
            if idx.size == self.E:
                self.groups.append((m, slice(None)))
            elif idx.size:
                self.groups.append((m, idx))
        self.J_min = lat.phi0_cell / lat.pre**3  # J_lat must stay above (phi < 1)
        self.c0v0 = float(lat.laws[0].mat.c0v0)
        # scatter (E*8 element-node slots -> N nodes) as a sparse 0/1 matrix
        flat = self.cells.ravel()
        self.S = _scatter_matrix(flat, self.N)
        self._scat = (flat[None, :] * 3 + np.arange(3)[:, None]).ravel()  # (3, E*8) -> node*3 + i
        # average-mode fast path: element blocks laid out element-fastest, (8, B) node ids each,
        # and the scatter of their (3, 8, B) element-node forces into node*3 + i
        self._cellsT = [np.ascontiguousarray(self.cells[s0 : s0 + BLOCK].T) for s0 in range(0, self.E, BLOCK)]
        if mode == "average":
            idx = np.concatenate([(cT[None, :, :] * 3 + np.arange(3)[:, None, None]).ravel() for cT in self._cellsT])
            self._S_blk = _scatter_matrix(idx, 3 * self.N)  # one sparse product: faster than np.bincount
        self.loop_groups = [(m, s) for m, s in self.groups if self.law_of(m).loops]
        self._patterns: dict = {}
        self._ws: dict | None = None
        self._gxv: list = []
        self._gen = 0
        self._fe: np.ndarray | None = None
        self._dof = (self.cells[:, :, None] * 3 + np.arange(3)[None, None, :]).reshape(self.E, 24)
        if lat.frac is not None and kernel == "numba":
            raise KernelUnavailable(
                "solver.glsm.kernel = 'numba': the compiled kernels take one law per material, not a loop "
                "fraction per element (a design's forward model); use 'auto' or 'numpy'")
        if kernel == "numba" and not fastkernel.available():
            raise KernelUnavailable(
                "solver.glsm.kernel = 'numba': numba is not installed (pip install -c constraints.txt "
                "'.[fast]'); use 'auto' or 'numpy'")
        # a loop fraction (per-element laws) runs the numpy kernels: glsm.fastkernel has one
        # parameter row per material
        fast = kernel != "numpy" and lat.frac is None and fastkernel.available()
        self.backend = "numba" if fast else "numpy"
        self._fast = fastkernel.FastKernel(self) if self.backend == "numba" else None
        self.fast_tangent = True  # tangent_at: the compiled tangent with the numba kernels (False: numpy)

    def law_of(self, m: int) -> GelLaw:
        """The law of group m (a material, or -1: the loop fraction of every element)."""
        return self._flaw if m < 0 else self.lat.laws[m]

    def pre_of(self, m: int):
        """The initial stretch of group m: a number, or per element (group -1)."""
        return self._fpre if m < 0 else self.lat.pre_mat[m]

    # ----------------------------------------------------------------------------
    def geometry(self, x: np.ndarray, check: bool = True) -> Geometry:
        """Gauss-point kinematics at node positions x (N, 3); raise InvalidState
        when phi >= 1 anywhere or an element is inverted."""
        xc = np.take(np.ascontiguousarray(x.T), self.cells, axis=1)
        geo = self.kernel.geometry(xc)
        if check:
            if not np.all(np.isfinite(geo.Jq)):
                raise InvalidState("non-finite node positions")
            if np.any(geo.Jq <= 0.0):
                raise InvalidState("an element is inverted (det F <= 0 at a Gauss point)")
            Jt = geo.Jq if self.mode == "gauss" else geo.J
            Jmin = self.J_min[:, None] if self.mode == "gauss" else self.J_min
            if np.any(Jt <= Jmin):
                raise InvalidState("polymer volume fraction phi >= 1 in an element")
        return geo

    def state(self, x: np.ndarray) -> Geometry | AvgState:
        """Kinematics for energy-free evaluations (forces, p_U, mobility): the blocked fast
        path in average mode (checks phi < 1 only), the full Gauss geometry otherwise."""
        if self.mode != "average":
            return self.geometry(x)
        if self._fast is not None:
            self._gen += 1
            return AvgState(*self._fast.state(x), [], self._gen)
        xT = np.ascontiguousarray(x.T)
        E = self.E
        I1 = np.empty(E)
        J = np.empty(E)
        blocks = []
        kern = self.kernel
        if self._ws is None:  # work buffers, reused by every call (no page faults)
            B = min(BLOCK, E)
            self._ws = {"cr": np.empty(36 * B), "t": np.empty(12 * B), "xc": np.empty(24 * B)}
            self._gxv = [
                (np.empty((3, 32, min(BLOCK, E - s0))), np.empty((3, 8, min(BLOCK, E - s0))))
                for s0 in range(0, E, BLOCK)
            ]
        self._gen += 1
        xbuf = self._ws["xc"]
        for q, s0 in enumerate(range(0, E, BLOCK)):
            cT = self._cellsT[q]
            P, dVe = self._gxv[q]
            xc = xbuf[: 24 * cT.shape[1]].reshape(3, 8, cT.shape[1])
            np.take(xT, cT, axis=1, out=xc)
            I1[s0 : s0 + BLOCK], J[s0 : s0 + BLOCK] = kern.avg_block(xc, P, dVe, self._ws)
            blocks.append((s0, P, dVe))
        if not np.all(J > self.J_min):
            raise InvalidState("polymer volume fraction phi >= 1 (or an inverted element)")
        return AvgState(I1, J, blocks, self._gen)

    def invariants(self, geo: Geometry | AvgState) -> tuple[np.ndarray, np.ndarray]:
        """(I1, J) at which the law is evaluated: (E,) for average, (E, 8) for gauss."""
        return (geo.I1q, geo.Jq) if self.mode == "gauss" else (geo.I1, geo.J)

    def _pU_b(self, pU: np.ndarray, sel) -> np.ndarray:
        """p_U of the elements ``sel`` shaped like their invariants: (E_sel,) in average mode,
        (E_sel, 8) in gauss mode (one p_U per Gauss point; a per-element p_U is broadcast)."""
        p = pU[sel]
        if self.mode == "gauss" and p.ndim == 1:
            return p[:, None]
        return p

    def pU_shape(self) -> tuple[int, ...]:
        """Shape of the loop state: one p_U per element (average) or per Gauss point (gauss)."""
        return (self.E, 8) if self.mode == "gauss" else (self.E,)

    # ----------------------------------------------------------------------------
    def element_energy(self, geo: Geometry, T: float, pU: np.ndarray) -> np.ndarray:
        """size^3 u per element (E,)."""
        I1, J = self.invariants(geo)
        u = np.empty_like(I1)
        for m, sel in self.groups:
            u[sel] = self.law_of(m).lattice_energy(I1[sel], J[sel], T, self._pU_b(pU, sel), self.pre_of(m))
        if self.mode == "gauss":
            u = u @ self.kernel.w
        return self.kernel.size**3 * u

    def energy(self, x: np.ndarray, T: float, pU: np.ndarray) -> float:
        if self._fast is not None:
            return float(np.sum(self._fast.element_energy(x, T, pU, self.mode)))
        return float(np.sum(self.element_energy(self.geometry(x), T, pU)))

    def derivs(self, geo: Geometry, T: float, pU: np.ndarray, second: bool = False):
        """(u_I1, u_J[, u_I1I1, u_JJ]) of the lattice energy, shaped like the invariants.

        Second derivatives by central differences of the analytic first derivatives
        (relative step 1e-6): only the Newton tangent uses them."""
        I1, J = self.invariants(geo)
        a = np.empty_like(I1)
        b = np.empty_like(I1)
        a2 = np.empty_like(I1) if second else None
        b2 = np.empty_like(I1) if second else None
        for m, sel in self.groups:
            law, pre, p = self.law_of(m), self.pre_of(m), self._pU_b(pU, sel)
            i1, j = I1[sel], J[sel]
            a[sel], b[sel] = law.lattice_derivs(i1, j, T, p, pre)
            if second:
                h = 1e-6
                with np.errstate(invalid="ignore", divide="ignore"):  # a side past phi = 1 / full extension
                    ap, _ = law.lattice_derivs(i1 * (1 + h), j, T, p, pre)
                    am, _ = law.lattice_derivs(i1 * (1 - h), j, T, p, pre)
                    _, bp = law.lattice_derivs(i1, j * (1 + h), T, p, pre)
                    _, bm = law.lattice_derivs(i1, j * (1 - h), T, p, pre)
                a2[sel] = _difference(ap, a[sel], am, h * i1)
                b2[sel] = _difference(bp, b[sel], bm, h * j)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise InvalidState("a folded strand is past full extension (infinite chain force)")
        return (a, b, a2, b2) if second else (a, b)

    def _q_coeffs(self, v: np.ndarray) -> np.ndarray:
        """Per-Gauss-point weights (E, 8) of a per-invariant quantity."""
        w = self.kernel.w
        return v * w[None, :] if self.mode == "gauss" else v[:, None] * w[None, :]

    def element_grad(self, geo: Geometry, T: float, pU: np.ndarray) -> np.ndarray:
        """dU_e/dx for every element, (3, E, 8)."""
        a, b = self.derivs(geo, T, pU)
        s3 = self.kernel.size**3
        return self.kernel.grad(geo, s3 * self._q_coeffs(a), s3 * self._q_coeffs(b))

    def scatter(self, fe: np.ndarray) -> np.ndarray:
        """Sum element-node vectors (3, E, 8) into nodal vectors (N, 3)."""
        return np.bincount(self._scat, weights=fe.ravel(), minlength=3 * self.N).reshape(self.N, 3)

    def forces(self, x: np.ndarray, T: float, pU: np.ndarray, geo=None) -> np.ndarray:
        """Internal nodal forces F = -dU/dx (eq. 14), p_U fixed, (N, 3)."""
        if self._fast is not None:  # compiled: kinematics from x again (cheaper than storing them)
            return self._fast.forces(x, T, pU, self.mode)
        geo = self.state(x) if geo is None else geo
        if not isinstance(geo, AvgState):
            return -self.scatter(self.element_grad(geo, T, pU))
        if geo.gen != self._gen:  # its block buffers were overwritten by a later state()
            geo = self.state(x)
        a, b = self.derivs(geo, T, pU)
        cI = (-(self.kernel.size**3)) * a  # -dU/dI1 per element
        cV = -b  # -dU/dV = -(du/dJ)  (J = V / size^3, U = size^3 u)
        if self._fe is None:  # element-node forces, block after block, (3, 8, B) each
            self._fe = np.empty(24 * self.E)
            self._fe_tmp = np.empty(48 * min(BLOCK, self.E))
        for s0, P, dVe in geo.blocks:
            n = P.shape[2]
            out = self._fe[24 * s0 : 24 * (s0 + n)].reshape(3, 8, n)
            self.kernel.avg_forces(P, dVe, cI[s0 : s0 + n], cV[s0 : s0 + n], out,
                                   self._fe_tmp[: 48 * n].reshape(3, 16, n))
        return (self._S_blk @ self._fe).reshape(self.N, 3)

    # ----------------------------------------------------------------------------
    def pU_steady(self, geo: Geometry | AvgState) -> np.ndarray:
        """Steady-state p_U, eq. (6), at every evaluation point (element averages in average
        mode, Gauss points in gauss mode), lam_bar^2 = pre^2 I1 / 3."""
        if self._fast is not None and self.mode == "average":
            return self._fast.pU_steady(geo.I1)
        I1, _ = self.invariants(geo)
        pU = np.zeros(self.pU_shape())
        for m, sel in self.loop_groups:
            pU[sel] = self.law_of(m).pU_steady(self.pre_of(m) ** 2 * I1[sel])
        return pU

    def pU_kinetic(self, geo: Geometry | AvgState, pU_old: np.ndarray, dt: float) -> np.ndarray:
        """p_U after a step dt of eq. (1) from ``pU_old`` with the rates of the state ``geo``,
        integrated exactly for frozen strain (:func:`loopgel.core.chains.pU_step`)."""
        I1, _ = self.invariants(geo)
        pU = np.zeros(self.pU_shape())
        for m, sel in self.loop_groups:
            lam = np.sqrt(self.pre_of(m) ** 2 * I1[sel] / 3.0)
            pU[sel] = chains.pU_step(self._pU_b(pU_old, sel), lam, self.law_of(m).mat, dt)
        return pU

    def dpU_dI1(self, geo: Geometry | AvgState, pU_of) -> np.ndarray:
        """d p_U / d I1 at every evaluation point for the loop state ``pU_of(I1, m, sel)`` of
        material m (steady or kinetic), by central differences (relative step 1e-6)."""
        I1, _ = self.invariants(geo)
        d = np.zeros(self.pU_shape())
        h = 1e-6
        for m, sel in self.loop_groups:
            i1 = I1[sel]
            d[sel] = (pU_of(i1 * (1 + h), m, sel) - pU_of(i1 * (1 - h), m, sel)) / (2 * h * i1)
        return d

    def dpU_dI1_steady(self, geo: Geometry | AvgState) -> np.ndarray:
        """d p_U / d I1 of the steady state, eq. (6), at every evaluation point."""
        return self.dpU_dI1(geo, lambda i1, m, sel: self.law_of(m).pU_steady(self.pre_of(m) ** 2 * i1))

    def chain_extension(self, geo: Geometry | AvgState) -> float:
        """The chain extension compared with ``protocol.rupture_x`` (:mod:`loopgel.core.rupture`):
        by default the rms x = lam_bar / sqrt(N) over each averaging volume (the cell mean of x^2
        from the element-average I1, or the weighted mean over the Gauss points, which 2x2x2
        Gauss integrates exactly), maximised; ``rupture_average = "point"``: the largest x over
        the evaluation points."""
        I1, _ = self.invariants(geo)
        rm = self.rupture_measure
        f = rm.x2_factor()
        if rm.pointwise:
            x2 = I1 * (f[:, None] if I1.ndim == 2 else f)
            return float(np.sqrt(np.max(x2))) if x2.size else 0.0
        I1c = I1 @ (self.kernel.w / np.sum(self.kernel.w)) if I1.ndim == 2 else I1
        return rm.from_cell_means(f * I1c)

    @property
    def rupture_measure(self) -> RuptureMeasure:
        if getattr(self, "_rupture", None) is None:
            self._rupture = RuptureMeasure(self.lat)
        return self._rupture

    def tangent_at(
        self, x: np.ndarray, T: float, pU: np.ndarray, dpU=None, dofs: np.ndarray | None = None
    ) -> sp.csc_matrix:
        """:meth:`tangent` at node positions x: compiled (:meth:`glsm.fastkernel.FastKernel.tangent`)
        with the numba kernels unless ``fast_tangent`` is off, else numpy.  ``dpU``: None (p_U
        fixed), ``"steady"`` (d p_U/d I1 of eq. 6) or d p_U/d I1 at the evaluation points."""
        if self._fast is not None and self.fast_tangent:
            return self._fast.tangent(x, T, pU, dpU, dofs, self.mode)
        geo = self.geometry(x, check=False)
        if isinstance(dpU, str):
            dpU = self.dpU_dI1_steady(geo) if self.loop_groups else None
        return self.tangent(geo, T, pU, dpU, dofs)

    def tangent(
        self, geo: Geometry, T: float, pU: np.ndarray, dpU: np.ndarray | None, dofs: np.ndarray | None = None
    ) -> sp.csc_matrix:
        """d^2 U/dx^2 (3N x 3N, dof n*3 + i; restricted to ``dofs`` if given); with ``dpU`` (d p_U /
        d I1 at the evaluation points, p_U a function of the state: steady state or an implicit
        kinetic step) the Jacobian of the residual -dU/dx(x; p_U(x)) (non-symmetric)."""
        kern, s3 = self.kernel, self.kernel.size**3
        a, b, a2, b2 = self.derivs(geo, T, pU, second=True)
        Ke = kern.hess_linear(geo, s3 * self._q_coeffs(a), s3 * self._q_coeffs(b))
        gI, gJ = kern.grad_q(geo)  # (E, q, 24)
        if self.mode == "gauss":
            wq = kern.w[None, :]
            Ke += np.einsum("eq,eqa,eqb->eab", s3 * wq * a2, gI, gI)
            Ke += np.einsum("eq,eqa,eqb->eab", s3 * wq * b2, gJ, gJ)
        else:
            gIa = np.einsum("q,eqa->ea", kern.w, gI)
            gJa = np.einsum("q,eqa->ea", kern.w, gJ)
            Ke += (s3 * a2)[:, None, None] * gIa[:, :, None] * gIa[:, None, :]
            Ke += (s3 * b2)[:, None, None] * gJa[:, :, None] * gJa[:, None, :]
        if dpU is not None and self.loop_groups:
            Ke += self._pU_term(geo, T, pU, dpU, gI, gJ)
        return self._assemble(Ke, dofs)

    def _assemble(self, Ke: np.ndarray, dofs: np.ndarray | None) -> sp.csc_matrix:
        """Sum element matrices (E, 24, 24) into a CSC matrix on ``dofs`` (all if None), with
        the sparsity pattern and the slot of every element entry computed once."""
        keep, slot, indices, indptr, m, nnz = self._pattern(dofs)
        data = np.bincount(slot, weights=Ke.ravel()[keep], minlength=nnz)
        return sp.csc_matrix((data, indices, indptr), shape=(m, m))

    def _pattern(self, dofs: np.ndarray | None) -> tuple:
        """(keep, slot, indices, indptr, m, nnz) of the tangent on ``dofs``: the kept entries of the
        flattened (E, 24, 24) element matrices, the CSC slot of each, the CSC pattern; cached."""
        key = None if dofs is None else dofs.tobytes()
        pat = self._patterns.get(key)
        if pat is None:
            n = 3 * self.N
            shape = (self.E, 24, 24)
            rows = np.broadcast_to(self._dof[:, :, None], shape).ravel()
            cols = np.broadcast_to(self._dof[:, None, :], shape).ravel()
            new = np.arange(n) if dofs is None else np.full(n, -1)
            m = n if dofs is None else dofs.size
            if dofs is not None:
                new[dofs] = np.arange(m)
            r, c = new[rows], new[cols]
            keep = np.flatnonzero((r >= 0) & (c >= 0))
            lin = c[keep].astype(np.int64) * m + r[keep]  # column-major: CSC order
            uniq, slot = np.unique(lin, return_inverse=True)
            indices = (uniq % m).astype(np.int32)
            indptr = np.searchsorted(uniq // m, np.arange(m + 1)).astype(np.int32)
            pat = (keep, slot, indices, indptr, m, uniq.size)
            self._patterns[key] = pat
        return pat

    def _pU_term(self, geo: Geometry, T: float, pU: np.ndarray, dp: np.ndarray, gI: np.ndarray,
                 gJ: np.ndarray) -> np.ndarray:
        """sum over evaluation points of (d grad U / d p_U) (x) (dp_U/dI1 grad I1), (E, 24, 24).

        The law is linear in p_U (:meth:`loopgel.core.energy.GelLaw.lattice_dpU`, eqs. 10, 23).  Where the
        folded strand is past its pole p_U = 1 is flat and the term vanishes."""
        I1, J = self.invariants(geo)
        da = np.zeros_like(I1)
        db = np.zeros_like(I1)
        for m, sel in self.loop_groups:
            da[sel], db[sel] = self.law_of(m).lattice_dpU(I1[sel], J[sel], self.pre_of(m))
        s3 = self.kernel.size**3
        w = self.kernel.w
        if self.mode == "gauss":  # per Gauss point q: s3 w_q (da_q gI_q + db_q gJ_q) (x) dp_q gI_q
            dg = s3 * w[None, :, None] * (da[:, :, None] * gI + db[:, :, None] * gJ)  # (E, q, 24)
            return np.einsum("eqa,eqb->eab", dg, dp[:, :, None] * gI)
        gIa = np.einsum("q,eqa->ea", w, gI)
        gJa = np.einsum("q,eqa->ea", w, gJ)
        dgrad = s3 * (da[:, None] * gIa + db[:, None] * gJa)
        return dgrad[:, :, None] * (dp[:, None] * gIa)[:, None, :]


def _difference(fp: np.ndarray, f0: np.ndarray, fm: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """df/dx from f(x + dx), f(x), f(x - dx): central, or one-sided where one side lies outside
    the admissible states (phi >= 1 or past full extension: not finite) within dx of x."""
    central = (fp - fm) / (2.0 * dx)
    return np.where(np.isfinite(fm), np.where(np.isfinite(fp), central, (f0 - fm) / dx), (fp - f0) / dx)
