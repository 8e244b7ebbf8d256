"""Mechanics of the vertex model: the energy of Eq. 1, forces by ``jax.grad``, the threshold
overdamped step of Eq. 2 with a random force, T1 after every step, and a chunked host driver.

The jitted pieces are pure and shape-static; randomness comes from a JAX key, folded with the
global step index so that a run does not depend on how it is cut into chunks.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PRNGKeyArray, Scalar

from ..driver import progress as progress_bar
from ..errors import CapacityError
from ..params import TissueParams
from .geometry import cell_areas, cell_perimeters
from .mesh import Mesh, grow_mesh
from .topology import t1_pass


def energy(mesh: Mesh, params: TissueParams,
           target_area: Float[Array, " C"] | None = None) -> Scalar:
    """Eq. 1: ``E = 1/2 sum_alive_cells (kappa L^2 + eta (S - S0)^2)``.

    ``target_area`` (C,) overrides the reference area S0 per cell (growing cells).
    """
    s0 = params.S0 if target_area is None else target_area
    per_cell = params.kappa * cell_perimeters(mesh) ** 2 + params.eta * (cell_areas(mesh) - s0) ** 2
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


class RunResult(NamedTuple):
    """Result of :func:`simulate`: the final mesh and the T1 events per step (n_steps,)."""

    mesh: Mesh
    t1_per_step: np.ndarray


def simulate(mesh: Mesh, params: TissueParams, key: PRNGKeyArray, n_steps: int, *,
             chunk: int = 200, grow: bool = True, k_limit: int = 32,
             target_area: Float[Array, " C"] | None = None,
             on_chunk: Callable[[int, Mesh], None] | None = None,
             progress: bool | None = None) -> RunResult:
    """Run ``n_steps`` steps in jitted chunks from a host loop (progress, overflow checks).

    When a chunk reports a cell that needs more than K_max sides, the mesh is grown
    (K_max + 2, up to ``k_limit``) and the chunk repeated from its start, which gives the
    same result as a run with the larger K_max from the beginning; with ``grow=False`` (or
    past ``k_limit``) a CapacityError names the cell. ``on_chunk(step, mesh)`` is called
    after every chunk (snapshots). Same key, same result, whatever ``chunk`` is.
    """
    t1 = []
    done = 0
    chunks = range(0, n_steps, chunk)
    for start in progress_bar(chunks, total=len(chunks), desc="tissue", enabled=progress):
        steps = min(chunk, n_steps - start)
        while True:
            new, info = run_steps(mesh, params, key, start, steps, target_area)
            overflow = np.asarray(info.overflow)
            if np.all(overflow < 0):
                break
            cell = int(overflow[overflow >= 0][0])
            if not grow or mesh.k_max + 2 > k_limit:
                raise CapacityError(f"cell {cell} needs more than k_max={mesh.k_max} sides "
                                    f"for a T1; use a mesh with k_max >= {mesh.k_max + 1}")
            mesh = grow_mesh(mesh, k_max=mesh.k_max + 2)
        mesh = new
        t1.append(np.asarray(info.t1))
        done += steps
        if on_chunk is not None:
            on_chunk(done, mesh)
    return RunResult(mesh, np.concatenate(t1) if t1 else np.zeros(0, np.int32))
