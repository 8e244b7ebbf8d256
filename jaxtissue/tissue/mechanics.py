"""Mechanics of the vertex model: the energy of Eq. 1, forces by ``jax.grad``, the threshold
overdamped step of Eq. 2 with a random force, and T1 after every step. The host driver (chunks,
progress, capacity growth) is :func:`jaxtissue.tissue.run_tissue`.

The jitted pieces are pure and shape-static; randomness comes from a JAX key, folded with the
global step index so that a run does not depend on how it is cut into chunks.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int, PRNGKeyArray, Scalar

from ..params import TissueParams
from .geometry import areas_and_perimeters
from .mesh import Mesh
from .topology import t1_pass


def energy(mesh: Mesh, params: TissueParams,
           target_area: Float[Array, " C"] | None = None) -> Scalar:
    """Eq. 1: ``E = 1/2 sum_alive_cells (kappa L^2 + eta (S - S0)^2)``.

    ``target_area`` (C,) overrides the reference area S0 per cell (growing cells).
    """
    s0 = params.S0 if target_area is None else target_area
    area, perimeter = areas_and_perimeters(mesh)
    per_cell = params.kappa * perimeter ** 2 + params.eta * (area - s0) ** 2
    return 0.5 * jnp.sum(jnp.where(mesh.cell_alive, per_cell, 0.0))


def forces(mesh: Mesh, params: TissueParams,
           target_area: Float[Array, " C"] | None = None) -> Float[Array, "V 2"]:
    """(V, 2) deterministic forces ``-dE/dR`` on every vertex, by ``jax.grad`` of :func:`energy`."""
    def e(v):
        return energy(dataclasses.replace(mesh, vertices=v), params, target_area)

    return -jax.grad(e)(mesh.vertices)


def mechanics_step(mesh: Mesh, params: TissueParams, key: PRNGKeyArray,
                   target_area: Float[Array, " C"] | None = None) -> Mesh:
    """One explicit Euler step of Eq. 2, ``R += dt F H(|F| - F0)``, ``F = -dE/dR + F_st``.

    F_st is Gaussian with standard deviation ``params.noise`` per component, drawn from
    ``key`` for every vertex. Pinned and dead vertices do not move.
    """
    f = forces(mesh, params, target_area)
    f = f + params.noise * jax.random.normal(key, f.shape, f.dtype)
    moving = ((jnp.sum(f * f, axis=-1) > params.F0 ** 2) & mesh.vertex_alive & ~mesh.pinned)
    return dataclasses.replace(mesh, vertices=mesh.vertices + jnp.where(
        moving[:, None], params.dt * f, 0.0))


class StepInfo(NamedTuple):
    """Per-step record of :func:`tissue_step` (stacked over steps by :func:`run_steps`).

    Attributes:
        t1: () int32, T1 transitions performed in the step.
        overflow: () int32, a cell that needed more than K_max sides, or -1.
    """

    t1: Int[Array, ""]
    overflow: Int[Array, ""]


def tissue_step(mesh: Mesh, params: TissueParams, key: PRNGKeyArray,
                target_area: Float[Array, " C"] | None = None) -> tuple[Mesh, StepInfo]:
    """One mechanics step followed by one T1 pass."""
    mesh = mechanics_step(mesh, params, key, target_area)
    out = t1_pass(mesh, params.t1_threshold, params.t1_new_length)
    return out.mesh, StepInfo(out.count, out.overflow)


def run_steps(mesh: Mesh, params: TissueParams, key: PRNGKeyArray, start: Int[Array, ""],
              n_steps: int, target_area: Float[Array, " C"] | None = None
              ) -> tuple[Mesh, StepInfo]:
    """``n_steps`` (static) tissue steps in one jitted ``lax.scan``, steps ``start .. start+n-1``.

    Step t draws its noise from ``fold_in(key, t)``. Returns the final mesh and the stacked
    :class:`StepInfo` (each field of shape (n_steps,)). Batch over meshes or keys with vmap.
    """
    # Numbers as arrays: a new parameter value must not trigger a new compilation.
    params = jax.tree.map(jnp.asarray, params)
    return _run_steps(mesh, params, key, jnp.asarray(start), n_steps, target_area)


@eqx.filter_jit
def _run_steps(mesh, params, key, start, n_steps, target_area):
    def body(m, t):
        return tissue_step(m, params, jax.random.fold_in(key, t), target_area)

    return jax.lax.scan(body, mesh, start + jnp.arange(n_steps))
