"""The slump test as a calibration model (calibration/README.md).

`prepare_columns` fills, settles and levels one column per seed once (`jaxdem.scenarios.slump`'s
phases), pads them to one particle count and starts the tube; `SlumpEnsemble` is the
`jaxdem.calibrate.Ensemble` that lifts every prepared column with given parameters and measures
(H [mm], angle [deg]) with differentiable estimators; `calibrate_slump` is the fit behind
`jaxdem calibrate slump`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os

import jax.numpy as jnp
import numpy as np

from .. import measure, packing
from ..calibrate import Ensemble, FrozenDict, Prepared
from ..state import make_state
from ..transfer import carry_history, pad_index
from .slump import _start_lift, build, measure_hard, t_clear

# The mid scale (calibration/README.md): the paper's tube and fill (the slump's "full" scale), grains
# twice the paper's diameters (about 3,400 per column), E = 70 MPa (dt 32x longer; resting overlaps
# < 0.5 % of a radius), lift at 0.1 m/s. At this scale the pile's H and angle predict the paper's
# grain sizes at the paper's coefficients, not at high friction once both scales fill their tubes
# with the trial coefficients (calibration/README.md, "Where the columns are filled").
MID_SCALE = {"size_scale": 2.0, "youngs_modulus": 70e6, "lift_speed": 0.1}
# The reduced scale of the first study: tube and fill halved as well (about 380 grains per column).
REDUCED_SCALE = {"tube_diameter": 7.0e-3, "fill_height": 4.0e-3, "size_scale": 2.0, "lift_speed": 0.1,
                 "prep_time": 0.03, "relax_time": 0.005, "youngs_modulus": 70e6}
# The paper's grain sizes (about 28,000 per column) with the mid scale's softened E and lift: the
# scale of the confirmations (docs/results.md: E 70 MPa does not move H or the angle beyond the
# seed noise).
FULL_SCALE = {"youngs_modulus": 70e6, "lift_speed": 0.1}
#: Calibration scale name -> (the slump scenario's scale, its overrides).
CALIBRATION_SCALES = {"mid": ("full", MID_SCALE), "reduced": ("small", REDUCED_SCALE), "full": ("full", FULL_SCALE)}
#: Simulated time after the tube clears the pile [s]: the pile at rest. At the paper's values the
#: height stops changing 80 ms after clearing, but a tall concave pile's base keeps spreading for
#: 130-150 ms (docs/results.md, "The mid-scale fits at full scale").
CALIBRATION_SETTLE_S = 0.2
#: Box of the calibrated coefficients [-] (frics: only when it is fitted as a third parameter).
CALIBRATION_BOUNDS = {"fricr": (0.005, 1.0), "fricd": (0.01, 1.5), "frics": (0.05, 2.0)}


@dataclasses.dataclass
class PreparedSlump(Prepared):
    """Levelled columns, one per seed (`calibrate.Prepared`), the tube already moving up.

    sv: scenario values. seeds, n_grains: seeds and real grains per member (the rest are
    inactive ghost grains parked at the plate's edge, outside every measurement).
    t_clear: time for the tube to clear [s]. settle_s: simulated time after clearing [s].
    """

    sv: dict = None
    seeds: tuple = ()
    n_grains: tuple = ()
    t_clear: float = 0.0
    settle_s: float = 0.0

    def with_lift(self, lift_speed: float | None = None, settle_s: float | None = None) -> "PreparedSlump":
        """The same columns lifted at `lift_speed` [m/s] (> 0) and/or settled `settle_s` [s] (>= 0)
        after clearing: common random numbers across lift speeds."""
        v = float(self.sv["lift_speed"] if lift_speed is None else lift_speed)
        settle = float(self.settle_s if settle_s is None else settle_s)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"lift_speed = {lift_speed} [m/s] must be > 0")
        if not (math.isfinite(settle) and settle >= 0):
            raise ValueError(f"settle_s = {settle_s} [s] must be >= 0")
        sv = {**self.sv, "lift_speed": v}
        tc = t_clear(sv, float(np.max(np.asarray(self.states.radius))))
        return dataclasses.replace(self, states=_start_lift(self.states, v), sv=sv, t_clear=tc, settle_s=settle,
                                   n_steps=int(math.ceil((tc + settle) / float(self.params.dt))))

    def describe(self) -> dict:
        return {"seeds": list(self.seeds), "grains_per_seed": list(self.n_grains), "n_steps_lift": self.n_steps,
                "time_step_s": float(self.params.dt), "lift_time_s": self.n_steps * float(self.params.dt),
                "t_clear_s": self.t_clear, "settle_after_clear_s": self.settle_s,
                "scenario_parameters": self.sv, "base_parameters": self.params.to_dict()}


def _ghost_positions(extra, box_lo, box_hi, rmax):
    """Parking slots for `extra` inactive grains: a row along each side of the plate [m]."""
    lo, hi = np.asarray(box_lo), np.asarray(box_hi)
    along = np.arange(lo[1] + 2 * rmax, hi[1] - 2 * rmax, 3.0 * rmax)
    slots = [(xx, yy) for xx in (hi[0] - 2 * rmax, lo[0] + 2 * rmax) for yy in along]
    if extra > len(slots):
        raise ValueError(f"Cannot park {extra} ghost grains on the plate's edge ({len(slots)} slots)")
    return np.array([[a, b, 0.5 * (lo[2] + hi[2])] for a, b in slots[:extra]]).reshape(-1, 3)


def prepare_columns(seeds=(0, 1, 2, 3), scale: str = "small", dtype: str = "float64", progress: bool = False,
                    settle_s: float = CALIBRATION_SETTLE_S, headroom: float = 1.3, n_pad: int | None = None,
                    cache: bool = True, **overrides) -> PreparedSlump:
    """Fill, settle and level one column per seed ONCE, pad them to one particle count with
    ghost grains, give them one neighbour capacity and start the tube. `overrides` as for
    `build`; `scale="full", **MID_SCALE` gives the mid calibration scale (`CALIBRATION_SCALES`).
    cache: read and store each seed's levelled column in $JAXDEM_CACHE (`build(cache=True)`), so
    that a resumed fit does not fill its columns again."""
    from ..batch import harmonise, stack

    built = [build(scale, int(s), dtype, progress, cache=cache, **overrides) for s in seeds]
    sv, params, cfg0 = built[0][3], built[0][2], built[0][1]
    n_real = [b[0].n for b in built]
    M = n_pad or max(n_real)
    box = dict(box_lo=cfg0.neighbors.box_lo, box_hi=cfg0.neighbors.box_hi, dtype=dtype, laws=cfg0.laws)
    states, cf0 = [], None
    for st, *_ in built:
        x, r = np.asarray(st.position), np.asarray(st.radius)
        g = _ghost_positions(M - st.n, box["box_lo"], box["box_hi"], float(r.max()))
        z3 = np.zeros((M - st.n, 3))
        new, cf = make_state(np.concatenate([x, g]), np.concatenate([r, np.full(M - st.n, r.min())]),
                             velocity=np.concatenate([np.asarray(st.velocity), z3]),
                             angular_velocity=np.concatenate([np.asarray(st.angular_velocity), z3]), walls=st.walls, **box)
        new, cf0 = carry_history(st, new, pad_index(st.n, M)), cf0 or cf
        states.append(_start_lift(new.replace(active=jnp.asarray(np.arange(M) < st.n), time=st.time), sv["lift_speed"]))
    states, config = harmonise(states, cf0, headroom, 1.0)
    tc = t_clear(sv, float(np.max(np.asarray(states[0].radius))))
    return PreparedSlump(states=stack(states), config=config, params=params, sv=sv, seeds=tuple(int(s) for s in seeds),
                         n_grains=tuple(n_real), n_steps=int(math.ceil((tc + settle_s) / float(params.dt))), t_clear=tc,
                         settle_s=settle_s)


#: Angle readings of the calibration: the flank fit of the radial profile, or atan(H / R99).
ANGLE_READINGS = ("flank", "base")


def _check_angle(angle: str) -> None:
    if angle not in ANGLE_READINGS:
        raise ValueError(f"angle = {angle!r} must be one of {ANGLE_READINGS}")


def measure_soft(state, sv: dict, n_bins: int = 40, angle: str = "flank"):
    """(H [mm], angle [deg]) of a pile, differentiable (jax; ghost grains excluded): H by
    `measure.soft_pile_height` in the central disc (temperature 0.1 mm x size_scale); the angle
    by `measure.soft_angle_of_repose` on `measure.soft_radial_profile` (bins of `profile_bin`)
    for angle="flank", or atan(H / R99) with R99 from `measure.soft_footprint_radius` for
    angle="base" (the reading of a photograph's height and base; docs/physics.md §9)."""
    _check_angle(angle)
    r = state.radius
    rmax = 0.5 * float(packing.SIZE_DISTRIBUTIONS["river_sand"][0].max()) * sv["size_scale"]
    H = measure.soft_pile_height(state.position, r, state.active, centre_radius=max(1.0e-3, 2 * rmax),
                                 temperature=0.1e-3 * sv["size_scale"], edge_softness=1e-5)
    if angle == "base":
        R = measure.soft_footprint_radius(state.position, r, state.active, 0.99)
        return jnp.stack([H * 1e3, jnp.degrees(jnp.arctan2(H, R))])
    c, h, mass = measure.soft_radial_profile(state.position, r, sv["profile_bin"], n_bins, 2e-5, 1e-5)
    return jnp.stack([H * 1e3, measure.soft_angle_of_repose(c, h, mass)])


class SlumpEnsemble(Ensemble):
    """The slump as a calibration model: theta -> per-seed (H [mm], angle [deg]) from `measure_soft`
    after the lift and settling of every prepared column (`calibrate.Ensemble`). angle: the
    reading compared with the experiment's 21.3 deg (`ANGLE_READINGS`): "flank" (the class's
    default, the scenario's `angle_of_repose_deg`) or "base" (atan(H / R99), the default of the
    calibration commands; docs/physics.md §9)."""

    def __init__(self, prepared: PreparedSlump, names=("fricr", "fricd"), fixed: dict | None = None,
                 progress: bool = False, cache: str | None = None, angle: str = "flank"):
        _check_angle(angle)
        sv = FrozenDict(prepared.sv)
        self.angle = angle
        super().__init__(prepared, functools.partial(measure_soft, sv=sv, angle=angle), names, fixed,
                         hard=functools.partial(measure_hard, sv=sv, params=prepared.params),
                         progress=progress, cache=cache,
                         observe_key=None if angle == "flank" else f"angle={angle}")


#: Where a fit's columns are filled and settled: "iterate" (at every iterate, grid point and the
#: fitted point: the loss is read on columns packed by grains of the trial coefficients, as the
#: experiment's tube was filled with the sand it measures), "start" (once, at the fit's start)
#: or "defaults" (once, at the scenario's default coefficients).
PREPARE_MODES = ("iterate", "start", "defaults")


def slump_model(seeds=(0, 1, 2, 3), scale: str = "mid", dtype: str = "float64", names=("fricr", "fricd"),
                fixed: dict | None = None, prepare: str = "iterate", start: dict | None = None,
                cache: str | None = None, angle: str = "base", settle_s: float = CALIBRATION_SETTLE_S,
                progress: bool = False, member_progress: bool | None = None, **overrides):
    """The slump calibration model at a calibration scale (`CALIBRATION_SCALES` or the slump's
    "small"), its columns prepared as `prepare` says (`PREPARE_MODES`): a `SlumpEnsemble`
    ("start", "defaults") or a `calibrate.PreparedAtIterate` of them ("iterate"). names: the
    fitted coefficients; fixed: other Params values of every lift (and of the preparation unless
    prepare = "defaults"); start: the fit's start {name: value} (needed by "start" and "iterate").
    `overrides`: slump fields of the preparation and every lift (e.g. laws). progress: the
    filling's progress lines; member_progress: one line per member run (default = progress).
    Returns (model, scenario values of the prepared columns' scale)."""
    from ..calibrate import PreparedAtIterate

    if prepare not in PREPARE_MODES:
        raise ValueError(f"prepare = {prepare!r} must be one of {PREPARE_MODES}")
    base_scale, base = _scale(scale)
    names, fixed = tuple(names), dict(fixed or {})
    if prepare != "defaults":
        if start is None or set(start) != set(names):
            raise ValueError(f"prepare = {prepare!r} needs the start of the fit for every fitted coefficient "
                             f"{names}, got {start}")

    def make(point: dict) -> SlumpEnsemble:
        physics = {} if point is None else {**fixed, **point}
        prep = prepare_columns(seeds=seeds, scale=base_scale, dtype=dtype, progress=progress, settle_s=settle_s,
                               **{**base, **overrides, **physics})
        return SlumpEnsemble(prep, names=names, fixed=fixed, progress=progress if member_progress is None
                             else member_progress, cache=cache, angle=angle)

    if prepare == "iterate":
        model = PreparedAtIterate(make, names, initial=start)
    else:
        model = make(None if prepare == "defaults" else dict(start))
    return model, model.prepared.sv


def _scale(scale: str):
    if scale in CALIBRATION_SCALES:
        return CALIBRATION_SCALES[scale]
    if scale == "small":
        return scale, {}
    raise ValueError(f"scale = {scale!r} must be one of {[*CALIBRATION_SCALES, 'small']}")


def calibration_target(sv: dict) -> tuple[dict, dict]:
    """(target, sigma) at the scale of `sv`: H = 7.0/8.0 of the fill height (the paper's 7.0 mm of
    an 8 mm fill), angle 21.3 +- 0.9 deg; sigma_H = the angle's relative uncertainty applied to H."""
    H = 7.0 / 8.0 * sv["fill_height"] * 1e3
    return {"H_mm": H, "angle_deg": 21.3}, {"H_mm": 0.9 / 21.3 * H, "angle_deg": 0.9}


def calibrate_slump(out: str, init: dict | None = None, seeds=(0, 1, 2, 3), max_iter: int = 6, fd_rel: float = 0.25,
                    scale: str = "mid", progress: bool = True, seed_noise: bool = True, angle: str = "base",
                    direction: str = "gauss_newton", prepare: str = "iterate", **overrides) -> dict:
    """Fit (fricr, fricd) to the slump target with optax: CRN central FD of the ensemble mean on the
    logit box; direction "gauss_newton" (default: full Levenberg-Marquardt steps through
    optax.sgd, fitted = the last iterate) or "gradient" (adam, lr 0.5 x 0.9^k, fitted = the mean of
    the last half of the iterates); writes
    `out/summary.json` after every iteration and every member run to `out/evaluations/` (the same
    call after an interruption replays them and continues). scale: a name of `CALIBRATION_SCALES`
    ("mid", "reduced", "full") or the slump's "small" scale; prepare: where the columns are filled
    (`PREPARE_MODES`; default "iterate", at every iterate); `overrides`: slump fields and Params,
    and `settle_s`, the simulated time [s] after the tube has cleared the pile at which the piles
    are measured (default `CALIBRATION_SETTLE_S`, at rest).
    seed_noise: weight the loss by the experiment's sigma and the ensemble mean's seed noise at
    `init` together (`calibrate.noise_weighted_sigma`; needs two or more seeds). angle: the
    reading of the pile's angle compared with the experiment (`ANGLE_READINGS`; default "base",
    the only reading under which the experiment's pair fits the tube's volume, docs/physics.md §9)."""
    import optax

    from .. import calibrate as cal

    _scale(scale)
    _check_angle(angle)
    if prepare not in PREPARE_MODES:
        raise ValueError(f"prepare = {prepare!r} must be one of {PREPARE_MODES}")
    if direction == "gauss_newton":
        sched, fitted = 1.0, "last"
    elif direction == "gradient":
        sched, fitted = optax.exponential_decay(0.5, transition_steps=1, decay_rate=0.9), "average"
    else:
        raise ValueError(f"direction = {direction!r} must be 'gauss_newton' or 'gradient'")
    init = init or {"fricr": 0.1, "fricd": 0.3}
    os.makedirs(out, exist_ok=True)
    settle = overrides.pop("settle_s", CALIBRATION_SETTLE_S)
    model, sv = slump_model(seeds, scale, overrides.pop("dtype", "float64"), names=tuple(init), prepare=prepare,
                            start=init, cache=os.path.join(out, "evaluations"), angle=angle, settle_s=settle,
                            progress=progress, **overrides)
    prep = model.prepared
    target, sigma = calibration_target(sv)
    noise = None
    if seed_noise and len(seeds) > 1:
        sigma, noise = cal.noise_weighted_sigma(model, init, sigma)
    return cal.calibrate(model, target, sigma, init, CALIBRATION_BOUNDS,
                         method="crn_fd", fd_steps={k: fd_rel for k in init}, learning_rate=sched,
                         direction=direction, fitted=fitted, max_iter=max_iter, loss_tol=0.25,
                         out=os.path.join(out, "summary.json"), progress=progress,
                         extra={"scale": {"name": scale, **prep.describe()}, "seeds": list(seeds), "angle": angle,
                                "loss_weights": noise or "experiment only", "prepared_at": prepare})
