"""The vertex-model tissue (MODEL.md section 5): mesh arrays, geometry, mechanics, topology."""

from .geometry import (CellShape, cell_areas, cell_centroids, cell_perimeters, cell_polygons,
                       cell_shape, edge_lengths, edge_vectors, neighbour_table)
from .mesh import BOUNDARIES, Mesh, grow_mesh, stripe
from .topology import TopologyReport, check_topology, expected_euler, validate_mesh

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
]
