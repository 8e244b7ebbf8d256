"""The vertex-model tissue (MODEL.md section 5): mesh arrays, geometry, mechanics, topology."""

from .geometry import (CellShape, cell_areas, cell_centroids, cell_perimeters, cell_polygons,
                       cell_shape, edge_lengths, edge_vectors, neighbour_table)
from .mesh import BOUNDARIES, Mesh, grow_mesh, stripe
from .topology import TopologyReport, check_topology, expected_euler, validate_mesh

# Proliferation, the mechanics-only run and its pictures.
from .proliferation import Divisions, divide_cells, grow_reference_areas, proliferate
from .render import Frame, draw_tissue, frame_polygons, save_animation, save_tissue_png
from .run import TissueRun, TissueState, grow_state, init_state, run_chunk, run_tissue

__all__ = [
    "BOUNDARIES",
    "CellShape",
    "Mesh",
    "TopologyReport",
    "cell_areas",
    "cell_centroids",
    "cell_perimeters",
    "cell_polygons",
    "cell_shape",
    "check_topology",
    "edge_lengths",
    "edge_vectors",
    "expected_euler",
    "grow_mesh",
    "neighbour_table",
    "stripe",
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
