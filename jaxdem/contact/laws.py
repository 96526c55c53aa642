"""The law table: which law fills each contact slot (static, hashable; carried by `Config.laws`).

A contact is geometry (`contact.geometry`), parameter mixing (`contact.mixing`) and one law per
slot (`contact.model.evaluate`), as in Yade and MercuryDPM; the table, like MuJoCo MJX's collision
table, maps each slot to a registered entry by name:

  slot            registry          entries (default first)
  normal          NORMAL            "linear"
  tangential      TANGENTIAL        "coulomb"
  rolling         ROLLING           "spring", "constant", "spring_lever", "constant_lever",
                                    "spring_particle_radius", "none"
  rolling_wall    ROLLING_WALL      "fricd", "same", "own"
  wall_sliding    WALL_SLIDING      "frics", "static_dynamic"
  capillary       CAPILLARY         "none", "lsdyna", "lsdyna_on_contact", "rabinovich",
                                    "rabinovich_on_contact"
  capillary_wall  CAPILLARY_WALL    "none", "sphere_plane"

Each entry names the law function(s) it runs and the `Params` fields that feed it (`fields`):
the table, not a value of a parameter, says which field acts. A field that only some entries
read (`OPTIONAL_FIELDS`: rolling_lever, fricr_wall, fricd) must stay at its default under a table that
does not read it (`check_params`), so a value is never silently ignored.

A new option is one entry: write its law function with the slot's signature (see the entry
class), register an instance in the slot's registry under a new name, and select it with
`Laws(slot="name")`. The compiled CPU kernel (`jaxdem.pair_kernel`) runs only the entries it
lists in `pair_kernel.KERNEL_ENTRIES`; any other entry runs on the pure-JAX path.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping

from . import capillary as _cap
from .normal import linear_law
from .rolling import constant_law, particle_rolling_radius, rolling_radius, spring_dashpot_outside_law, spring_law
from .tangential import coulomb_dashpot_outside_law, coulomb_law

__all__ = ["NormalLaw", "TangentialLaw", "RollingLaw", "WallRollingLaw", "WallSlidingLaw", "CapillaryLaw",
           "WallCapillaryLaw", "NORMAL", "TANGENTIAL", "ROLLING", "ROLLING_WALL", "WALL_SLIDING", "CAPILLARY",
           "CAPILLARY_WALL", "REGISTRIES",
           "OPTIONAL_FIELDS", "Laws", "as_laws", "check_params"]


@dataclasses.dataclass(frozen=True)
class NormalLaw:
    """A "normal" entry. force: (ContactGeometry, ContactMix) -> FN [N] (`normal.linear_law`)."""

    force: Callable
    fields: tuple[str, ...] = ("youngs_modulus", "poisson_ratio", "NORMK", "NDAMP")


@dataclasses.dataclass(frozen=True)
class TangentialLaw:
    """A "tangential" entry. force: (spring [m], sliding, geom, mix, FN [N], dt [s], in_contact) ->
    (force on body 1 [N], new spring [m], new sliding flag) (`tangential.coulomb_law`)."""

    force: Callable
    fields: tuple[str, ...] = ("SHEARK", "TDAMP", "fric")


@dataclasses.dataclass(frozen=True)
class RollingLaw:
    """A "rolling" entry.

    Attributes:
      torque: (spring [rad], geom, mix, FN [N], dt [s], in_contact) -> (torque on body 1 [N m],
        new spring [rad]) (`rolling.spring_law`, `rolling.constant_law`); None: slot off.
      lever: Lever convention of the cap Mr = mu_r R_roll FN: "fricr" (mu_r = fricr, Mr = fricr
        R_roll FN) or "fixed" (Mr = L FN with the length L = Params.rolling_lever [m], i.e.
        mu_r = L / R_roll: eq. (10) read literally, LS-DYNA's fricr as a length).
      radius: R_roll [m] of a pair, (r1, r2) -> R_roll: `rolling.rolling_radius` (the reduced
        radius r1 r2 / (r1 + r2), LIGGGHTS/LAMMPS) or `rolling.particle_rolling_radius` (min(r1, r2),
        Yade's CohFrictPhys); a wall contact uses the particle radius.
      kind: The torque law's short name ("spring", "constant", "none"), the `rolling_law` keyword.
      fields: Params fields read (the grain-grain coefficient or lever, and the damping).
    """

    torque: Callable | None
    lever: str
    radius: Callable = rolling_radius
    kind: str = "spring"
    fields: tuple[str, ...] = ()

    def __post_init__(self):
        if self.lever not in ("fricr", "fixed"):
            raise ValueError(f"RollingLaw field 'lever' = {self.lever!r} must be 'fricr' or 'fixed'")


@dataclasses.dataclass(frozen=True)
class WallRollingLaw:
    """A "rolling_wall" entry: the rolling coefficient of particle-wall contacts (same torque law).

    Attributes:
      field: The Params field of the wall's own coefficient, Mr = field r_p FN ("fricd": LS-DYNA's
        surface-coupling card, whose FRICD is the particle-surface rolling friction; "fricr_wall"),
        or None: as grain-grain (the "rolling" entry's lever convention with its field, fricr or
        rolling_lever, with R_roll = r_p).
      fields: Params fields read.
    """

    field: str | None
    fields: tuple[str, ...] = ()

    @property
    def own(self) -> bool:
        """Whether the wall has its own coefficient (not the grain-grain one)."""
        return self.field is not None


@dataclasses.dataclass(frozen=True)
class WallSlidingLaw:
    """A "wall_sliding" entry: the Coulomb coefficients of particle-wall sliding (the tangential
    entry's force law, eq. 9, with the wall's coefficients).

    Attributes:
      dynamic: The Params field of the sliding coefficient: "frics" (stick and slide at frics, the
        friction coefficient FRICS of LS-DYNA's surface-coupling card) or "fricd" (stick up to
        frics, slide at fricd: the paper's text, "dynamic friction").
      fields: Params fields read.
    """

    dynamic: str
    fields: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class CapillaryLaw:
    """A "capillary" entry (grain-grain liquid bridges).

    Attributes:
      force: (gap [m], R [m], V [m^3], surface_tension [N/m], contact_angle [rad]) -> F [N]
        (`capillary.lsdyna_force`, `capillary.rabinovich_force`); None: slot off.
      on_contact: False: a bridge acts at any gap up to rupture (LS-DYNA); True: it forms on contact
        and lasts until the gap exceeds d_crit (Willett et al. 2000; MercuryDPM; history "bridge").
      name: The force law's name in `capillary.FORCES` (the `capillary_law` keyword).
    """

    force: Callable | None
    on_contact: bool = False
    name: str = "lsdyna"
    fields: tuple[str, ...] = ("surface_tension", "contact_angle", "VOL")


@dataclasses.dataclass(frozen=True)
class WallCapillaryLaw:
    """A "capillary_wall" entry: sphere-plane bridges with the pair entry's force law and its
    on-contact rule (R = 2 r, V of the grain alone; `capillary.capillary_force_wall`), or none."""

    bridges: bool
    fields: tuple[str, ...] = ()


_ROLL_FIELDS = {"fricr": ("fricr", "rdamp"), "fixed": ("rolling_lever", "rdamp")}

NORMAL: dict[str, NormalLaw] = {"linear": NormalLaw(linear_law)}
TANGENTIAL: dict[str, TangentialLaw] = {"coulomb": TangentialLaw(coulomb_law),
                                        "coulomb_dashpot_outside": TangentialLaw(coulomb_dashpot_outside_law)}
ROLLING: dict[str, RollingLaw] = {
    "spring": RollingLaw(spring_law, "fricr", kind="spring", fields=_ROLL_FIELDS["fricr"]),
    "constant": RollingLaw(constant_law, "fricr", kind="constant", fields=("fricr",)),
    "spring_lever": RollingLaw(spring_law, "fixed", kind="spring", fields=_ROLL_FIELDS["fixed"]),
    "constant_lever": RollingLaw(constant_law, "fixed", kind="constant", fields=("rolling_lever",)),
    "spring_particle_radius": RollingLaw(spring_law, "fricr", radius=particle_rolling_radius, kind="spring",
                                         fields=_ROLL_FIELDS["fricr"]),
    "spring_dashpot_outside": RollingLaw(spring_dashpot_outside_law, "fricr", kind="spring",
                                         fields=_ROLL_FIELDS["fricr"]),
    "none": RollingLaw(None, "fricr", kind="none"),
}
ROLLING_WALL: dict[str, WallRollingLaw] = {"fricd": WallRollingLaw("fricd", ("fricd",)), "same": WallRollingLaw(None),
                                           "own": WallRollingLaw("fricr_wall", ("fricr_wall",))}
WALL_SLIDING: dict[str, WallSlidingLaw] = {"frics": WallSlidingLaw("frics", ("frics",)),
                                           "static_dynamic": WallSlidingLaw("fricd", ("frics", "fricd"))}
CAPILLARY: dict[str, CapillaryLaw] = {
    "none": CapillaryLaw(None, fields=()),
    "lsdyna": CapillaryLaw(_cap.lsdyna_force),
    "lsdyna_on_contact": CapillaryLaw(_cap.lsdyna_force, on_contact=True),
    "rabinovich": CapillaryLaw(_cap.rabinovich_force, name="rabinovich"),
    "rabinovich_on_contact": CapillaryLaw(_cap.rabinovich_force, on_contact=True, name="rabinovich"),
}
CAPILLARY_WALL: dict[str, WallCapillaryLaw] = {"none": WallCapillaryLaw(False), "sphere_plane": WallCapillaryLaw(True)}

#: Slot name -> its registry.
REGISTRIES: dict[str, dict] = {"normal": NORMAL, "tangential": TANGENTIAL, "rolling": ROLLING,
                               "rolling_wall": ROLLING_WALL, "wall_sliding": WALL_SLIDING, "capillary": CAPILLARY,
                               "capillary_wall": CAPILLARY_WALL}

#: Params fields that only some entries read; under a table that reads none of them they must keep
#: their `make_params` default (`check_params`).
OPTIONAL_FIELDS = ("rolling_lever", "fricr_wall", "fricd")


@dataclasses.dataclass(frozen=True)
class Laws:
    """The law of every contact slot, by entry name (static and hashable: a change recompiles).

    Attributes:
      normal: `NORMAL` entry ("linear": linear spring-dashpot, eqs. 3, 4, 7, 8).
      tangential: `TANGENTIAL` entry ("coulomb": spring, dashpot, static/dynamic Coulomb cap on
        both, eqs. 6, 9; "coulomb_dashpot_outside": the cap on the spring alone, the dashpot added
        while sticking, as LIGGGHTS).
      rolling: `ROLLING` entry: "spring" (default; Ai et al. 2011 type C, Mr = fricr R_roll FN),
        "constant" (type A with a no-reversal limiter), "spring_lever" / "constant_lever" (the
        same with a fixed lever, Mr = rolling_lever FN), "spring_particle_radius" (type C with
        R_roll = min(r1, r2), Yade's lever, instead of the reduced radius r1 r2 / (r1 + r2) of
        LIGGGHTS), "spring_dashpot_outside" (type C with the cap on the spring alone and the damper
        only below it, as LIGGGHTS' rolling_epsd), "none" (slot off).
      rolling_wall: `ROLLING_WALL` entry: "fricd" (default; Mr = fricd r_p FN, LS-DYNA's
        surface-coupling FRICD, docs/physics.md §3), "same" (grain-grain coefficient or lever with
        R_roll = r_p) or "own" (Mr = fricr_wall r_p FN).
      wall_sliding: `WALL_SLIDING` entry: "frics" (default; Coulomb at frics, the card's FRICS) or
        "static_dynamic" (stick up to frics, slide at fricd: the paper's text). The paper-text reading
        of the paper's wall is Laws(rolling_wall="same", wall_sliding="static_dynamic").
      capillary: `CAPILLARY` entry: "none" (default), "lsdyna" (eq. 11 acting by distance, as
        LS-DYNA), "rabinovich" (with the contact-line term), "*_on_contact" (bridges formed on
        contact, kept to rupture).
      capillary_wall: `CAPILLARY_WALL` entry: "none" (default, as LS-DYNA) or "sphere_plane"
        (grain-wall bridges; needs a capillary entry other than "none").
    """

    normal: str = "linear"
    tangential: str = "coulomb"
    rolling: str = "spring"
    rolling_wall: str = "fricd"
    wall_sliding: str = "frics"
    capillary: str = "none"
    capillary_wall: str = "none"

    def __post_init__(self):
        for slot, name in self.slots().items():
            reg = REGISTRIES[slot]
            if not isinstance(name, str) or name not in reg:
                raise ValueError(f"Laws field '{slot}' = {name!r} must be one of {list(reg)}")
        if CAPILLARY_WALL[self.capillary_wall].bridges and CAPILLARY[self.capillary].force is None:
            raise ValueError(f"Laws field 'capillary_wall' = {self.capillary_wall!r} needs a capillary entry "
                             f"other than 'none' (the wall bridges use its force law)")
        if self.rolling_wall == "fricd" and self.wall_sliding == "static_dynamic":
            raise ValueError("Laws field 'rolling_wall' = 'fricd' with wall_sliding = 'static_dynamic' would read "
                             "fricd as both the wall's rolling and its sliding coefficient; pick rolling_wall "
                             "'same' or 'own' (the paper-text reading) or wall_sliding 'frics'")

    def slots(self) -> dict[str, str]:
        """Slot -> entry name."""
        return {"normal": self.normal, "tangential": self.tangential, "rolling": self.rolling,
                "rolling_wall": self.rolling_wall, "wall_sliding": self.wall_sliding, "capillary": self.capillary,
                "capillary_wall": self.capillary_wall}

    def entry(self, slot: str):
        """The registered entry of `slot` (e.g. `laws.entry("rolling")` -> a `RollingLaw`)."""
        return REGISTRIES[slot][self.slots()[slot]]

    def replace(self, **slots: str) -> "Laws":
        """A copy with the named slots set to other entries."""
        return dataclasses.replace(self, **slots)

    def fields(self) -> dict[str, tuple[str, ...]]:
        """Slot -> the Params fields its entry reads (the wall's rolling coefficient only while the
        rolling slot is on)."""
        out = {slot: self.entry(slot).fields for slot in REGISTRIES}
        if not self.rolling_on:
            out["rolling_wall"] = ()
        return out

    # The keyword view of the table (make_state's rolling=, capillary=, rolling_law=, ...).
    @property
    def rolling_on(self) -> bool:
        return self.entry("rolling").torque is not None

    @property
    def rolling_law(self) -> str:
        """The rolling torque law: "spring" or "constant" ("spring" where the slot is off)."""
        kind = self.entry("rolling").kind
        return "spring" if kind == "none" else kind

    @property
    def capillary_on(self) -> bool:
        return self.entry("capillary").force is not None

    @property
    def capillary_law(self) -> str:
        """The capillary force law's name in `capillary.FORCES` ("lsdyna" where the slot is off)."""
        return self.entry("capillary").name

    @property
    def capillary_on_contact(self) -> bool:
        return self.entry("capillary").on_contact

    @property
    def capillary_walls(self) -> bool:
        return self.entry("capillary_wall").bridges

    def with_options(self, *, rolling: bool | None = None, rolling_law: str | None = None,
                     capillary: bool | None = None, capillary_law: str | None = None,
                     capillary_on_contact: bool | None = None, capillary_walls: bool | None = None,
                     strict: bool = False) -> "Laws":
        """The table after the keyword conveniences (None: keep this table's value).

        rolling (slot on/off) and rolling_law ("spring" or "constant") pick the ROLLING entry of
        that torque law with this table's lever convention; capillary (on/off), capillary_law
        ("lsdyna" or "rabinovich") and capillary_on_contact pick the CAPILLARY entry;
        capillary_walls picks CAPILLARY_WALL. A capillary option other than its default with the
        slot off raises ValueError naming it. strict: raise where a keyword contradicts this table.
        """
        old = self
        lever = self.entry("rolling").lever
        on = self.rolling_on if rolling is None else bool(rolling)
        law = self.rolling_law if rolling_law is None else rolling_law
        if rolling_law is not None and law not in ("spring", "constant"):
            raise ValueError(f"Field 'rolling_law' = {law!r} must be one of ['spring', 'constant']")
        kind = law if on else "none"
        current = self.entry("rolling")
        if kind == current.kind:
            rname = self.rolling
        else:
            # The entry of that torque law with this entry's lever convention and R_roll, if any.
            same = [n for n, e in ROLLING.items() if e.kind == kind and (kind == "none" or e.lever == lever)]
            rname = next((n for n in same if ROLLING[n].radius is current.radius), same[0] if same else None)
            if rname is None:
                raise ValueError(f"Field 'rolling_law' = {law!r}: no ROLLING entry with the lever convention {lever!r}")
        cap_on = self.capillary_on if capillary is None else bool(capillary)
        cap_law = self.capillary_law if capillary_law is None else _cap.check_capillary_law(capillary_law)
        oc = self.capillary_on_contact if capillary_on_contact is None else bool(capillary_on_contact)
        walls = self.capillary_walls if capillary_walls is None else bool(capillary_walls)
        if not cap_on:
            # An option is refused only where it asks for more than this table has (switching the
            # slot off drops the table's own options).
            for name, val, default, have in (("capillary_law", cap_law, "lsdyna", self.capillary_law),
                                             ("capillary_on_contact", oc, False, self.capillary_on_contact),
                                             ("capillary_walls", walls, False, self.capillary_walls)):
                if val != default and val != have:
                    raise ValueError(f"Field '{name}' = {val!r} needs capillary=True (the capillary slot is off)")
            cname, walls = "none", False
        else:
            cname = next(n for n, e in CAPILLARY.items() if e.force is not None and e.name == cap_law
                         and e.on_contact == oc)
        new = dataclasses.replace(self, rolling=rname, capillary=cname,
                                  capillary_wall="sphere_plane" if walls else "none")
        if strict and new != old:
            a, b = old.slots(), new.slots()
            changed = {s: (a[s], b[s]) for s in a if a[s] != b[s]}
            raise ValueError(f"The keyword options contradict laws= (slot: (laws=, keywords)) {changed}; "
                             f"give the entries in laws= only")
        return new


def as_laws(laws: "Laws | Mapping[str, str] | None") -> Laws:
    """A `Laws` from a `Laws`, a mapping slot -> entry name (other slots default), or None."""
    if laws is None:
        return Laws()
    if isinstance(laws, Laws):
        return laws
    if isinstance(laws, Mapping):
        unknown = sorted(set(laws) - set(REGISTRIES))
        if unknown:
            raise ValueError(f"Unknown law slot(s) {unknown}; slots: {list(REGISTRIES)}")
        return Laws(**dict(laws))
    raise ValueError(f"Field 'laws' = {laws!r} must be a Laws or a mapping slot -> entry name")


def check_params(laws: Laws, params: Any) -> None:
    """Raise ValueError where `params` set a field of `OPTIONAL_FIELDS` that no entry of `laws`
    reads (its value would be ignored), naming the field and the entry that reads it."""
    import numpy as np

    from ..params import default_value

    read = {f for fs in laws.fields().values() for f in fs}
    readers = {"rolling_lever": "rolling='spring_lever' (or 'constant_lever')", "fricr_wall": "rolling_wall='own'",
               "fricd": "rolling_wall='fricd' (or wall_sliding='static_dynamic')"}
    values = {"rolling_lever": params.rolling_lever, "fricr_wall": params.fricr_wall, "fricd": params.fricd}
    for name in OPTIONAL_FIELDS:
        if name in read:
            continue
        value = np.asarray(values[name])
        if np.any(value != np.asarray(default_value(name), dtype=value.dtype)):
            raise ValueError(f"Parameter '{name}' = {value.tolist()} is read only by the law entry {readers[name]}; "
                             f"the table {laws} does not read it: pass laws=dict({readers[name].split(' ')[0]}) to "
                             f"make_state, or leave '{name}' at its default {default_value(name)}")
