"""Explicit linear-elastic FEM: 8-node hexahedra for the SHPB bars and the confining sleeve.

`mesh` builds structured hex meshes in numpy (float64): `cylinder_mesh` (O-grid bars),
`tube_mesh` (sleeve), `box_mesh`, `merge_meshes`. `hex8` is the JAX solver: one-point
(uniform-strain) elements with Flanagan-Belytschko hourglass control, lumped mass and the
central-difference `fem_step` (`jaxdem.fem.hex8`: Flanagan & Belytschko 1981). SI units throughout.

Typical use::

    from jaxdem import fem
    bar = fem.cylinder_mesh(0.0095, 1.0, 7, 2, 128)
    model = fem.make_model(bar)
    mat = fem.named_material("steel")
    dt = 0.9 * fem.stable_time_step(model, mat)
    load = fem.face_nodal_forces(model, bar.face_sets["end0"], 100e6)  # 100 MPa pressure
    state = fem.make_fem_state(model)
    state = fem.fem_step(model, mat, state, amplitude * load, dt)
"""

from __future__ import annotations

from .hex8 import (
    HOURGLASS_VECTORS, MATERIAL_UNITS, FEMMaterial, FEMModel, FEMState, assemble_nodal, bar_wave_speed,
    dilatational_wave_speed, element_centroids, element_strain, element_stress, face_load_weights,
    face_nodal_forces, fem_step, hex_geometry, internal_force, kinetic_energy, make_fem_state,
    make_material, make_model, named_material, nodal_mass, node_positions, stable_time_step,
    strain_energy, surface_positions, surface_velocities, validate_material,
)
from .mesh import (
    HEX_FACES, HEX_NATURAL_COORDS, HexMesh, box_mesh, corner_jacobians, cylinder_mesh,
    cylinder_mesh_with_elements, cylinder_resolution, element_volumes, merge_meshes, polygon_area_error,
    tube_mesh,
)

__all__ = [
    "HOURGLASS_VECTORS", "MATERIAL_UNITS", "FEMMaterial", "FEMModel", "FEMState", "assemble_nodal",
    "bar_wave_speed", "dilatational_wave_speed", "element_centroids", "element_strain", "element_stress",
    "face_load_weights", "face_nodal_forces", "fem_step", "hex_geometry", "internal_force",
    "kinetic_energy", "make_fem_state", "make_material", "make_model", "named_material", "nodal_mass",
    "node_positions", "stable_time_step", "strain_energy", "surface_positions", "surface_velocities",
    "validate_material", "HEX_FACES", "HEX_NATURAL_COORDS", "HexMesh", "box_mesh", "corner_jacobians",
    "cylinder_mesh", "cylinder_mesh_with_elements", "cylinder_resolution", "element_volumes",
    "merge_meshes", "polygon_area_error", "tube_mesh",
]
