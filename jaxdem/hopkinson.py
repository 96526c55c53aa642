"""The split Hopkinson pressure bar apparatus: two steel bars and a polyolefin sleeve as FEM
hexahedra, strain gauges and bar-face probes recorded every step (Flores-Johnson et al. 2016,
section 4.3; docs/physics.md §6-8). The specimen and the test sequence are in
`jaxdem.scenarios.shpb`; the wave analysis in `jaxdem.shpb_analysis`.

Geometry (bar axis z): incident bar z in [-L_I, 0], specimen z in [0, L_s], transmitted bar z in
[L_s, L_s + L_T], sleeve r in [R, R + t] over z in [-overlap, L_s + overlap].
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["STEEL", "POLYOLEFIN", "PROBE_NAMES", "Probes", "build_fem", "gauge_data", "record", "deformed_png"]

STEEL, POLYOLEFIN = 0, 1


def build_fem(sv, dtype):
    """Meshes of the two bars and the sleeve, merged; returns (mesh, contact quads by surface, info).

    `sv`: the scenario's fields (specimen_diameter, specimen_length, bar lengths and elements, tube
    thickness, overlap and elements; lengths in m)."""
    from . import fem

    R = 0.5 * sv["specimen_diameter"]
    L = sv["specimen_length"]
    LI, LT = sv["incident_bar_length"], sv["transmitted_bar_length"]
    ov = sv["tube_overlap"]
    inc = fem.cylinder_mesh_with_elements(R, LI, sv["bar_elements"], origin=(0, 0, -LI), material=STEEL)
    tra = fem.cylinder_mesh_with_elements(R, LT, sv["bar_elements"], origin=(0, 0, L), material=STEEL)
    tube = fem.tube_mesh(R, R + sv["tube_thickness"], L + 2 * ov, sv["tube_radial"], sv["tube_circ"], sv["tube_axial"],
                         origin=(0, 0, -ov), material=POLYOLEFIN)
    mesh = fem.merge_meshes({"incident": inc, "transmitted": tra, "tube": tube})
    X = mesh.nodes

    def near_specimen(quads, lo, hi):
        # Every side quad whose axial extent reaches into (lo, hi): a bar's axial elements are
        # longer than the sleeve's overlap, so their centroids lie outside it.
        z = X[quads][:, :, 2]
        return quads[(z.max(axis=1) > lo) & (z.min(axis=1) < hi)]

    surfaces = {
        "incident_face": mesh.face_sets["incident/end1"],
        "transmitted_face": mesh.face_sets["transmitted/end0"],
        "sleeve_inner": mesh.face_sets["tube/inner"],
        "incident_side": near_specimen(mesh.face_sets["incident/side"], -ov, 0.0),
        "transmitted_side": near_specimen(mesh.face_sets["transmitted/side"], L, L + ov),
    }
    info = {"elements_incident_bar": inc.n_elements, "elements_transmitted_bar": tra.n_elements,
            "elements_tube": tube.n_elements, "nodes": mesh.n_nodes}
    return mesh, surfaces, info


def gauge_data(model, mesh, z_gauge):
    """Element indices and volume weights of the axial layer of the bars nearest `z_gauge` [m]
    (the bars do not overlap in z, so the layer is in the right bar)."""
    from . import fem

    cen = np.asarray(fem.element_centroids(model))
    vol = np.asarray(model.volume)
    steel = np.asarray(mesh.element_material) == STEEL
    zc = cen[:, 2]
    cand = np.flatnonzero(steel)
    zlayer = zc[cand][np.argmin(np.abs(zc[cand] - z_gauge))]
    idx = np.flatnonzero(steel & (np.abs(zc - zlayer) < 1e-7))
    w = vol[idx] / vol[idx].sum()
    return idx, w


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Probes:
    """What is recorded every step: two gauges, the bar faces (traced index arrays)."""

    gauge_i_elems: jax.Array
    gauge_i_w: jax.Array
    gauge_t_elems: jax.Array
    gauge_t_w: jax.Array
    front_nodes: jax.Array
    back_nodes: jax.Array
    tri_surface: jax.Array


def probe(cs, coupling, probes: Probes, n_surfaces: int):
    u = cs.fem.displacement

    def gauge(elems, w):
        ue = u[coupling.model.elements[elems]]
        h = jnp.einsum("eai,eaj->eij", ue, coupling.model.bgrad[elems])
        return -jnp.sum(w * h[:, 2, 2])  # compression positive

    P, C, _ = cs.dem.walls.counts
    sf = jax.ops.segment_sum(cs.dem.wall_force[P + C:], probes.tri_surface, n_surfaces)
    return jnp.stack([gauge(probes.gauge_i_elems, probes.gauge_i_w), gauge(probes.gauge_t_elems, probes.gauge_t_w),
                      -sf[0, 2], sf[1, 2], jnp.mean(u[probes.front_nodes, 2]), jnp.mean(u[probes.back_nodes, 2])])


PROBE_NAMES = ["gauge_incident", "gauge_transmitted", "force_front_N", "force_back_N", "u_front_m", "u_back_m"]


@functools.partial(jax.jit, static_argnames=("config", "n_steps", "dem_active", "n_surfaces"))
def record(cs, params, coupling, config, probes, n_steps: int, dem_active: bool, n_surfaces: int):
    """Advance the coupled state `n_steps` (jitted `lax.scan`; FEM only unless `dem_active`) and
    return (state, per-step records (n, 7): time [s], then `PROBE_NAMES`)."""
    from .coupling import coupled_step
    from .fem import nodal_mass

    mass = nodal_mass(coupling.model, coupling.material)

    def body(s, _):
        s = coupled_step(s, params, coupling, config, dem_active, mass)
        return s, jnp.concatenate([s.time[None], probe(s, coupling, probes, n_surfaces)])
    return jax.lax.scan(body, cs, None, length=n_steps)


def deformed_png(path, snapshots, r, t0, R, L, ov):
    """Axial slices of the specimen at the `snapshots` {k: (time [s], positions [m], active)}."""
    from matplotlib.collections import EllipseCollection
    from matplotlib.figure import Figure

    keys = sorted(snapshots)
    fig = Figure(figsize=(4 * max(1, len(keys)), 4), dpi=110)  # off screen: pyplot and its backend untouched
    axes = fig.subplots(1, max(1, len(keys)), squeeze=False)
    for ax, k in zip(axes[0], keys):
        t, x, act = snapshots[k]
        sl = act & (np.abs(x[:, 1]) < 2 * r.max())  # a slice through the axis
        ec = EllipseCollection(2e3 * r[sl], 2e3 * r[sl], 0.0, units="xy", offsets=1e3 * x[sl][:, [2, 0]],
                               offset_transform=ax.transData, linewidths=0, color="peru")
        ax.add_collection(ec)
        ax.axhline(R * 1e3, color="k", lw=0.5); ax.axhline(-R * 1e3, color="k", lw=0.5)
        ax.set_xlim(-ov * 1e3, (L + ov) * 1e3); ax.set_ylim(-R * 1.4e3, R * 1.4e3); ax.set_aspect("equal")
        ax.set_title(f"t = {(t - t0) * 1e6:.0f} us after arrival"); ax.set_xlabel("z [mm]"); ax.set_ylabel("x [mm]")
    fig.tight_layout(); fig.savefig(path)
