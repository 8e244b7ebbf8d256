"""The vertex-model tissue (docs/model.md section 5): mesh arrays, geometry, mechanics, topology,
and the constructors of valid meshes (``from_polygons``, ``stripe``)."""

from ..params import BOUNDARIES
from .build import from_polygons, stripe
from .geometry import (CellShape, areas_and_perimeters, cell_areas, cell_centroids,
                       cell_perimeters, cell_polygons, cell_shape, edge_lengths, edge_vectors,
                       neighbour_table, self_intersecting)
from .mechanics import (energy, forces, guard_displacements, invalid_cells, mechanics_step,
                        shortest_incident_edges, tissue_step)
from .mesh import Mesh, grow_mesh
from .topology import (MergeResult, T1Result, TopologyReport, boundary_merge_pass, check_topology,
                       expected_euler, shared_edge_slots, t1_pass, validate_mesh)

# Proliferation, the mechanics-only run and its pictures.
from .proliferation import Divisions, divide_cells, grow_reference_areas, proliferate
from .render import Frame, draw_tissue, frame_polygons, save_animation, save_tissue_png
from .run import TissueRun, TissueState, grow_state, init_state, run_chunk, run_tissue

__all__ = [
    "BOUNDARIES",
    "CellShape",
    "Mesh",
    "MergeResult",
    "T1Result",
    "TopologyReport",
    "areas_and_perimeters",
    "boundary_merge_pass",
    "cell_areas",
    "cell_centroids",
    "cell_perimeters",
    "cell_polygons",
    "cell_shape",
    "check_topology",
    "edge_lengths",
    "edge_vectors",
    "energy",
    "expected_euler",
    "forces",
    "from_polygons",
    "grow_mesh",
    "guard_displacements",
    "invalid_cells",
    "mechanics_step",
    "neighbour_table",
    "self_intersecting",
    "shared_edge_slots",
    "shortest_incident_edges",
    "stripe",
    "t1_pass",
    "tissue_step",
    "validate_mesh",
    # proliferation, run, render
    "Divisions",
    "Frame",
    "TissueRun",
    "TissueState",
    "divide_cells",
    "draw_tissue",
    "frame_polygons",
    "grow_reference_areas",
    "grow_state",
    "init_state",
    "proliferate",
    "run_chunk",
    "run_tissue",
    "save_animation",
    "save_tissue_png",
]
