"""The contact model: law slots in a fixed order (normal, tangential, rolling, capillary).

`evaluate` applies the laws of the table (`jaxdem.contact.laws.Laws`) to one contact's geometry
and mixed properties and returns the force and torques on both bodies plus the new per-contact
history. The history layout is declared by `history_spec` so the neighbour adapter can keep it
keyed by pair across rebuilds.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .capillary import bridge_flag
from .geometry import ContactGeometry
from .laws import Laws
from .mixing import ContactMix

__all__ = ["ContactResult", "history_spec", "zero_history", "evaluate"]


def history_spec() -> dict[str, tuple[int, ...]]:
    """Per-contact history fields and their trailing shapes.

    "bridge" is the capillary bridge flag (1: a bridge formed on contact and not yet ruptured),
    used only by the on-contact capillary entries (`laws.CapillaryLaw.on_contact`); otherwise it
    stays zero.
    """
    return {"tangential": (3,), "rolling": (3,), "sliding": (), "bridge": ()}


def zero_history(lead_shape, dtype) -> dict[str, jax.Array]:
    """A zero history for `lead_shape` contacts."""
    return {k: jnp.zeros(tuple(lead_shape) + s, dtype) for k, s in history_spec().items()}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ContactResult:
    """Result of one contact.

    Attributes:
      force: Force on body 1 [N], (..., 3); body 2 receives -force.
      torque1: Torque on body 1 about its centre [N m], (..., 3).
      torque2: Torque on body 2 about its centre [N m], (..., 3).
      fn: Clipped normal contact force magnitude [N], (...).
      history: Updated history (see `history_spec`).
    """

    force: jax.Array
    torque1: jax.Array
    torque2: jax.Array
    fn: jax.Array
    history: dict


def evaluate(geom: ContactGeometry, mix: ContactMix, history: dict, dt, *, laws: Laws = Laws(),
             capillary_fn=None, valid=None, capillary_intact_fn=None) -> ContactResult:
    """Apply the law slots of `laws` to one contact (broadcasts over leading axes).

    Args:
      geom: `ContactGeometry`. mix: `ContactMix`. history: dict per `history_spec`.
      dt: Time step [s].
      laws: The law table (static): its "normal", "tangential" and "rolling" entries run here
        (a rolling entry without a torque law leaves the slot off; "constant" keeps the history
        "rolling" at zero).
      capillary_fn: None, or a function (geom) -> attractive force magnitude [N] (the capillary
        slot, which sees the gap and so acts before contact); the caller builds it from the
        "capillary" entry with the pair or sphere-plane R and V.
      valid: Optional boolean mask (padding slots get exactly zero force and history).
      capillary_intact_fn: None (bridges act at any gap up to rupture: LS-DYNA), or a function
        (geom) -> bool "gap within the rupture distance": bridges then form only on contact and
        persist while intact (`capillary.bridge_flag`, history "bridge").
    """
    in_contact = geom.overlap > 0.0
    if valid is not None:
        in_contact = in_contact & valid
    n = geom.normal
    # Slot 1: normal (eqs. 3, 7, 8), clipped so a contact never pulls.
    fn = jnp.where(in_contact, laws.entry("normal").force(geom, mix), 0.0)
    # Slot 2: tangential spring + dashpot + Coulomb (eqs. 6, 9).
    ft, xi, sliding = laws.entry("tangential").force(history["tangential"], history["sliding"], geom, mix, fn, dt,
                                                     in_contact)
    # Torque of the tangential force about each centre: lever -arm1 n on body 1, +arm2 n on 2.
    t1 = -jnp.cross(geom.arm1[..., None] * n, ft)
    t2 = -jnp.cross(geom.arm2[..., None] * n, ft)
    new_history = {"tangential": xi, "sliding": sliding, "rolling": history["rolling"]}
    if "bridge" in history:
        new_history["bridge"] = history["bridge"]
    # Slot 3: rolling resistance (eq. 10 with R_roll).
    torque = laws.entry("rolling").torque
    if torque is not None:
        mr, theta = torque(history["rolling"], geom, mix, fn, dt, in_contact)
        t1 = t1 + mr
        t2 = t2 - mr
        new_history["rolling"] = theta
    force = fn[..., None] * n + ft
    # Slot 4: capillary attraction (eqs. 11-13): pulls body 1 towards body 2.
    if capillary_fn is not None:
        fc = capillary_fn(geom)
        if capillary_intact_fn is not None:
            # Formation on contact, kept until rupture (Willett et al. 2000; MercuryDPM).
            bridge = bridge_flag(history["bridge"], geom.overlap, capillary_intact_fn(geom))
            if valid is not None:
                bridge = bridge & valid
            fc = jnp.where(bridge, fc, 0.0)
            new_history["bridge"] = bridge.astype(history["bridge"].dtype)
        if valid is not None:
            fc = jnp.where(valid, fc, 0.0)
        force = force - fc[..., None] * n
    return ContactResult(force=force, torque1=t1, torque2=t2, fn=fn, history=new_history)
