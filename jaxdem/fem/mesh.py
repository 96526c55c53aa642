"""Structured 8-node hexahedral meshes (pure numpy, float64) for the SHPB bars and sleeve.

A `HexMesh` holds node coordinates [m], the element connectivity in the standard hex8 order,
a material index per element, and named node / face / element sets. Every generator builds a
planar quad mesh of the cross-section and extrudes it along +z, so no Python loop ever runs over
elements or nodes. Node order of an element (natural coordinates xi, eta, zeta in [-1, 1]):

    0 (-1,-1,-1)  1 (+1,-1,-1)  2 (+1,+1,-1)  3 (-1,+1,-1)
    4 (-1,-1,+1)  5 (+1,-1,+1)  6 (+1,+1,+1)  7 (-1,+1,+1)

i.e. nodes 0-3 are the bottom face, counter-clockwise seen from the top, and 4-7 lie above
them (Hughes, The Finite Element Method, 1987, section 3.5). Quads in face sets are ordered so
that the right-hand rule gives the outward normal.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import numpy as np

__all__ = [
    "HexMesh", "HEX_NATURAL_COORDS", "HEX_FACES", "merge_meshes", "box_mesh", "cylinder_mesh",
    "cylinder_resolution", "cylinder_mesh_with_elements", "tube_mesh", "corner_jacobians",
    "element_volumes", "polygon_area_error",
]

#: Natural coordinates (xi, eta, zeta) of the 8 nodes, (8, 3).
HEX_NATURAL_COORDS = np.array(
    [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]],
    dtype=float,
)

#: The 6 faces of a hex8 as local node indices, each ordered for an outward right-hand normal:
#: zeta = -1, zeta = +1, eta = -1, xi = +1, eta = +1, xi = -1.
HEX_FACES = np.array(
    [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]], dtype=np.int32
)


def _shape_gradients(points: np.ndarray) -> np.ndarray:
    """d N_a / d(xi, eta, zeta) of the trilinear shape functions at `points` (G, 3) -> (G, 8, 3)."""
    p = np.asarray(points, float)[:, None, :]  # (G, 1, 3)
    c = HEX_NATURAL_COORDS[None]  # (1, 8, 3)
    f = 1.0 + p * c  # (G, 8, 3)
    d0 = c[..., 0] * f[..., 1] * f[..., 2]
    d1 = c[..., 1] * f[..., 0] * f[..., 2]
    d2 = c[..., 2] * f[..., 0] * f[..., 1]
    return np.stack([d0, d1, d2], axis=-1) / 8.0


_CORNER_DN = _shape_gradients(HEX_NATURAL_COORDS)  # (8 corners, 8 nodes, 3)
_CENTRE_DN = _shape_gradients(np.zeros((1, 3)))
_GAUSS2 = np.array([[i, j, k] for k in (-1, 1) for j in (-1, 1) for i in (-1, 1)], float) / math.sqrt(3.0)
_GAUSS_DN = _shape_gradients(_GAUSS2)


def corner_jacobians(nodes: np.ndarray, elements: np.ndarray) -> np.ndarray:
    """det(dx/dxi) at the 8 corners and the centre of every element, (Ne, 9) [m^3 / 8 per unit]."""
    xe = np.asarray(nodes, float)[np.asarray(elements)]  # (Ne, 8, 3)
    dn = np.concatenate([_CORNER_DN, _CENTRE_DN], axis=0)
    jac = np.einsum("eai,caj->ecij", xe, dn)
    return np.linalg.det(jac)


def element_volumes(nodes: np.ndarray, elements: np.ndarray) -> np.ndarray:
    """Exact volume of each trilinear hexahedron [m^3], (Ne,) (2x2x2 Gauss integrates det J exactly)."""
    xe = np.asarray(nodes, float)[np.asarray(elements)]
    jac = np.einsum("eai,gaj->egij", xe, _GAUSS_DN)
    return np.linalg.det(jac).sum(axis=1)


@dataclasses.dataclass(frozen=True, eq=False)
class HexMesh:
    """An unstructured mesh of 8-node hexahedra (numpy, float64; SI units).

    Attributes:
      nodes: Node coordinates [m], (Nn, 3) float64.
      elements: Connectivity, (Ne, 8) int32, standard hex8 order (module docstring); the
        Jacobian must be positive at every corner and at the centre (checked on construction).
      element_material: Material index of each element into an `FEMMaterial`, (Ne,) int32.
      node_sets: Named node index arrays (int32).
      face_sets: Named (F, 4) int32 quads, right-hand rule giving the outward normal.
      element_sets: Named element index arrays (int32); `merge_meshes` adds one per body.
    """

    nodes: np.ndarray
    elements: np.ndarray
    element_material: np.ndarray | None = None
    node_sets: dict = dataclasses.field(default_factory=dict)
    face_sets: dict = dataclasses.field(default_factory=dict)
    element_sets: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        nodes = np.asarray(self.nodes, dtype=np.float64)
        if nodes.ndim != 2 or nodes.shape[1] != 3:
            raise ValueError(f"HexMesh.nodes must have shape (Nn, 3) [m], got {nodes.shape}")
        if not np.all(np.isfinite(nodes)):
            raise ValueError("HexMesh.nodes must be finite [m]")
        elements = np.asarray(self.elements)
        if elements.ndim != 2 or elements.shape[1] != 8:
            raise ValueError(f"HexMesh.elements must have shape (Ne, 8), got {elements.shape}")
        if elements.size and (elements.min() < 0 or elements.max() >= nodes.shape[0]):
            raise ValueError(
                f"HexMesh.elements index range [{elements.min()}, {elements.max()}] outside the "
                f"{nodes.shape[0]} nodes")
        elements = elements.astype(np.int32)
        ne = elements.shape[0]
        mat = np.zeros(ne, np.int32) if self.element_material is None else np.asarray(self.element_material)
        if mat.shape == ():
            mat = np.full(ne, int(mat), np.int32)
        if mat.shape != (ne,) or (ne and mat.min() < 0):
            raise ValueError(f"HexMesh.element_material must be (Ne,) = ({ne},) non-negative ints, got {mat.shape}")
        object.__setattr__(self, "nodes", nodes)
        object.__setattr__(self, "elements", elements)
        object.__setattr__(self, "element_material", mat.astype(np.int32))
        object.__setattr__(self, "node_sets", {k: np.asarray(v, np.int32).reshape(-1) for k, v in self.node_sets.items()})
        fs = {}
        for k, v in self.face_sets.items():
            q = np.asarray(v, np.int32).reshape(-1, 4)
            if q.size and (q.min() < 0 or q.max() >= nodes.shape[0]):
                raise ValueError(f"HexMesh.face_sets['{k}'] has node indices outside the mesh")
            fs[k] = q
        object.__setattr__(self, "face_sets", fs)
        object.__setattr__(self, "element_sets", {k: np.asarray(v, np.int32).reshape(-1) for k, v in self.element_sets.items()})
        for k, v in self.node_sets.items():
            if v.size and (v.min() < 0 or v.max() >= nodes.shape[0]):
                raise ValueError(f"HexMesh.node_sets['{k}'] has node indices outside the mesh")
        if ne:
            det = corner_jacobians(nodes, elements)
            bad = np.nonzero(det.min(axis=1) <= 0.0)[0]
            if bad.size:
                raise ValueError(
                    f"HexMesh: {bad.size} element(s) with a non-positive Jacobian (first: element "
                    f"{bad[0]}, min det J = {det[bad[0]].min():.3e} m^3); check the hex8 node order")

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return int(self.nodes.shape[0])

    @property
    def n_elements(self) -> int:
        """Number of elements."""
        return int(self.elements.shape[0])

    def all_faces(self) -> np.ndarray:
        """Every element face, outward from its element, (6 Ne, 4) int32 (element-major)."""
        return self.elements[:, HEX_FACES].reshape(-1, 4)

    def boundary_faces(self) -> np.ndarray:
        """All exterior quads (faces used by exactly one element), outward, (F, 4) int32."""
        faces = self.all_faces()
        if faces.shape[0] == 0:
            return faces
        key = np.sort(faces, axis=1)
        _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        return faces[counts[inverse.reshape(-1)] == 1]

    def volumes(self) -> np.ndarray:
        """Exact element volumes [m^3], (Ne,)."""
        return element_volumes(self.nodes, self.elements)

    def replace(self, **changes) -> "HexMesh":
        """Copy with fields replaced (re-validated)."""
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------------------------------------
# Helpers


def _pos_int(name: str, v, minimum: int = 1) -> int:
    if int(v) != v or int(v) < minimum:
        raise ValueError(f"Mesh parameter '{name}' = {v} must be an integer >= {minimum}")
    return int(v)


def _pos_len(name: str, v) -> float:
    x = float(v)
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"Mesh parameter '{name}' = {v} [m] must be finite and > 0")
    return x


def _extrude(nodes2: np.ndarray, quads: np.ndarray, z: np.ndarray):
    """Extrude a CCW planar quad mesh along +z through the levels z (K+1,) -> nodes, hexes."""
    n2 = nodes2.shape[0]
    k = z.shape[0]
    nodes = np.concatenate(
        [np.broadcast_to(nodes2[None], (k, n2, 2)), np.broadcast_to(z[:, None, None], (k, n2, 1))], axis=2
    ).reshape(-1, 3)
    layer = np.arange(k - 1, dtype=np.int64)[:, None, None] * n2
    elements = np.concatenate([quads[None] + layer, quads[None] + layer + n2], axis=2).reshape(-1, 8)
    return nodes, elements.astype(np.int32)


def _signed_areas(nodes2, quads):
    p = nodes2[quads]
    x, y = p[..., 0], p[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)


def _sets_from_faces(faces: np.ndarray, nodes: np.ndarray, rules: Mapping[str, np.ndarray]):
    """Face sets by boolean masks over `faces`, and the node sets of their nodes."""
    face_sets = {name: faces[mask] for name, mask in rules.items()}
    node_sets = {name: np.unique(q.reshape(-1)).astype(np.int32) for name, q in face_sets.items()}
    return face_sets, node_sets


def _finish(nodes, elements, material, rules_fn) -> HexMesh:
    mesh = HexMesh(nodes, elements, np.full(elements.shape[0], int(material), np.int32))
    faces = mesh.boundary_faces()
    face_sets, node_sets = _sets_from_faces(faces, mesh.nodes, rules_fn(mesh.nodes[faces]))
    return HexMesh(mesh.nodes, mesh.elements, mesh.element_material, node_sets, face_sets)


# ----------------------------------------------------------------------------------------------
# Generators


def box_mesh(size: Sequence[float], n: Sequence[int], origin=(0.0, 0.0, 0.0), material: int = 0) -> HexMesh:
    """Regular box [origin, origin + size] of nx x ny x nz hexahedra.

    Args:
      size: (lx, ly, lz) [m].
      n: (nx, ny, nz) element counts.
      origin: Minimum corner [m].
      material: Material index of every element.

    Returns:
      HexMesh with face_sets and node_sets "xmin", "xmax", "ymin", "ymax", "zmin", "zmax".
    """
    lx, ly, lz = (_pos_len(f"size[{i}]", s) for i, s in enumerate(size))
    nx, ny, nz = (_pos_int(f"n[{i}]", v) for i, v in enumerate(n))
    o = np.asarray(origin, float).reshape(3)
    gx = o[0] + np.linspace(0.0, lx, nx + 1)
    gy = o[1] + np.linspace(0.0, ly, ny + 1)
    X, Y = np.meshgrid(gx, gy, indexing="xy")  # (ny+1, nx+1), node id j*(nx+1)+i
    nodes2 = np.stack([X.reshape(-1), Y.reshape(-1)], axis=1)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    i, j = i.reshape(-1), j.reshape(-1)
    w = nx + 1
    quads = np.stack([j * w + i, j * w + i + 1, (j + 1) * w + i + 1, (j + 1) * w + i], axis=1)
    nodes, elements = _extrude(nodes2, quads, o[2] + np.linspace(0.0, lz, nz + 1))
    lo, hi = o, o + np.array([lx, ly, lz])
    tol = 1e-9 * max(lx, ly, lz)

    def rules(fx):
        out = {}
        for ax, name in enumerate("xyz"):
            out[f"{name}min"] = np.all(np.abs(fx[..., ax] - lo[ax]) < tol, axis=1)
            out[f"{name}max"] = np.all(np.abs(fx[..., ax] - hi[ax]) < tol, axis=1)
        return out

    return _finish(nodes, elements, material, rules)


def polygon_area_error(n_sides: int) -> float:
    """Relative area deficit of a regular n-gon inscribed in a circle, 1 - n sin(2 pi/n)/(2 pi)."""
    return 1.0 - n_sides * math.sin(2.0 * math.pi / n_sides) / (2.0 * math.pi)


def _default_core_fraction(n_core: int, n_ring: int) -> float:
    # Core spacing 2a/n_core equal to the mean radial ring thickness (R - 1.2 a)/n_ring, the
    # 1.2 averaging the square's side (a) and corner (1.41 a) distances; clamped for shape.
    return float(np.clip(1.0 / (1.2 + 2.0 * n_ring / n_core), 0.25, 0.6))


def _ogrid_section(radius: float, n_core: int, n_ring: int, core_fraction: float):
    """O-grid (butterfly) quad mesh of a disc: a square core plus n_ring layers to the circle."""
    a = core_fraction * radius
    g = np.linspace(-a, a, n_core + 1)
    X, Y = np.meshgrid(g, g, indexing="xy")
    core = np.stack([X.reshape(-1), Y.reshape(-1)], axis=1)
    w = n_core + 1
    i, j = np.meshgrid(np.arange(n_core), np.arange(n_core), indexing="xy")
    i, j = i.reshape(-1), j.reshape(-1)
    core_quads = np.stack([j * w + i, j * w + i + 1, (j + 1) * w + i + 1, (j + 1) * w + i], axis=1)
    # Square boundary, counter-clockwise from the corner (a, -a): x = a, y = a, x = -a, y = -a.
    s = np.arange(n_core)
    bi = np.concatenate([np.full(n_core, n_core), n_core - s, np.zeros(n_core, int), s])
    bj = np.concatenate([s, np.full(n_core, n_core), n_core - s, np.zeros(n_core, int)])
    loop = bj * w + bi  # (4 n_core,) core node ids
    m = 4 * n_core
    theta = -0.25 * math.pi + 0.5 * math.pi * np.arange(m) / n_core  # equal angles on the circle
    sq = core[loop]
    circ = radius * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    wgt = (np.arange(1, n_ring + 1) / n_ring)[:, None, None]
    ring = ((1.0 - wgt) * sq[None] + wgt * circ[None]).reshape(-1, 2)  # layer-major
    nodes2 = np.concatenate([core, ring], axis=0)
    layers = np.concatenate([loop[None], core.shape[0] + np.arange(n_ring * m).reshape(n_ring, m)], axis=0)
    inner, outer = layers[:-1], layers[1:]
    quads = np.stack(
        [inner, outer, np.roll(outer, -1, axis=1), np.roll(inner, -1, axis=1)], axis=-1
    ).reshape(-1, 4)
    quads = np.concatenate([core_quads, quads], axis=0)
    return nodes2, quads


def cylinder_mesh(radius: float, length: float, n_core: int, n_ring: int, n_axial: int,
                  origin=(0.0, 0.0, 0.0), material: int = 0, core_fraction: float | None = None) -> HexMesh:
    """Solid cylinder along +z from `origin`, O-grid (butterfly) cross-section.

    The cross-section is a square core of n_core x n_core quads (half-width `core_fraction`
    * radius) and n_ring layers of 4 n_core quads blending linearly from the square to the circle
    (nodes at equal angles), so no element degenerates on the axis. Elements per layer:
    n_core^2 + 4 n_core n_ring; the circle is a regular 4 n_core-gon (area deficit
    `polygon_area_error(4 n_core)`: 0.84 % at n_core = 7, 0.64 % at 8).

    Args:
      radius: Bar radius [m]. length: Bar length [m].
      n_core, n_ring, n_axial: Resolutions (integers >= 1).
      origin: Centre of the end z = z0 [m].
      material: Material index. core_fraction: Core half-width / radius (default: equal core and
        ring sizes, clamped to [0.25, 0.6]).

    Returns:
      HexMesh with face_sets "end0" (z = z0), "end1" (z = z0 + length), "side", and node_sets of
      the same names.
    """
    radius = _pos_len("radius", radius)
    length = _pos_len("length", length)
    n_core = _pos_int("n_core", n_core)
    n_ring = _pos_int("n_ring", n_ring)
    n_axial = _pos_int("n_axial", n_axial)
    cf = _default_core_fraction(n_core, n_ring) if core_fraction is None else float(core_fraction)
    if not 0.05 <= cf <= 0.7:
        raise ValueError(f"Mesh parameter 'core_fraction' = {core_fraction} [-] must lie in [0.05, 0.7]")
    o = np.asarray(origin, float).reshape(3)
    nodes2, quads = _ogrid_section(radius, n_core, n_ring, cf)
    assert np.all(_signed_areas(nodes2, quads) > 0)
    nodes, elements = _extrude(nodes2 + o[:2], quads, o[2] + np.linspace(0.0, length, n_axial + 1))
    tol = 1e-9 * max(radius, length)

    def rules(fx):
        e0 = np.all(np.abs(fx[..., 2] - o[2]) < tol, axis=1)
        e1 = np.all(np.abs(fx[..., 2] - o[2] - length) < tol, axis=1)
        return {"end0": e0, "end1": e1, "side": ~(e0 | e1)}

    return _finish(nodes, elements, material, rules)


def cylinder_resolution(radius: float, length: float, target_elements: int, aspect: float = 1.0,
                        max_area_error: float = 0.01, max_core: int = 40) -> tuple[int, int, int]:
    """(n_core, n_ring, n_axial) of a `cylinder_mesh` with about `target_elements` elements.

    Among the resolutions whose polygonal section loses at most `max_area_error` of pi r^2
    (n_core >= 7 for 1 %), it minimises: relative count error + 0.02 |ln(ring thickness / core
    spacing)| + 0.02 |ln(axial size / (aspect * mean in-plane size))|. A long bar therefore gets
    the coarsest admissible section and the most axial layers (waves travel axially).
    """
    radius = _pos_len("radius", radius)
    length = _pos_len("length", length)
    target = _pos_int("target_elements", target_elements)
    best, best_cost = None, math.inf
    for nc in range(1, max_core + 1):
        if polygon_area_error(4 * nc) > max_area_error:
            continue
        for nr in range(1, 4 * max_core):
            q = nc * nc + 4 * nc * nr
            if q > target:
                break
            na = max(1, int(round(target / q)))
            cf = _default_core_fraction(nc, nr)
            core_h = 2 * cf * radius / nc
            ring_h = (radius - 1.2 * cf * radius) / nr
            plane_h = math.sqrt(math.pi * radius**2 / q)
            cost = (abs(q * na - target) / target + 0.02 * abs(math.log(ring_h / core_h))
                    + 0.02 * abs(math.log((length / na) / (aspect * plane_h))))
            if cost < best_cost:
                best, best_cost = (nc, nr, na), cost
    if best is None:
        raise ValueError(f"No cylinder resolution with <= {target} elements and area error <= {max_area_error}")
    return best


def cylinder_mesh_with_elements(radius: float, length: float, target_elements: int, origin=(0.0, 0.0, 0.0),
                                material: int = 0, aspect: float = 1.0, max_area_error: float = 0.01) -> HexMesh:
    """`cylinder_mesh` at the resolution `cylinder_resolution` picks for `target_elements`.

    The paper's bars have 13,447 elements each (19 mm diameter); an O-grid cannot hit that
    number exactly, e.g. a 1 m bar gets (7, 2, 128) = 13,440 elements.
    """
    nc, nr, na = cylinder_resolution(radius, length, target_elements, aspect, max_area_error)
    return cylinder_mesh(radius, length, nc, nr, na, origin=origin, material=material)


def tube_mesh(r_inner: float, r_outer: float, length: float, n_radial: int, n_circ: int, n_axial: int,
              origin=(0.0, 0.0, 0.0), material: int = 0) -> HexMesh:
    """Thick-walled tube along +z from `origin`: n_radial x n_circ x n_axial hexahedra.

    Nodes lie on the circles r_inner and r_outer (each a regular n_circ-gon). The paper's
    polyolefin sleeve has 46,080 elements, e.g. 2 x 96 x 240.

    Returns:
      HexMesh with face_sets "inner", "outer", "end0", "end1" and node_sets of the same names.
    """
    ri = _pos_len("r_inner", r_inner)
    ro = _pos_len("r_outer", r_outer)
    if ro <= ri:
        raise ValueError(f"Mesh parameter 'r_outer' = {r_outer} [m] must exceed r_inner = {r_inner} [m]")
    length = _pos_len("length", length)
    nr = _pos_int("n_radial", n_radial)
    nt = _pos_int("n_circ", n_circ, 3)
    na = _pos_int("n_axial", n_axial)
    o = np.asarray(origin, float).reshape(3)
    r = np.linspace(ri, ro, nr + 1)
    th = 2.0 * math.pi * np.arange(nt) / nt
    R, T = np.meshgrid(r, th, indexing="xy")  # (nt, nr+1), id = k (nr+1) + i
    nodes2 = np.stack([R.reshape(-1) * np.cos(T.reshape(-1)), R.reshape(-1) * np.sin(T.reshape(-1))], axis=1)
    i, k = np.meshgrid(np.arange(nr), np.arange(nt), indexing="xy")
    i, k = i.reshape(-1), k.reshape(-1)
    w = nr + 1
    k1 = (k + 1) % nt
    quads = np.stack([k * w + i, k * w + i + 1, k1 * w + i + 1, k1 * w + i], axis=1)
    assert np.all(_signed_areas(nodes2, quads) > 0)
    nodes, elements = _extrude(nodes2 + o[:2], quads, o[2] + np.linspace(0.0, length, na + 1))
    tol = 1e-9 * max(ro, length)
    rmid = 0.5 * (ri + ro)

    def rules(fx):
        e0 = np.all(np.abs(fx[..., 2] - o[2]) < tol, axis=1)
        e1 = np.all(np.abs(fx[..., 2] - o[2] - length) < tol, axis=1)
        rc = np.linalg.norm(fx[..., :2].mean(axis=1) - o[:2], axis=1)
        side = ~(e0 | e1)
        return {"inner": side & (rc < rmid), "outer": side & (rc > rmid), "end0": e0, "end1": e1}

    return _finish(nodes, elements, material, rules)


def merge_meshes(meshes: Mapping[str, HexMesh]) -> HexMesh:
    """Concatenate several meshes into one (bodies stay separate: no node merging).

    Node and element indices of each body are offset; its sets are renamed "name/setname". Each
    body also gets element_sets["name"] and node_sets["name/all"]. element_material is kept.
    """
    nodes, elements, mats = [], [], []
    node_sets, face_sets, element_sets = {}, {}, {}
    n_off = e_off = 0
    for name, m in meshes.items():
        if "/" in name:
            raise ValueError(f"merge_meshes: body name '{name}' must not contain '/'")
        nodes.append(m.nodes)
        elements.append(m.elements.astype(np.int64) + n_off)
        mats.append(m.element_material)
        for k, v in m.node_sets.items():
            node_sets[f"{name}/{k}"] = v + n_off
        for k, v in m.face_sets.items():
            face_sets[f"{name}/{k}"] = v + n_off
        for k, v in m.element_sets.items():
            element_sets[f"{name}/{k}"] = v + e_off
        node_sets[f"{name}/all"] = np.arange(n_off, n_off + m.n_nodes)
        element_sets[name] = np.arange(e_off, e_off + m.n_elements)
        n_off += m.n_nodes
        e_off += m.n_elements
    if n_off >= 2**31:
        raise ValueError("merge_meshes: more than 2^31 nodes")
    return HexMesh(
        np.concatenate(nodes, axis=0) if nodes else np.zeros((0, 3)),
        np.concatenate(elements, axis=0) if elements else np.zeros((0, 8), np.int32),
        np.concatenate(mats) if mats else np.zeros(0, np.int32),
        node_sets, face_sets, element_sets,
    )
