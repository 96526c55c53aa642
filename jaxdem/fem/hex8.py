"""Explicit linear-elastic 8-node hexahedra: one-point integration, hourglass control, lumped mass.

Small strain, isotropic linear elasticity. Every element uses the uniform-strain
("mean") gradient of Flanagan & Belytschko (1981), B_a = (1/V) int dN_a/dx dV, evaluated once
from the reference geometry: the one-point (reduced) quadrature of the hexahedron (Hughes, The
Finite Element Method, 1987, ch. 4) in the form that passes the patch test on distorted meshes
(for a parallelepiped it equals the centroid gradient). The four hourglass modes left without
stiffness by one-point integration are resisted by the Flanagan-Belytschko stabilisation vectors

    gamma_alpha,a = h_alpha,a - (sum_b h_alpha,b x_b) . B_a,

h_alpha = (xi eta, eta zeta, zeta xi, xi eta zeta) at the nodes, in the stiffness form written on
the total displacement (exact for linear small strain, so no history is stored):

    q_i,alpha = sum_a u_ia gamma_alpha,a,   f^hg_ia = k_e q_i,alpha gamma_alpha,a,
    k_e = hourglass (lambda + 2 mu) V |B|^2 / 8   [N/m],   |B|^2 = sum_ia B_ia^2.

(lambda + 2 mu) V |B|^2 is of the order of the largest element stiffness (cf. FB's maximum
eigenvalue estimate), so k_e scales like the element; for a cube of side h
the pure hourglass mode has omega^2 = 3 hourglass (2 c_d / h)^2, so hourglass < 1/3 keeps it
below the dilatational limit; the default 0.05 gives omega = 0.39 x 2 c_d / h.

Damping (`damping`, dimensionless, default 0) is stiffness-proportional (Rayleigh beta) with an
element time scale: both the stress and the hourglass forces act on u + beta_e v with
beta_e = damping * L_e / c_d, i.e. `damping` is about the fraction of critical damping of the
highest element mode (omega ~ 2 c_d / L_e); the fundamental modes of a long bar are barely
damped. The explicit central-difference update then needs dt <= (2/omega)(sqrt(1+z^2) - z),
which `stable_time_step` includes.

All per-element work is dense and branch-free over the element axis (8 per-local-node gathers,
fused multiply-adds); assembly is a scatter-add (`.at[].add`). Units SI. Materials,
displacements and velocities are traced arrays, so a new modulus never recompiles; geometry
(FEMModel) depends only on the reference mesh and is computed once in float64 on the host.

References:
  D. P. Flanagan, T. Belytschko, A uniform strain hexahedron and quadrilateral with orthogonal
    hourglass control, Int. J. Numer. Meth. Engng 17 (1981) 679-706.
  T. J. R. Hughes, The Finite Element Method: Linear Static and Dynamic Finite Element Analysis,
    Prentice-Hall 1987 (reduced integration, ch. 4; lumped mass, explicit stability and the
    element eigenvalue inequality, ch. 9).
  LS-DYNA Theory Manual (characteristic length V / A_max of a solid element).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from .mesh import HEX_FACES, HEX_NATURAL_COORDS, HexMesh, _GAUSS_DN

__all__ = [
    "FEMMaterial", "FEMModel", "FEMState", "MATERIAL_UNITS", "make_material", "named_material",
    "validate_material", "make_model", "make_fem_state", "internal_force", "nodal_mass", "fem_step",
    "stable_time_step", "face_load_weights", "face_nodal_forces", "element_strain", "element_stress",
    "strain_energy", "kinetic_energy", "node_positions", "surface_positions", "surface_velocities",
    "element_centroids", "assemble_nodal", "dilatational_wave_speed", "bar_wave_speed",
    "HOURGLASS_VECTORS",
]

#: Hourglass base vectors h_alpha at the 8 nodes (xi eta, eta zeta, zeta xi, xi eta zeta), (8, 4).
HOURGLASS_VECTORS = np.stack(
    [
        HEX_NATURAL_COORDS[:, 0] * HEX_NATURAL_COORDS[:, 1],
        HEX_NATURAL_COORDS[:, 1] * HEX_NATURAL_COORDS[:, 2],
        HEX_NATURAL_COORDS[:, 2] * HEX_NATURAL_COORDS[:, 0],
        HEX_NATURAL_COORDS[:, 0] * HEX_NATURAL_COORDS[:, 1] * HEX_NATURAL_COORDS[:, 2],
    ],
    axis=1,
)

MATERIAL_UNITS: dict[str, tuple[str, str]] = {
    "youngs_modulus": ("Pa", "Young's modulus E (steel 210e9, polyolefin 0.01e9; Table 1)"),
    "poisson_ratio": ("-", "Poisson ratio nu in (-1, 0.5) (steel 0.3, polyolefin 0.37)"),
    "density": ("kg/m^3", "mass density (steel 7800, polyolefin 1200)"),
    "hourglass": ("-", "Flanagan-Belytschko stiffness-form hourglass coefficient (default 0.05)"),
    "damping": ("-", "stiffness-proportional damping, fraction of critical at the element's top mode"),
}


# ----------------------------------------------------------------------------------------------
# Material


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FEMMaterial:
    """Isotropic linear-elastic materials, one entry per material index, all traced (n_mat,).

    Attributes:
      youngs_modulus: E [Pa].
      poisson_ratio: nu [-].
      density: rho [kg/m^3].
      hourglass: Flanagan-Belytschko stiffness-form coefficient [-] (module docstring).
      damping: Stiffness-proportional damping [-]: beta_e = damping L_e / c_d (module docstring).
    """

    youngs_modulus: jax.Array
    poisson_ratio: jax.Array
    density: jax.Array
    hourglass: jax.Array
    damping: jax.Array

    @property
    def n_materials(self) -> int:
        return int(self.youngs_modulus.shape[0])

    def replace(self, **changes: Any) -> "FEMMaterial":
        """Copy with fields replaced (names checked, values validated and cast to this dtype)."""
        unknown = sorted(set(changes) - set(MATERIAL_UNITS))
        if unknown:
            raise ValueError(f"Unknown FEM material field(s) {unknown}; known: {sorted(MATERIAL_UNITS)}")
        dtype = self.youngs_modulus.dtype
        n = self.n_materials
        cast = {}
        for k, v in changes.items():
            if isinstance(v, jax.core.Tracer):
                cast[k] = jnp.broadcast_to(jnp.asarray(v, dtype), (n,))
            else:
                cast[k] = jnp.asarray(np.broadcast_to(np.asarray(v, float), (n,)), dtype)
        out = dataclasses.replace(self, **cast)
        if not any(isinstance(v, jax.core.Tracer) for v in changes.values()):
            validate_material(out)
        return out

    def lame(self):
        """(lambda, mu) [Pa] per material."""
        return _lame(self.youngs_modulus, self.poisson_ratio)


def _lame(E, nu):
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    mu = E / (2.0 * (1.0 + nu))
    return lam, mu


def dilatational_wave_speed(youngs_modulus, poisson_ratio, density):
    """c_d = sqrt(E (1 - nu) / (rho (1 + nu) (1 - 2 nu))) [m/s] (P-wave speed)."""
    E, nu, rho = youngs_modulus, poisson_ratio, density
    return (E * (1.0 - nu) / (rho * (1.0 + nu) * (1.0 - 2.0 * nu))) ** 0.5


def bar_wave_speed(youngs_modulus, density):
    """c_0 = sqrt(E / rho) [m/s], the long-wavelength bar velocity (steel: 5189 m/s)."""
    return (youngs_modulus / density) ** 0.5


def validate_material(values: "FEMMaterial | Mapping[str, Any]") -> None:
    """Check bounds eagerly; raise ValueError naming the field (and index), the value and the unit."""
    if isinstance(values, FEMMaterial):
        values = {f.name: getattr(values, f.name) for f in dataclasses.fields(values)}

    def fail(name, idx, v, rule):
        unit = MATERIAL_UNITS[name][0]
        where = f"{name}[{idx}]" if idx is not None else name
        raise ValueError(f"FEM material field '{where}' = {v} [{unit}] is invalid: {rule}")

    for name, val in values.items():
        arr = np.atleast_1d(np.asarray(val, dtype=float))
        multi = np.asarray(val).ndim > 0 and arr.size > 1
        for i, x in enumerate(arr.reshape(-1)):
            idx = i if multi else None
            if not math.isfinite(x):
                fail(name, idx, x, "must be finite")
            if name in ("youngs_modulus", "density") and x <= 0:
                fail(name, idx, x, "must be > 0")
            if name == "poisson_ratio" and not (-1.0 < x < 0.5):
                fail(name, idx, x, "must lie in (-1, 0.5); at 0.5 the bulk modulus is infinite")
            if name == "hourglass" and not (0.0 <= x <= 1.0):
                fail(name, idx, x, "must lie in [0, 1] (values above 1/3 lower the stable time step)")
            if name == "damping" and not (0.0 <= x <= 1.0):
                fail(name, idx, x, "must lie in [0, 1]")


def make_material(youngs_modulus, poisson_ratio, density, hourglass=0.05, damping=0.0,
                  dtype: Any = jnp.float32) -> FEMMaterial:
    """Build a validated `FEMMaterial`; scalars or (n_materials,) sequences, broadcast together.

    Args:
      youngs_modulus: E [Pa]. poisson_ratio: nu [-]. density: rho [kg/m^3].
      hourglass: Flanagan-Belytschko coefficient [-] (default 0.05).
      damping: Stiffness-proportional damping [-] (default 0, undamped waves).
      dtype: Floating dtype (float64 needs `jax_enable_x64`).
    """
    raw = dict(youngs_modulus=youngs_modulus, poisson_ratio=poisson_ratio, density=density,
               hourglass=hourglass, damping=damping)
    arrs = {}
    for k, v in raw.items():
        a = np.asarray(v, dtype=float)
        if a.ndim > 1:
            raise ValueError(f"FEM material field '{k}' must be a scalar or 1-D, got shape {a.shape}")
        arrs[k] = a
    try:
        shape = np.broadcast_shapes(*(np.atleast_1d(a).shape for a in arrs.values()))
    except ValueError as err:
        raise ValueError(f"FEM material fields have incompatible lengths: "
                         f"{ {k: a.shape for k, a in arrs.items()} }") from err
    validate_material(arrs)
    return FEMMaterial(**{k: jnp.asarray(np.broadcast_to(np.atleast_1d(a), shape), dtype) for k, a in arrs.items()})


def named_material(*names: str, hourglass=0.05, damping=0.0, dtype: Any = jnp.float32) -> FEMMaterial:
    """`FEMMaterial` from `jaxdem.params.MATERIALS` (Table 1), e.g. named_material("steel", "polyolefin")."""
    from ..params import MATERIALS

    unknown = [n for n in names if n not in MATERIALS]
    if unknown or not names:
        raise ValueError(f"Unknown material name(s) {unknown}; known: {sorted(MATERIALS)}")
    mats = [MATERIALS[n] for n in names]
    return make_material([m.youngs_modulus for m in mats], [m.poisson_ratio for m in mats],
                         [m.density for m in mats], hourglass=hourglass, damping=damping, dtype=dtype)


# ----------------------------------------------------------------------------------------------
# Model (reference geometry) and state


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FEMModel:
    """Reference mesh and its precomputed one-point element data (all arrays; SI units).

    Attributes:
      X: Reference node coordinates [m], (Nn, 3).
      elements: Connectivity, (Ne, 8) int32 (hex8 order, see `jaxdem.fem.mesh`).
      element_material: Material index per element, (Ne,) int32.
      fixed: Fixed degrees of freedom, (Nn, 3) bool (held at zero velocity).
      volume: Element volume V [m^3], (Ne,) (exact for the trilinear element).
      op: Element operator P = [B | gamma], (Ne, 8, 7): the uniform-strain gradient
        B_ai = (1/V) int dN_a/dx_i dV [1/m] (`bgrad`) and the Flanagan-Belytschko hourglass
        vectors gamma [-] (`gamma`).
      hg_geom: V |B|^2 / 8 [m], (Ne,); hourglass stiffness k_e = hourglass (lambda+2mu) hg_geom.
      char_length: LS-DYNA characteristic length V / (largest face area) [m], (Ne,).
    """

    X: jax.Array
    elements: jax.Array
    element_material: jax.Array
    fixed: jax.Array
    volume: jax.Array
    op: jax.Array
    hg_geom: jax.Array
    char_length: jax.Array

    @property
    def bgrad(self) -> jax.Array:
        """Uniform-strain gradient B [1/m], (Ne, 8, 3)."""
        return self.op[..., :3]

    @property
    def gamma(self) -> jax.Array:
        """Hourglass stabilisation vectors [-], (Ne, 8, 4)."""
        return self.op[..., 3:]

    @property
    def n_nodes(self) -> int:
        return int(self.X.shape[0])

    @property
    def n_elements(self) -> int:
        return int(self.elements.shape[0])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FEMState:
    """Nodal state. displacement u [m] (Nn, 3); velocity v [m/s] (Nn, 3), at the half step."""

    displacement: jax.Array
    velocity: jax.Array


def hex_geometry(xe: np.ndarray) -> dict[str, np.ndarray]:
    """Host (float64) element data from node coordinates xe (Ne, 8, 3) [m].

    Returns volume (Ne,), bgrad (Ne, 8, 3), gamma (Ne, 8, 4), hg_geom (Ne,), char_length (Ne,),
    min_edge (Ne,). b_a = int dN_a/dx dV = sum_g adj(J_g)^T dN_a/dxi(g) over the 2x2x2 Gauss
    points is exact (its integrand is at most cubic in each natural coordinate), and
    V = sum_g det J_g likewise, so sum_a b_a x_a^T = V I holds to rounding.
    """
    xe = np.asarray(xe, dtype=np.float64)
    ne = xe.shape[0]
    b = np.zeros((ne, 8, 3))
    vol = np.zeros(ne)
    for g in range(_GAUSS_DN.shape[0]):  # 8 quadrature points, not a loop over elements
        dn = _GAUSS_DN[g]  # (8, 3)
        c = np.einsum("eai,aj->eji", xe, dn)  # columns dx/dxi_j as rows: (Ne, 3 (j), 3 (i))
        r0 = np.cross(c[:, 1], c[:, 2])
        r1 = np.cross(c[:, 2], c[:, 0])
        r2 = np.cross(c[:, 0], c[:, 1])
        vol += np.einsum("ei,ei->e", c[:, 0], r0)
        adj = np.stack([r0, r1, r2], axis=1)  # rows of det(J) J^-1
        b += np.einsum("aj,eji->eai", dn, adj)
    bgrad = b / vol[:, None, None]
    hx = np.einsum("ak,eai->eki", HOURGLASS_VECTORS, xe)  # (Ne, 4, 3)
    gamma = HOURGLASS_VECTORS[None] - np.einsum("eki,eai->eak", hx, bgrad)
    hg_geom = vol * np.sum(bgrad * bgrad, axis=(1, 2)) / 8.0
    xf = xe[:, HEX_FACES]  # (Ne, 6, 4, 3)
    area = 0.5 * np.linalg.norm(np.cross(xf[:, :, 2] - xf[:, :, 0], xf[:, :, 3] - xf[:, :, 1]), axis=-1)
    char_length = vol / area.max(axis=1)
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                      [0, 4], [1, 5], [2, 6], [3, 7]])
    min_edge = np.linalg.norm(xe[:, edges[:, 1]] - xe[:, edges[:, 0]], axis=-1).min(axis=1)
    return dict(volume=vol, bgrad=bgrad, gamma=gamma, hg_geom=hg_geom, char_length=char_length, min_edge=min_edge)


def _dof_mask(spec, name) -> np.ndarray:
    if isinstance(spec, str):
        bad = set(spec) - set("xyz")
        if bad or not spec:
            raise ValueError(f"fixed_nodes[{name!r}] dofs '{spec}' must be a non-empty subset of 'xyz'")
        return np.array([c in spec for c in "xyz"])
    m = np.asarray(spec, dtype=bool).reshape(-1)
    if m.shape != (3,):
        raise ValueError(f"fixed_nodes[{name!r}] dofs must be 'xyz'-letters or 3 booleans, got {spec}")
    return m


def make_model(mesh: HexMesh, fixed_nodes=None, dtype: Any = jnp.float32) -> FEMModel:
    """Precompute the element data of `mesh` and the fixed dofs.

    Args:
      mesh: A `HexMesh`.
      fixed_nodes: None; a (Nn, 3) boolean array; an array of node indices (all 3 dofs fixed);
        a dict {node-set name or tuple of node indices: dofs}, dofs being a subset of "xyz" or 3
        bools, e.g. {"end0": "z", (0,): "xyz"}; or a list of such (key, dofs) pairs (keys may then
        be index arrays).
      dtype: Floating dtype of the geometry (float64 needs `jax_enable_x64`).
    """
    if not isinstance(mesh, HexMesh):
        raise TypeError(f"make_model expects a HexMesh, got {type(mesh).__name__}")
    nn = mesh.n_nodes
    used = np.zeros(nn, bool)
    used[mesh.elements.reshape(-1)] = True
    if not used.all():
        raise ValueError(f"make_model: node {int(np.argmin(used))} belongs to no element (zero mass)")
    fixed = np.zeros((nn, 3), bool)
    if fixed_nodes is None:
        pass
    elif isinstance(fixed_nodes, Mapping) or (
            isinstance(fixed_nodes, (list, tuple)) and fixed_nodes and all(
                isinstance(p, tuple) and len(p) == 2 and (isinstance(p[1], str) or np.size(p[1]) == 3)
                for p in fixed_nodes)):
        pairs = fixed_nodes.items() if isinstance(fixed_nodes, Mapping) else fixed_nodes
        for key, dofs in pairs:
            if isinstance(key, str):
                if key not in mesh.node_sets:
                    raise ValueError(f"fixed_nodes: unknown node set '{key}'; known: {sorted(mesh.node_sets)}")
                idx = mesh.node_sets[key]
            else:
                idx = np.asarray(key, np.int64).reshape(-1)
            if idx.size and (idx.min() < 0 or idx.max() >= nn):
                raise ValueError(f"fixed_nodes[{key!r}]: node index outside [0, {nn})")
            fixed[idx] |= _dof_mask(dofs, key)[None]
    else:
        arr = np.asarray(fixed_nodes)
        if arr.dtype == bool:
            if arr.shape != (nn, 3):
                raise ValueError(f"fixed_nodes boolean mask must have shape ({nn}, 3), got {arr.shape}")
            fixed = arr.copy()
        else:
            idx = arr.astype(np.int64).reshape(-1)
            if idx.size and (idx.min() < 0 or idx.max() >= nn):
                raise ValueError(f"fixed_nodes: node index outside [0, {nn})")
            fixed[idx] = True
    geo = hex_geometry(mesh.nodes[mesh.elements])
    f = lambda a: jnp.asarray(a, dtype)
    return FEMModel(
        X=f(mesh.nodes), elements=jnp.asarray(mesh.elements, jnp.int32),
        element_material=jnp.asarray(mesh.element_material, jnp.int32), fixed=jnp.asarray(fixed),
        volume=f(geo["volume"]), op=f(np.concatenate([geo["bgrad"], geo["gamma"]], axis=2)),
        hg_geom=f(geo["hg_geom"]), char_length=f(geo["char_length"]),
    )


def make_fem_state(model: FEMModel, displacement=None, velocity=None) -> FEMState:
    """FEMState at rest (zeros) or with the given displacement [m] / velocity [m/s], (Nn, 3)."""
    z = jnp.zeros_like(model.X)
    u = z if displacement is None else jnp.asarray(displacement, model.X.dtype).reshape(z.shape)
    v = z if velocity is None else jnp.asarray(velocity, model.X.dtype).reshape(z.shape)
    return FEMState(displacement=u, velocity=v)


# ----------------------------------------------------------------------------------------------
# Element physics


def assemble_nodal(n_nodes: int, indices, values):
    """Scatter-add `values` (..., k[, 3]) into n_nodes rows at `indices` (..., k) -> (Nn[, 3])."""
    idx = jnp.reshape(indices, (-1,))
    vals = jnp.reshape(values, (idx.shape[0],) + tuple(jnp.shape(values)[jnp.ndim(indices):]))
    return jnp.zeros((n_nodes,) + vals.shape[1:], vals.dtype).at[idx].add(vals)


def _element_props(model: FEMModel, material: FEMMaterial):
    mid = model.element_material
    E = material.youngs_modulus[mid]
    nu = material.poisson_ratio[mid]
    lam, mu = _lame(E, nu)
    return lam, mu, material.density[mid], material.hourglass[mid], material.damping[mid]


def _gradients(model: FEMModel, displacement, velocity=None, beta=None):
    """R_ic = sum_a w_ai P_ac (Ne, 3, 7): displacement gradient (c < 3) and hourglass q (c >= 3).

    w = u (+ beta v). Written as 8 per-local-node gathers and fused multiply-adds (no batched
    tiny matmuls, which XLA runs slowly); the loop is over the 8 element nodes, not the mesh.
    """
    el, P = model.elements, model.op
    if velocity is not None:  # one gather of (u, v) per local node
        uv = jnp.concatenate([displacement, velocity], axis=1)
    R = None
    for a in range(8):
        if velocity is None:
            w = displacement[el[:, a]]
        else:
            g = uv[el[:, a]]
            w = g[:, :3] + beta[:, None] * g[:, 3:]
        term = w[:, :, None] * P[:, a, None, :]
        R = term if R is None else R + term
    return R


def _sym(h):
    return 0.5 * (h + jnp.swapaxes(h, -1, -2))


def element_strain(model: FEMModel, displacement) -> jax.Array:
    """Uniform (centroid) small strain of each element, eps = sym(sum_a u_a B_a^T) [-], (Ne, 3, 3)."""
    el, B = model.elements, model.bgrad
    h = None
    for a in range(8):
        term = displacement[el[:, a]][:, :, None] * B[:, a, None, :]
        h = term if h is None else h + term
    return _sym(h)


def _stress(lam, mu, eps):
    tr = eps[:, 0, 0] + eps[:, 1, 1] + eps[:, 2, 2]
    eye = jnp.eye(3, dtype=eps.dtype)
    return lam[:, None, None] * tr[:, None, None] * eye + 2.0 * mu[:, None, None] * eps


def element_stress(model: FEMModel, material: FEMMaterial, displacement) -> jax.Array:
    """Cauchy stress sigma = lambda tr(eps) I + 2 mu eps [Pa] per element, (Ne, 3, 3) (tension > 0)."""
    lam, mu, *_ = _element_props(model, material)
    return _stress(lam, mu, element_strain(model, displacement))


def _element_forces(model, lam, mu, kappa, R):
    """Element nodal forces f_ai = sum_c S_ic P_ac, S = [V sigma | k_e q], (Ne, 8, 3)."""
    eps = _sym(R[:, :, :3])
    k = kappa * (lam + 2.0 * mu) * model.hg_geom
    S = jnp.concatenate([model.volume[:, None, None] * _stress(lam, mu, eps), k[:, None, None] * R[:, :, 3:]], axis=2)
    P = model.op
    return jnp.stack([jnp.sum(S * P[:, a, None, :], axis=-1) for a in range(8)], axis=1)


def internal_force(model: FEMModel, material: FEMMaterial, displacement, velocity=None) -> jax.Array:
    """Internal nodal forces f_int [N], (Nn, 3), with f_int = K u (+ damping K_beta v).

    Small-strain linear elasticity with one-point (uniform-strain) integration plus
    Flanagan-Belytschko stiffness-form hourglass forces (module docstring), assembled by
    scatter-add. `velocity` [m/s] enters only through the `damping` field (None: no damping).
    The equation of motion is m a = f_ext - f_int.
    """
    lam, mu, rho, kappa, damp = _element_props(model, material)
    beta = None
    if velocity is not None:
        c_d = jnp.sqrt((lam + 2.0 * mu) / rho)
        beta = damp * model.char_length / c_d  # [s]
    R = _gradients(model, displacement, velocity, beta)
    fe = _element_forces(model, lam, mu, kappa, R)
    return assemble_nodal(model.n_nodes, model.elements, fe)


def strain_energy(model: FEMModel, material: FEMMaterial, displacement) -> jax.Array:
    """Elastic + hourglass strain energy [J] (= u . f_int(u) / 2)."""
    lam, mu, _, kappa, _ = _element_props(model, material)
    R = _gradients(model, displacement)
    eps = _sym(R[:, :, :3])
    q = R[:, :, 3:]
    k = kappa * (lam + 2.0 * mu) * model.hg_geom
    tr = eps[:, 0, 0] + eps[:, 1, 1] + eps[:, 2, 2]
    w_el = 0.5 * lam * tr**2 + mu * jnp.sum(eps * eps, axis=(1, 2))
    return jnp.sum(model.volume * w_el) + 0.5 * jnp.sum(k * jnp.sum(q * q, axis=(1, 2)))


def nodal_mass(model: FEMModel, material: FEMMaterial) -> jax.Array:
    """Lumped (row-sum) nodal masses [kg], (Nn,): each element gives rho V / 8 to each node."""
    rho = material.density[model.element_material]
    me = jnp.broadcast_to((rho * model.volume / 8.0)[:, None], model.elements.shape)
    return assemble_nodal(model.n_nodes, model.elements, me)


def kinetic_energy(model: FEMModel, material: FEMMaterial, velocity, mass=None) -> jax.Array:
    """Kinetic energy sum m v^2 / 2 [J] with the lumped masses."""
    m = nodal_mass(model, material) if mass is None else mass
    return 0.5 * jnp.sum(m[:, None] * velocity * velocity)


def fem_step(model: FEMModel, material: FEMMaterial, state: FEMState, external_force, dt,
             mass=None) -> FEMState:
    """One explicit central-difference (leapfrog) step, the same form as the DEM integrator.

    v_{n+1/2} = v_{n-1/2} + dt (f_ext - f_int(u_n, v_{n-1/2})) / m;  u_{n+1} = u_n + dt v_{n+1/2},
    with fixed dofs held at zero velocity (their displacement stays as it is).

    Args:
      model, material, state: see `make_model`, `make_material`, `make_fem_state`.
      external_force: Nodal forces [N], (Nn, 3), or None for zero.
      dt: Time step [s] (see `stable_time_step`).
      mass: Optional precomputed `nodal_mass` [kg] (saves one scatter per step).
    """
    m = nodal_mass(model, material) if mass is None else mass
    f = -internal_force(model, material, state.displacement, state.velocity)
    if external_force is not None:
        f = f + external_force
    inv_m = jnp.where(m > 0, 1.0 / jnp.where(m > 0, m, 1.0), 0.0)
    v = state.velocity + dt * f * inv_m[:, None]
    v = jnp.where(model.fixed, jnp.zeros_like(v), v)
    return FEMState(displacement=state.displacement + dt * v, velocity=v)


def stable_time_step(model: FEMModel, material: FEMMaterial, method: str = "lsdyna") -> float:
    """Critical explicit time step [s] on the host (apply a safety factor, e.g. 0.9, yourself).

    Methods:
      "lsdyna" (default): min_e L_e / c_d,e with L_e = V / (largest face area) (LS-DYNA's
        characteristic length of a solid) and c_d = sqrt(E (1-nu) / (rho (1+nu)(1-2nu))). This
        is the wave-transit estimate, not a bound. Measured against the exact largest
        eigenvalue: an isolated free cube is stable up to 0.73 of it (nu = 0.3) and 0.68
        (nu = 0.37); a 1 x 1 x 10 bar 0.81; a 2 x 2 x 20 bar and a 4^3 box 0.92-0.97; the O-grid cylinder 1.35,
        the tube 1.05. A safety factor of 0.9 is fine for meshes with >= 2 elements across; use "eigen" otherwise.
      "edge": the same with L_e = the shortest edge.
      "eigen": a rigorous bound, 2 / max_e omega_e from the element eigenvalue inequality
        (Irons; Hughes 1987, explicit stability): omega_e^2 <= (lambda_max(V B^T D B) +
        k_e lambda_max(Gamma^T Gamma)) / (rho V / 8), eigenvalues per element on the host.
    With damping > 0 each element's limit is multiplied by sqrt(1 + z^2) - z, z = beta_e omega_e / 2.
    """
    E = np.asarray(material.youngs_modulus, float)
    nu = np.asarray(material.poisson_ratio, float)
    rho = np.asarray(material.density, float)
    kap = np.asarray(material.hourglass, float)
    damp = np.asarray(material.damping, float)
    mid = np.asarray(model.element_material)
    E, nu, rho, kap, damp = E[mid], nu[mid], rho[mid], kap[mid], damp[mid]
    lam, mu = _lame(E, nu)
    cd = np.sqrt((lam + 2 * mu) / rho)
    L = np.asarray(model.char_length, float)
    beta = damp * L / cd
    if method in ("lsdyna", "edge"):
        if method == "edge":
            xe = np.asarray(model.X, float)[np.asarray(model.elements)]
            L = hex_geometry(xe)["min_edge"]
        omega = 2.0 * cd / L
    elif method == "eigen":
        omega = _element_omega_max(model, lam, mu, rho, kap)
    else:
        raise ValueError(f"stable_time_step: unknown method '{method}' (lsdyna, edge, eigen)")
    z = 0.5 * beta * omega
    dt = 2.0 / omega * (np.sqrt(1.0 + z * z) - z)
    return float(dt.min())


def _element_omega_max(model, lam, mu, rho, kap):
    bg = np.asarray(model.bgrad, float)
    V = np.asarray(model.volume, float)
    gm = np.asarray(model.gamma, float)
    ne = bg.shape[0]
    # Voigt strain-displacement matrix (Ne, 6, 24), engineering shears (yz, xz, xy).
    B = np.zeros((ne, 6, 8, 3))
    B[:, 0, :, 0] = bg[..., 0]
    B[:, 1, :, 1] = bg[..., 1]
    B[:, 2, :, 2] = bg[..., 2]
    B[:, 3, :, 1] = bg[..., 2]; B[:, 3, :, 2] = bg[..., 1]
    B[:, 4, :, 0] = bg[..., 2]; B[:, 4, :, 2] = bg[..., 0]
    B[:, 5, :, 0] = bg[..., 1]; B[:, 5, :, 1] = bg[..., 0]
    B = B.reshape(ne, 6, 24)
    D = np.zeros((ne, 6, 6))
    D[:, :3, :3] = lam[:, None, None]
    D[:, [0, 1, 2], [0, 1, 2]] += 2 * mu[:, None]
    D[:, [3, 4, 5], [3, 4, 5]] = mu[:, None]
    # Non-zero spectrum of V B^T D B equals that of V D^1/2 (B B^T) D^1/2.
    w, Q = np.linalg.eigh(D)
    Dh = np.einsum("eij,ej,ekj->eik", Q, np.sqrt(np.maximum(w, 0.0)), Q)
    BB = np.einsum("eik,ejk->eij", B, B)
    lam_u = np.linalg.eigvalsh(V[:, None, None] * Dh @ BB @ Dh)[:, -1]
    k = kap * (lam + 2 * mu) * np.asarray(model.hg_geom, float)
    lam_h = k * np.linalg.eigvalsh(np.einsum("eak,eal->ekl", gm, gm))[:, -1]
    return np.sqrt((lam_u + lam_h) / (rho * V / 8.0))


# ----------------------------------------------------------------------------------------------
# Surfaces and loads

_QUAD_NAT = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
_G2 = np.array([[s, t] for t in (-1, 1) for s in (-1, 1)], float) / math.sqrt(3.0)
_QN = (1 + _G2[:, None, 0] * _QUAD_NAT[None, :, 0]) * (1 + _G2[:, None, 1] * _QUAD_NAT[None, :, 1]) / 4  # (4g, 4a)
_QDS = _QUAD_NAT[None, :, 0] * (1 + _G2[:, None, 1] * _QUAD_NAT[None, :, 1]) / 4
_QDT = _QUAD_NAT[None, :, 1] * (1 + _G2[:, None, 0] * _QUAD_NAT[None, :, 0]) / 4


def face_load_weights(nodes, quads):
    """Consistent load weights of bilinear quads (2x2 Gauss).

    Args:
      nodes: Node coordinates [m], (Nn, 3) (reference or current).
      quads: (F, 4) node indices, right-hand outward.

    Returns:
      s: int N_a dA [m^2], (F, 4) (= area / 4 for a parallelogram; exact for planar parallelograms,
         Gauss-accurate otherwise).
      w: int N_a n dA [m^2], (F, 4, 3), outward vector-area weights (exact for any bilinear quad).
    """
    x = jnp.asarray(nodes)[jnp.asarray(quads)]  # (F, 4, 3)
    xs = jnp.einsum("ga,fai->fgi", jnp.asarray(_QDS, x.dtype), x)
    xt = jnp.einsum("ga,fai->fgi", jnp.asarray(_QDT, x.dtype), x)
    nda = jnp.cross(xs, xt)  # (F, 4g, 3), |.| = dA per unit (s, t) area
    qn = jnp.asarray(_QN, x.dtype)
    w = jnp.einsum("ga,fgi->fai", qn, nda)
    s = jnp.einsum("ga,fg->fa", qn, jnp.linalg.norm(nda, axis=-1))
    return s, w


def face_nodal_forces(model_or_nodes, quads, traction) -> jax.Array:
    """Nodal forces [N], (Nn, 3), of a uniform load on quads, f_a = int N_a t dA (consistent).

    Args:
      model_or_nodes: An `FEMModel` (reference geometry X), a `HexMesh`, or node coordinates
        (Nn, 3) [m] (pass X + u for the current geometry, small strain makes them equivalent).
      quads: (F, 4) node indices, right-hand outward (e.g. `mesh.face_sets["end0"]`).
      traction: Traction vector [Pa], (3,), the same on every quad; or (F, 3) per quad; or a
        scalar pressure p [Pa] acting against the outward normal, t = -p n (compression of the
        face for p > 0). Traced: multiply by a time-varying amplitude freely (the result is linear).
    """
    if isinstance(model_or_nodes, FEMModel):
        nodes = model_or_nodes.X
    elif isinstance(model_or_nodes, HexMesh):
        nodes = jnp.asarray(model_or_nodes.nodes)
    else:
        nodes = jnp.asarray(model_or_nodes)
    s, w = face_load_weights(nodes, quads)
    t = jnp.asarray(traction, nodes.dtype)
    if t.ndim == 0:
        fa = -t * w
    elif t.shape == (3,):
        fa = s[..., None] * t
    elif t.ndim == 2 and t.shape == (s.shape[0], 3):
        fa = s[..., None] * t[:, None, :]
    else:
        raise ValueError(f"face_nodal_forces: traction must be a scalar pressure, (3,) or (F, 3) [Pa]; got {t.shape}")
    return assemble_nodal(nodes.shape[0], jnp.asarray(quads), fa)


def node_positions(model: FEMModel, state: FEMState) -> jax.Array:
    """Current node positions X + u [m], (Nn, 3)."""
    return model.X + state.displacement


def surface_positions(model: FEMModel, state: FEMState, quads) -> jax.Array:
    """Current corner positions of quads [m], (F, 4, 3)."""
    return node_positions(model, state)[jnp.asarray(quads)]


def surface_velocities(state: FEMState, quads) -> jax.Array:
    """Corner velocities of quads [m/s], (F, 4, 3)."""
    return state.velocity[jnp.asarray(quads)]


def element_centroids(model: FEMModel) -> jax.Array:
    """Mean of each element's reference node coordinates [m], (Ne, 3)."""
    return jnp.mean(model.X[model.elements], axis=1)
