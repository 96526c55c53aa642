"""Calibratable physical parameters (`Params`) and their validation.

`Params` is a pytree of arrays only, so a new value never triggers a recompilation, and every
field can be differentiated. Every field is a plain number: which law reads which field is said
by the law table (`jaxdem.contact.laws`), never by a value. Names: see `Params`. All values SI.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Params", "Material", "MATERIALS", "PARAM_UNITS", "make_params", "validate_params", "default_value"]


@dataclasses.dataclass(frozen=True)
class Material:
    """An isotropic elastic material (Flores-Johnson et al. 2016, Table 1).

    Attributes:
      density: Mass density [kg/m^3].
      youngs_modulus: Young's modulus E [Pa].
      poisson_ratio: Poisson ratio nu [-], in (-1, 0.5).
    """

    density: float
    youngs_modulus: float
    poisson_ratio: float


MATERIALS = {
    "sand": Material(2650.0, 70e9, 0.2),
    "steel": Material(7800.0, 210e9, 0.3),
    "polyolefin": Material(1200.0, 0.01e9, 0.37),
}

# Units of every Params field, used by docs, the CLI's --help and summary.json.
PARAM_UNITS: dict[str, tuple[str, str]] = {
    "density": ("kg/m^3", "particle mass density (Table 1, sand 2650)"),
    "youngs_modulus": ("Pa", "particle Young's modulus E (Table 1, sand 70e9)"),
    "poisson_ratio": ("-", "particle Poisson ratio nu (Table 1, sand 0.2); k = E/(3(1-2nu)), eq. (4)"),
    "NDAMP": ("-", "normal damping, fraction of critical damping in [0, 1], eq. (8)"),
    "TDAMP": ("-", "tangential damping, fraction of critical in [0, 1], eq. (8) with Kt"),
    "fric": ("-", "particle-particle Coulomb friction coefficient, eq. (9)"),
    "fricr": ("-", "particle-particle rolling friction coefficient (dimensionless, Mr = fricr R_roll FN)"),
    "frics": ("-", "particle-wall Coulomb friction coefficient (LS-DYNA surface coupling FRICS; the static "
                   "one under wall_sliding='static_dynamic')"),
    "fricd": ("-", "particle-wall rolling friction coefficient, Mr = fricd r_p FN (LS-DYNA surface coupling "
                   "FRICD, law entry rolling_wall='fricd'); the sliding one under wall_sliding='static_dynamic'"),
    "fricr_wall": ("-", "particle-wall rolling friction coefficient, Mr = fricr_wall r_p FN; read only under the "
                        "law entry rolling_wall='own'"),
    "rolling_lever": ("m", "fixed rolling lever arm L: Mr = L FN (eq. (10) read literally, fricr as a length); "
                           "read only under the law entries rolling='spring_lever' / 'constant_lever'"),
    "rdamp": ("-", "rolling damping, fraction of critical for the rolling spring (Ai et al. 2011)"),
    "NORMK": ("-", "normal stiffness penalty factor, eq. (4) (LS-DYNA default 0.01)"),
    "SHEARK": ("-", "tangential/normal stiffness ratio, eq. (6) (default 2/7)"),
    "TSSFAC": ("-", "time-step scale factor of eq. (5) for the default time step"),
    "dt": ("s", "time step; NaN means 'default from TSSFAC', eq. (5)"),
    "gravity": ("m/s^2", "gravitational acceleration vector, shape (3,)"),
    "surface_tension": ("N/m", "liquid surface tension gamma (water 0.072), eq. (11)"),
    "contact_angle": ("rad", "liquid-solid contact angle theta, eq. (11)"),
    "VOL": ("-", "liquid bridge volume fraction in (0, 1], eq. (13)"),
}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """Physical parameters, all traced arrays of plain numbers (SI units; see `PARAM_UNITS`).

    Naming convention: a field that is a keyword of LS-DYNA's *CONTROL_DISCRETE_ELEMENT card keeps
    that keyword's name as Flores-Johnson et al. 2016 (Table 3) write it: NDAMP, TDAMP, NORMK,
    SHEARK, VOL in capitals, the friction family in lower case (fric, fricr, frics, fricd; LS-DYNA's
    FRIC, FRICR, FRICS, FRICD), TSSFAC from *CONTROL_TIMESTEP. A field outside the card is a
    snake_case physical name (density, youngs_modulus, surface_tension, contact_angle, dt, ...);
    a variant of a card keyword is the keyword plus a snake_case qualifier (fricr_wall). These
    names are also the `--set NAME=VALUE` names and the keys of summary.json.

    Which field feeds which contact slot is the law table's choice (`jaxdem.contact.laws`,
    `Laws.fields()`): e.g. the wall rolling coefficient is fricd under the default entry
    rolling_wall="fricd", fricr under "same" and fricr_wall under "own"; the rolling cap is fricr R_roll FN under
    rolling="spring" and rolling_lever FN under "spring_lever". A field of
    `contact.laws.OPTIONAL_FIELDS` that the table does not read must keep its default
    (`contact.laws.check_params`, called by `make_state(params=...)`).

    Attributes:
      density: Particle density [kg/m^3], scalar.
      youngs_modulus: Particle Young's modulus [Pa], scalar.
      poisson_ratio: Particle Poisson ratio [-], scalar.
      NDAMP: Normal damping ratio [-] (Flores-Johnson et al. 2016, eq. (8)).
      TDAMP: Tangential damping ratio [-].
      fric: Particle-particle Coulomb coefficient [-], eq. (9).
      fricr: Rolling friction coefficient [-], Mr = fricr * R_roll * FN, eq. (10) with the
        rolling radius R_roll the paper's form lacks (`jaxdem.contact.rolling`); read under the
        lever convention "fricr" (rolling entries "spring", "constant").
      frics: Particle-wall Coulomb friction [-] (LS-DYNA's surface-coupling FRICS; under the entry
        wall_sliding="static_dynamic" the static limit).
      fricd: Particle-wall rolling friction [-], Mr = fricd r_p FN under the default entry
        rolling_wall="fricd" (LS-DYNA's surface-coupling FRICD, docs/physics.md §3); under
        wall_sliding="static_dynamic" instead the sliding (dynamic) wall friction.
      fricr_wall: Particle-wall rolling friction [-], Mr = fricr_wall r_p FN; read only under the
        entry rolling_wall="own" (default 0.1, the default fricr).
      rolling_lever: Fixed rolling lever arm L [m]: Mr = L FN on every contact (particle-wall too
        under rolling_wall="same"), eq. (10) read literally with LS-DYNA's fricr as a length in
        the model's units; read only under the entries rolling="spring_lever" / "constant_lever"
        (default 0).
      rdamp: Rolling-spring damping ratio [-] (Ai et al. 2011, type C model).
      NORMK: Normal stiffness factor [-], eq. (4).
      SHEARK: Kt/Kn [-], eq. (6).
      TSSFAC: Time-step scale factor [-], eq. (5).
      dt: Time step [s].
      gravity: Gravitational acceleration [m/s^2], shape (3,).
      surface_tension: Liquid surface tension [N/m], eq. (11).
      contact_angle: Contact angle [rad], eq. (11).
      VOL: Liquid bridge volume fraction [-], eq. (13).
    """

    density: jax.Array
    youngs_modulus: jax.Array
    poisson_ratio: jax.Array
    NDAMP: jax.Array
    TDAMP: jax.Array
    fric: jax.Array
    fricr: jax.Array
    frics: jax.Array
    fricd: jax.Array
    fricr_wall: jax.Array
    rolling_lever: jax.Array
    rdamp: jax.Array
    NORMK: jax.Array
    SHEARK: jax.Array
    TSSFAC: jax.Array
    dt: jax.Array
    gravity: jax.Array
    surface_tension: jax.Array
    contact_angle: jax.Array
    VOL: jax.Array

    def replace(self, **changes: Any) -> "Params":
        """Return a copy with fields replaced; names are checked, values cast to this dtype."""
        unknown = sorted(set(changes) - set(PARAM_UNITS))
        if unknown:
            raise ValueError(f"Unknown parameter name(s) {unknown}; known: {sorted(PARAM_UNITS)}")
        dtype = self.density.dtype
        cast = {k: jnp.asarray(v, dtype=dtype) for k, v in changes.items()}
        return dataclasses.replace(self, **cast)

    def bulk_modulus(self) -> jax.Array:
        """Compression modulus k = E / (3 (1 - 2 nu)) [Pa] (Flores-Johnson et al. 2016, below eq. (4))."""
        return self.youngs_modulus / (3.0 * (1.0 - 2.0 * self.poisson_ratio))

    def to_dict(self, laws=None) -> dict[str, Any]:
        """Plain-Python values (for summary.json); `dt` NaN (not yet resolved) is None.

        laws: Optional `jaxdem.contact.laws.Laws` of the run: the fields of
        `contact.laws.OPTIONAL_FIELDS` it does not read are then written as None ("not read by
        these laws"), the form summaries and checkpoints had before the table existed.
        """
        unread = ()
        if laws is not None:
            from .contact.laws import OPTIONAL_FIELDS

            read = {f for fs in laws.fields().values() for f in fs}
            unread = tuple(f for f in OPTIONAL_FIELDS if f not in read)
        out = {}
        for name, value in vars(self).items():
            v = np.asarray(value)
            out[name] = v.tolist() if v.ndim else (None if name in unread or math.isnan(float(v)) else float(v))
        return out


_DEFAULTS: dict[str, Any] = {
    "density": MATERIALS["sand"].density,
    "youngs_modulus": MATERIALS["sand"].youngs_modulus,
    "poisson_ratio": MATERIALS["sand"].poisson_ratio,
    # Table 3 of Flores-Johnson et al. 2016.
    "NDAMP": 0.7,
    "TDAMP": 0.7,
    "fric": 0.6,
    "fricr": 0.1,
    "frics": 0.3,
    "fricd": 0.3,
    "fricr_wall": 0.1,
    "rolling_lever": 0.0,
    "rdamp": 0.3,
    "NORMK": 0.01,
    "SHEARK": 2.0 / 7.0,
    # LS-DYNA's 0.9 is unstable with NDAMP = 0.7 under central differences
    # (`jaxdem.simulate.critical_time_step`: the damped limit is 1.04 sqrt(m*/Kn) at zeta 0.7);
    # 0.1 in eq. (5) is 0.14 sqrt(m*/Kn), inside the 0.1-0.2 usual in DEM.
    "TSSFAC": 0.1,
    "dt": float("nan"),
    "gravity": (0.0, 0.0, -9.81),
    "surface_tension": 0.072,
    "contact_angle": math.radians(40.0),
    "VOL": 0.16,
}


def make_params(dtype: Any = jnp.float32, **overrides: Any) -> Params:
    """Build `Params` from the paper's defaults (Tables 1 and 3) and named overrides.

    Args:
      dtype: Floating dtype of every field (float32 default, float64 needs `jax_enable_x64`).
      **overrides: Any `Params` field by name, in SI units (see `PARAM_UNITS`). Unknown names
        raise ValueError. `rolling_lever` and `fricr_wall` are read only under the law entries
        that name them (`Params`); a value other than the default needs that entry in the state's
        law table (`make_state(laws=...)`; `make_state(params=...)` refuses the combination
        otherwise). None or NaN for these two is read as "not set": the default.

    Returns:
      Validated `Params`. `dt` stays NaN (meaning "default") unless given; `jaxdem.simulate`
      resolves it from eq. (5).
    """
    unknown = sorted(set(overrides) - set(_DEFAULTS))
    if unknown:
        raise ValueError(f"Unknown parameter name(s) {unknown}; known: {sorted(_DEFAULTS)}")
    for name in ("rolling_lever", "fricr_wall"):
        if name in overrides and (overrides[name] is None or _is_nan(overrides[name])):
            overrides = {**overrides, name: _DEFAULTS[name]}
    values = {**_DEFAULTS, **overrides}
    validate_params(values)
    return Params(**{k: jnp.asarray(v, dtype=dtype) for k, v in values.items()})


def default_value(name: str) -> Any:
    """The `make_params` default of the field `name`."""
    return _DEFAULTS[name]


def _is_nan(value: Any) -> bool:
    arr = np.asarray(value, dtype=float)
    return arr.shape == () and math.isnan(float(arr))


def _scalar(name: str, value: Any) -> float:
    arr = np.asarray(value, dtype=float)
    if arr.shape != ():
        raise ValueError(f"Parameter '{name}' must be a scalar, got shape {arr.shape}")
    return float(arr)


def validate_params(values: "dict[str, Any] | Params") -> None:
    """Check physical bounds eagerly (before jit); raise ValueError naming field, value and unit."""
    if isinstance(values, Params):
        values = dict(vars(values))

    def fail(name: str, v: Any, rule: str) -> None:
        unit = PARAM_UNITS[name][0]
        raise ValueError(f"Parameter '{name}' = {v} [{unit}] is invalid: {rule}")

    for name, v in values.items():
        if name == "gravity":
            g = np.asarray(v, dtype=float)
            if g.shape != (3,) or not np.all(np.isfinite(g)):
                fail(name, v, "must be a finite vector of shape (3,)")
            continue
        x = _scalar(name, v)
        if name == "dt" and math.isnan(x):
            continue
        if not math.isfinite(x):
            fail(name, x, "must be finite")
        if name in ("density", "youngs_modulus", "NORMK", "SHEARK", "TSSFAC") and x <= 0:
            fail(name, x, "must be > 0")
        if name == "poisson_ratio" and not (-1.0 < x < 0.5):
            fail(name, x, "must lie in (-1, 0.5); at 0.5 the bulk modulus k = E/(3(1-2nu)) is infinite")
        if name in ("NDAMP", "TDAMP", "rdamp") and not (0.0 <= x <= 1.0):
            fail(name, x, "must lie in [0, 1] (fraction of critical damping)")
        if name in ("fric", "fricr", "frics", "fricd", "fricr_wall", "rolling_lever", "surface_tension") and x < 0:
            fail(name, x, "must be >= 0")
        if name == "dt" and x <= 0:
            fail(name, x, "must be > 0")
        if name == "contact_angle" and not (0.0 <= x < math.pi / 2):
            fail(name, x, "must lie in [0, pi/2) rad, i.e. [0, 90) deg")
        if name == "VOL" and not (0.0 < x <= 1.0):
            fail(name, x, "must lie in (0, 1]")
