"""Gradient-based calibration of `Params` against measured outputs (optax).

Pure, scenario-independent pieces:

- `BoxTransform`: physical bounds [lo, hi] per parameter through a logistic map, so an
  unconstrained optax step can never leave them.
- `jvp_run`: forward-mode derivatives of the outputs of a rollout with respect to any number of
  `Params` directions, carried chunk by chunk (memory independent of the length; the neighbour
  rebuild inside the rollout is traced, an overflow is detected from the status bits on the host
  after every chunk and reported as `Overflow` so the caller can grow the capacity and re-run).
- `weighted_loss`, `crn_fd_jacobian` (central finite differences of the ensemble mean with common
  random numbers: the same prepared members at both parameter values), `jvp_jacobian` (ensemble
  mean of single-trajectory forward-mode derivatives), `calibrate` (the optax loop, incremental
  JSON output, progress) and `grid_search` (the baseline with a given simulation budget).

A model is any object with `names` (tuple of parameter names), `n_members`, `evaluate(theta)`
returning the per-member outputs as an array (members, outputs), and optionally
`evaluate_jvp(theta)` returning (outputs (M, K), derivatives (M, K, P)). Every call of
`evaluate` on M members counts M simulations.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
import time
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import simulate
from .loop import NeighbourOverflow

__all__ = ["Prepared", "Ensemble", "FrozenDict", "BoxTransform", "Overflow", "zero_tangent", "params_tangent", "jvp_run", "weighted_loss",
           "crn_fd_jacobian", "jvp_jacobian", "calibrate", "grid_search", "write_json", "StackedModel",
           "parameter_covariance"]


# ------------------------------------------------------------------ bounds
@dataclasses.dataclass(frozen=True)
class BoxTransform:
    """theta = lo + (hi - lo) sigmoid(u): every real u maps strictly inside (lo, hi)."""

    names: tuple
    lo: tuple
    hi: tuple

    @classmethod
    def from_dict(cls, bounds: dict) -> "BoxTransform":
        names = tuple(bounds)
        for k, (a, b) in bounds.items():
            if not (np.isfinite(a) and np.isfinite(b) and b > a):
                raise ValueError(f"Bounds of {k!r} must be finite with hi > lo, got ({a}, {b})")
        return cls(names, tuple(float(bounds[k][0]) for k in names), tuple(float(bounds[k][1]) for k in names))

    def to_physical(self, u) -> np.ndarray:
        u = np.asarray(u, float)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        return lo + (hi - lo) / (1.0 + np.exp(-u))

    def to_unconstrained(self, theta) -> np.ndarray:
        t = np.asarray(theta, float)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        if np.any(t <= lo) or np.any(t >= hi):
            raise ValueError(f"Parameters {dict(zip(self.names, t.tolist()))} must lie strictly inside the bounds "
                             f"{dict(zip(self.names, zip(self.lo, self.hi)))}")
        q = (t - lo) / (hi - lo)
        return np.log(q) - np.log1p(-q)

    def jacobian(self, u) -> np.ndarray:
        """d theta / d u (diagonal), shape (P,)."""
        s = 1.0 / (1.0 + np.exp(-np.asarray(u, float)))
        return (np.asarray(self.hi) - np.asarray(self.lo)) * s * (1.0 - s)

    def as_dict(self, theta) -> dict:
        return {k: float(v) for k, v in zip(self.names, np.asarray(theta, float))}


# ------------------------------------------------------------------ forward mode through rollouts
class Overflow(NeighbourOverflow):
    """The neighbour list overflowed during a differentiated rollout (grow the capacity, re-run)."""


def _is_float(x) -> bool:
    return jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)


def _split(tree):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    mask = tuple(_is_float(a) for a in leaves)
    return [a for a, m in zip(leaves, mask) if m], [a for a, m in zip(leaves, mask) if not m], treedef, mask


def _merge(fl, il, treedef, mask):
    fl, il = list(fl), list(il)
    return jax.tree_util.tree_unflatten(treedef, [fl.pop(0) if m else il.pop(0) for m in mask])


def zero_tangent(tree):
    """Zero tangents for the floating leaves of `tree` (a list, in flattening order)."""
    return [jnp.zeros_like(a) for a in _split(tree)[0]]


def params_tangent(params, direction: dict):
    """A `Params` tangent: 1-hot (or weighted) in the named fields, zero elsewhere."""
    z = jax.tree_util.tree_map(jnp.zeros_like, params)
    return z.replace(**{k: float(v) for k, v in direction.items()})


@functools.partial(jax.jit, static_argnames=("config", "treedef", "mask", "observe"))
def _jvp_chunk(fl, il, tfl, params, tparams, config, treedef, mask, observe, k):
    """k steps of `simulate.advance` with D tangents at once (leading axis of tfl/tparams)."""
    def f(fl_, p_):
        s = simulate.advance(_merge(fl_, il, treedef, mask), p_, config, k)
        fo, io, _, _ = _split(s)
        return fo, io

    def one(tf, tp):
        out, tout, aux = jax.jvp(lambda a, b: f(a, b), (fl, params), (tf, tp), has_aux=True)
        return out, tout, aux

    fo, tfo, io = jax.vmap(one, out_axes=(None, 0, None))(tfl, tparams)
    state = _merge(fo, io, treedef, mask)

    def obs(fl_):
        return observe(_merge(fl_, io, treedef, mask))

    y, dy = jax.vmap(lambda t: jax.jvp(obs, (fo,), (t,)), out_axes=(None, 0))(tfo)
    return fo, io, tfo, y, dy, state.status


def jvp_run(state, params, config, n_steps: int, directions: Sequence[dict], observe: Callable,
            chunk: int | None = None):
    """Outputs of a rollout and their forward-mode derivatives along `directions`.

    Args:
      state, params, config: as for `simulate.advance` (params with dt resolved).
      n_steps: total steps; chunk: steps per jitted call (a horizon is recorded after each).
      directions: list of D dicts {Params field: weight}, e.g. [{"fricr": 1}, {"fricd": 1}].
      observe: jax function State -> (K,) outputs; must be hashable (a module-level function or
        a `functools.partial` of one with hashable arguments), it is a static argument.

    Returns:
      list of (steps done, outputs (K,), derivatives (K, D)) after every chunk.

    Raises:
      Overflow if a chunk set the neighbour-overflow status bit (nothing is dropped silently).
    """
    from .loop import Stepper, run_chunks

    chunk = chunk or n_steps
    fl, il, treedef, mask = _split(state)
    D = len(directions)
    tfl = [jnp.zeros((D,) + a.shape, a.dtype) for a in fl]
    tps = [params_tangent(params, d) for d in directions]
    tparams = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *tps)
    out = []

    def advance(c, _config, k):
        fl_, il_, tfl_, _, _, _, step, time = c
        fl_, il_, tfl_, y, dy, status = _jvp_chunk(fl_, il_, tfl_, params, tparams, config, treedef, mask, observe, k)
        return _JvpCarry(fl_, il_, tfl_, y, dy, status, step + int(k), time)

    def record(c):
        out.append((c.step, np.asarray(c.y), np.asarray(c.dy).T))

    try:
        run_chunks(_JvpCarry(fl, il, tfl, None, None, jnp.zeros((), jnp.int32), 0, jnp.zeros(())), config, n_steps,
                   chunk, Stepper(advance=advance, n_particles=state.n), on_chunk=record, progress=False)
    except NeighbourOverflow:
        raise Overflow(f"neighbour overflow in a differentiated rollout near step {(out[-1][0] if out else 0) + chunk}") from None
    return out


class _JvpCarry(tuple):
    """The carry of a forward-mode rollout between chunks (primal leaves, tangents, outputs)."""

    def __new__(cls, *a):
        return super().__new__(cls, a)

    fl = property(lambda s: s[0])
    y = property(lambda s: s[3])
    dy = property(lambda s: s[4])
    status = property(lambda s: s[5])
    step = property(lambda s: s[6])
    time = property(lambda s: s[7])
    active = None


# ------------------------------------------------------------------ objective and gradients
def noise_weighted_sigma(model, theta: dict, sigma: dict) -> tuple[dict, dict]:
    """The loss weights of an ensemble fit with the seed noise added to the experiment's.

    Evaluates `model` (names = model.names, outputs in the order of `sigma`'s keys) once at
    `theta`; the ensemble mean's standard error per output is se_k = sd_k / sqrt(M) over the M
    members (sample sd), and the weight of output k becomes sigma_k' = sqrt(sigma_k^2 + se_k^2), so
    a difference within the seed noise of the simulated mean is not counted against the fit.
    Returns (sigma', {"sigma_experiment", "seed_standard_error", "at", "members"}).
    """
    th = np.array([float(theta[k]) for k in model.names])
    at_centre(model, th)
    y = np.asarray(model.evaluate(th), float)
    if y.ndim != 2 or y.shape[1] != len(sigma):
        raise ValueError(f"model outputs of shape {y.shape} do not match the {len(sigma)} weights {list(sigma)}")
    if y.shape[0] < 2:
        raise ValueError(f"the seed noise needs at least 2 members, the model has {y.shape[0]}")
    se = y.std(axis=0, ddof=1) / math.sqrt(y.shape[0])
    out = {k: float(math.hypot(float(sigma[k]), float(e))) for k, e in zip(sigma, se)}
    return out, {"sigma_experiment": dict(sigma), "seed_standard_error": dict(zip(sigma, se.tolist())),
                 "at": dict(zip(model.names, th.tolist())), "members": y.tolist()}


def weighted_loss(y, target, sigma) -> float:
    """sum_k ((y_k - target_k) / sigma_k)^2."""
    y, t, s = (np.asarray(a, float) for a in (y, target, sigma))
    return float(np.sum(((y - t) / s) ** 2))


def at_centre(model, theta) -> None:
    """Tell `model` the centre of the next evaluations (an iterate, a grid point, the fitted
    point): a model whose members depend on the parameters (`PreparedAtIterate`) prepares them
    there; every other model ignores it."""
    hook = getattr(model, "at_iterate", None)
    if hook is not None:
        hook(np.asarray(theta, float))


def _note_preparations(model, summary: dict) -> None:
    if getattr(model, "preparations", None) is not None:
        summary["preparations"] = list(model.preparations)


class PreparedAtIterate:
    """A calibration model whose members are prepared at each centre (`at_centre`).

    Some members depend on the calibrated parameters before the evaluation starts: a slump
    column filled with grains of a higher rolling friction packs looser. An `Ensemble` prepared
    once reads every parameter value on members made at another one. This model prepares new
    members when the centre moves, with `make(point)` -> `Ensemble` (point: {name: value}), so the
    loss at every iterate is read on members made at that iterate, while the finite differences
    around it still share its members (common random numbers). The Jacobian then leaves out how
    the preparation moves with the parameters; where the target is reached (zero residual) the
    fixed point is the same.

    Args:
      make: point -> Ensemble (with `names`, `n_members`, `evaluate`, `simulations`).
      names: The calibrated parameters. initial: Optional first centre {name: value}.
    """

    def __init__(self, make: Callable, names, initial: dict | None = None):
        self.make = make
        self.names = tuple(names)
        self.model = None
        self.point = None
        self.preparations = []
        self._done_sims = self._done_hits = 0
        if initial is not None:
            self.at_iterate(np.array([float(initial[k]) for k in self.names]))

    def at_iterate(self, theta) -> None:
        point = {k: float(v) for k, v in zip(self.names, np.asarray(theta, float))}
        if self.point is not None and all(math.isclose(point[k], self.point[k], rel_tol=1e-12, abs_tol=1e-15)
                                          for k in self.names):
            return  # the same centre after the round trip through the box transform
        if self.model is not None:
            self._done_sims += self.model.simulations
            self._done_hits += getattr(self.model, "cache_hits", 0)
        t0 = time.perf_counter()
        self.model, self.point = self.make(point), point
        facts = getattr(getattr(self.model, "prepared", None), "describe", lambda: {})()
        self.preparations.append({"at": point, "wall_time_s": time.perf_counter() - t0,
                                  **{k: facts[k] for k in ("seeds", "grains_per_seed", "n_members") if k in facts}})

    def _current(self, theta):
        if self.model is None:
            self.at_iterate(theta)
        return self.model

    @property
    def prepared(self):
        return None if self.model is None else self.model.prepared

    @property
    def n_members(self) -> int:
        if self.model is None:
            raise ValueError("PreparedAtIterate: no members prepared yet (give `initial` or call at_iterate)")
        return self.model.n_members

    @property
    def simulations(self) -> int:
        return self._done_sims + (0 if self.model is None else self.model.simulations)

    @property
    def cache_hits(self) -> int:
        return self._done_hits + (0 if self.model is None else getattr(self.model, "cache_hits", 0))

    @property
    def last_hard(self):
        return None if self.model is None else getattr(self.model, "last_hard", None)

    @property
    def last_states(self):
        return [] if self.model is None else getattr(self.model, "last_states", [])

    def evaluate(self, theta, **kw) -> np.ndarray:
        return self._current(theta).evaluate(theta, **kw)


class StackedModel:
    """Several experiments as one calibration model: `evaluate(theta)` returns the outputs of every
    model side by side, (M, K_1 + K_2 + ...), for the same members (e.g. the same prepared slump
    columns lifted at two speeds). One row is one member run through every experiment, so a
    "simulation" counted by `calibrate` is len(models) runs here.
    """

    def __init__(self, models: Sequence):
        models = list(models)
        if not models:
            raise ValueError("StackedModel needs at least one model")
        names = {tuple(m.names) for m in models}
        members = {m.n_members for m in models}
        if len(names) != 1 or len(members) != 1:
            raise ValueError(f"StackedModel: the models must calibrate the same parameters (got {sorted(names)}) "
                             f"with the same number of members (got {sorted(members)})")
        self.models = models
        self.names = models[0].names

    @property
    def n_members(self) -> int:
        return self.models[0].n_members

    @property
    def simulations(self) -> int:
        return sum(m.simulations for m in self.models)

    def evaluate(self, theta) -> np.ndarray:
        return np.concatenate([np.asarray(m.evaluate(theta)) for m in self.models], axis=1)


def parameter_covariance(jacobian, output_covariance, sigma):
    """Linearised covariance of the weighted least-squares estimate [parameter units^2], (P, P).

    The fit minimises sum ((y - t) / sigma)^2; near the minimum d theta = A^-1 J^T W d y with
    W = diag(sigma^-2) and A = J^T W J, so Cov(theta) = A^-1 J^T W C W J A^-1 for the output
    covariance C (K, K) (e.g. the ensemble mean's: member covariance / M). With K = P this is
    J^-1 C J^-T. Raises numpy's LinAlgError when J^T W J is singular.
    """
    J = np.asarray(jacobian, float)
    C = np.asarray(output_covariance, float)
    W = np.diag(1.0 / np.asarray(sigma, float) ** 2)
    Ai = np.linalg.inv(J.T @ W @ J)
    B = Ai @ J.T @ W
    return B @ C @ B.T


def _clip_step(theta, h, bounds: BoxTransform):
    lo, hi = np.asarray(bounds.lo), np.asarray(bounds.hi)
    return np.minimum(h, np.minimum(theta - lo, hi - theta) * 0.999)


def crn_fd_jacobian(model, theta, steps, bounds: BoxTransform, relative: bool = True):
    """Central finite differences of the ENSEMBLE MEAN outputs, common random numbers.

    Every evaluation uses the same prepared members, so member noise that does not depend on the
    parameter cancels in the difference. Step h_p = steps_p * theta_p (`relative`) or steps_p
    [parameter units], clipped to stay inside the bounds. Returns (centre estimate (K,) = mean of
    the 2P ensemble means, Jacobian (K, P), info {per-member outputs, steps, jacobian_se (K, P):
    standard error of each column from the spread of the per-member differences}, simulations).
    """
    theta = np.asarray(theta, float)
    h = np.asarray(steps, float) * (theta if relative else np.ones_like(theta))
    h = _clip_step(theta, h, bounds)
    cols, ses, means, per = [], [], [], {}
    sims = 0
    for p in range(theta.size):
        e = np.zeros_like(theta)
        e[p] = h[p]
        yp = np.asarray(model.evaluate(theta + e))
        ym = np.asarray(model.evaluate(theta - e))
        sims += yp.shape[0] + ym.shape[0]
        per[f"{bounds.names[p]}+"] = yp.tolist()
        per[f"{bounds.names[p]}-"] = ym.tolist()
        d = (yp - ym) / (2 * h[p])
        cols.append(d.mean(0))
        ses.append(d.std(0, ddof=1) / math.sqrt(d.shape[0]) if d.shape[0] > 1 else np.full(d.shape[1], np.nan))
        means += [yp.mean(0), ym.mean(0)]
    info = {"members": per, "steps": h.tolist(), "jacobian_se": np.stack(ses, axis=1).tolist()}
    return np.mean(means, axis=0), np.stack(cols, axis=1), info, sims


def jvp_jacobian(model, theta):
    """Ensemble mean of single-trajectory forward-mode derivatives. Returns (mean (K,), J (K, P),
    per-member outputs, simulations run)."""
    y, dy = model.evaluate_jvp(np.asarray(theta, float))
    y, dy = np.asarray(y), np.asarray(dy)
    return y.mean(0), dy.mean(0), {"members": y.tolist(), "jacobians": dy.tolist()}, y.shape[0]


def write_json(path: str, obj: Any) -> None:
    """Write JSON atomically (a crash never leaves a half-written file)."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    os.replace(tmp, path)


def calibrate(model, target: dict, sigma: dict, init: dict, bounds: dict, *, method: str = "crn_fd",
              fd_steps: dict | None = None, fd_relative: bool = True, learning_rate=None, max_iter: int = 10, loss_tol: float = 0.5,
              out: str | None = None, extra: dict | None = None, progress: bool = True, evaluate_final: bool = True,
              optimizer=None, fitted: str = "average", direction: str = "gradient", lm_damping: float = 0.1,
              max_step_u: float = 2.0) -> dict:
    """Fit the parameters `init` (names = model.names) to `target` with optax.

    The optimiser works on u = logit((theta - lo) / (hi - lo)) (`BoxTransform`), so theta stays in
    `bounds`. The gradient of L = sum ((mean_y - target) / sigma)^2 is 2 sum (mean_y - t)/sigma^2
    J_k, with the Jacobian J of the ensemble-mean outputs from `method` ('crn_fd':
    `crn_fd_jacobian` with `fd_steps`; 'jvp': `jvp_jacobian`), times d theta / d u.
    Stops after `max_iter` gradient evaluations or when L < `loss_tol`. `fitted`: 'average' (the
    mean, in u, of the last half of the iterates: Polyak-Ruppert averaging, robust to the noise of
    the ensemble estimate), 'last', 'best' (lowest estimated loss; biased low by the noise: the
    winner's curse) or 'step' (the last iterate moved by its own step: with `max_iter` = 1, one
    Gauss-Newton step from `init`). The fitted point is evaluated once more ('achieved').

    `direction`: 'gradient' (optax consumes dL/du; default optimizer adam(learning_rate)) or
    'gauss_newton' (Levenberg-Marquardt: optax consumes -du with du = -(Ju^T Ju + lm_damping
    diag(Ju^T Ju))^-1 Ju^T r, r = (mean_y - target)/sigma, Ju the weighted Jacobian in u, the step
    scaled down to at most `max_step_u` per coordinate; default optimizer sgd(learning_rate = 1):
    the full step). With as many outputs as parameters and a usable Jacobian, Gauss-Newton needs
    a few iterations where the gradient step needs tens (the loss is a sum of squares whose
    curvature differs by orders of magnitude between directions). Writes the summary
    (keys target, initial, fitted, achieved, loss_history, gradient_method, simulations, ...) to
    `out` after every iteration. Returns it.
    """
    import optax

    rules = {"average": "mean (logit space) of the last half of the iterates", "last": "last iterate",
             "best": "lowest estimated loss",
             "step": "the point after the last iterate's step (the last iterate if the loss was below tolerance)"}
    if fitted not in rules:
        raise ValueError(f"Field 'fitted' = {fitted!r} must be one of {sorted(rules)}")

    names = tuple(model.names)
    bt = BoxTransform.from_dict({k: bounds[k] for k in names})
    out_names = tuple(target)
    t = np.array([target[k] for k in out_names])
    s = np.array([sigma[k] for k in out_names])
    theta0 = np.array([init[k] for k in names], float)
    u = jnp.asarray(bt.to_unconstrained(theta0))
    if direction not in ("gradient", "gauss_newton"):
        raise ValueError(f"Field 'direction' = {direction!r} must be 'gradient' or 'gauss_newton'")
    if not (lm_damping >= 0 and max_step_u > 0):
        raise ValueError(f"Fields 'lm_damping' = {lm_damping} [-] must be >= 0 and 'max_step_u' = {max_step_u} [-] > 0")
    opt = optimizer or (optax.sgd(1.0 if learning_rate is None else learning_rate) if direction == "gauss_newton"
                        else optax.adam(0.3 if learning_rate is None else learning_rate))
    opt_state = opt.init(u)
    steps = np.array([(fd_steps or {}).get(k, 0.05) for k in names], float)
    clock = time.perf_counter()
    summary = {"target": dict(target), "sigma": dict(sigma), "initial": bt.as_dict(theta0), "fitted": None,
               "achieved": None, "loss_history": [], "gradient_method": method, "simulations": 0,
               "bounds": {k: [a, b] for k, a, b in zip(names, bt.lo, bt.hi)}, "iterations": [],
               "fd_steps": dict(zip(names, steps.tolist())) if method == "crn_fd" else None,
               "learning_rate": learning_rate if isinstance(learning_rate, (float, type(None))) else "schedule",
               "direction": direction, "lm_damping": lm_damping if direction == "gauss_newton" else None,
               "max_iter": max_iter, "loss_tol": loss_tol, **(extra or {})}
    best = (math.inf, theta0)
    for it in range(max_iter):
        # The start exactly (u may be float32: its round trip moves theta by ~1e-7).
        theta = theta0 if it == 0 else bt.to_physical(np.asarray(u))
        at_centre(model, theta)
        if method == "crn_fd":
            ybar, J, per, sims = crn_fd_jacobian(model, theta, steps, bt, relative=fd_relative)
        elif method == "jvp":
            ybar, J, per, sims = jvp_jacobian(model, theta)
        else:
            raise ValueError(f"Unknown gradient method {method!r}; use 'crn_fd' or 'jvp'")
        summary["simulations"] += sims
        L = weighted_loss(ybar, t, s)
        g_theta = 2.0 * ((ybar - t) / s**2) @ J
        g_u = g_theta * bt.jacobian(np.asarray(u))
        step_u = None
        if direction == "gauss_newton":
            Ju = (J / s[:, None]) * bt.jacobian(np.asarray(u))[None, :]
            A = Ju.T @ Ju
            A = A + lm_damping * np.diag(np.diag(A)) + 1e-12 * np.trace(A) * np.eye(A.shape[0])
            du = -np.linalg.solve(A, Ju.T @ ((ybar - t) / s))
            big = float(np.max(np.abs(du)))
            if big > max_step_u:
                du = du * (max_step_u / big)
            step_u = du.tolist()
        summary["loss_history"].append(L)
        summary["iterations"].append({"iteration": it, "theta": bt.as_dict(theta), "outputs": dict(zip(out_names, ybar.tolist())),
                                      "loss": L, "jacobian": J.tolist(), "grad_theta": g_theta.tolist(),
                                      "jacobian_se": per.get("jacobian_se"), "fd_steps": per.get("steps"),
                                      "members": per.get("members"), "gauss_newton_step_u": step_u,
                                      "simulations_so_far": summary["simulations"],
                                      "wall_time_s": time.perf_counter() - clock})
        if L < best[0]:
            best = (L, theta)
        summary["wall_time_s"] = time.perf_counter() - clock
        _note_preparations(model, summary)
        if out:
            write_json(out, summary)
        if progress:
            sys.stderr.write(f"[calibrate] it {it}: {bt.as_dict(theta)} -> "
                             f"{dict(zip(out_names, np.round(ybar, 3).tolist()))} loss {L:.3f}  "
                             f"sims {summary['simulations']}  {summary['wall_time_s']:.0f} s\n")
            sys.stderr.flush()
        if L < loss_tol:
            break
        descent = g_u if direction == "gradient" else -np.asarray(step_u)
        updates, opt_state = opt.update(jnp.asarray(descent), opt_state, u)
        u = optax.apply_updates(u, updates)
    us = [bt.to_unconstrained(np.array([it["theta"][k] for k in names])) for it in summary["iterations"]]
    if fitted == "best":
        theta_fit = best[1]
    elif fitted == "step":
        theta_fit = bt.to_physical(np.asarray(u))
    elif fitted == "last":
        theta_fit = bt.to_physical(us[-1])
    else:
        theta_fit = bt.to_physical(np.mean(us[len(us) // 2:], axis=0))
    summary["fitted_rule"] = rules[fitted]
    fitted = theta_fit
    summary["fitted"] = bt.as_dict(fitted)
    if evaluate_final:
        at_centre(model, fitted)
        y = np.asarray(model.evaluate(fitted))
        summary["simulations"] += y.shape[0]
        summary["achieved"] = dict(zip(out_names, y.mean(0).tolist()))
        summary["achieved_member_sd"] = dict(zip(out_names, y.std(0, ddof=1).tolist() if y.shape[0] > 1 else [0.0] * len(out_names)))
        summary["achieved_loss"] = weighted_loss(y.mean(0), t, s)
        summary["achieved_members"] = y.tolist()
        if getattr(model, "last_hard", None):
            summary["achieved_hard"] = model.last_hard  # the members' host-side measures at the fitted point
    summary["wall_time_s"] = time.perf_counter() - clock
    _note_preparations(model, summary)
    if out:
        write_json(out, summary)
    return summary


def grid_search(model, target: dict, sigma: dict, bounds: dict, budget: int, *, out: str | None = None,
                extra: dict | None = None, progress: bool = True, log_axes: Sequence[str] = ()) -> dict:
    """Baseline: a regular grid over the box with at most `budget` simulations (members included).

    Points per axis n = floor((budget / members)^(1/P)); axes named in `log_axes` are spaced
    geometrically. Returns the summary with the best grid point ('fitted') and its outputs.
    """
    names = tuple(model.names)
    bt = BoxTransform.from_dict({k: bounds[k] for k in names})
    t = np.array([target[k] for k in target])
    s = np.array([sigma[k] for k in target])
    M = model.n_members
    n = max(1, int(math.floor((budget / M) ** (1.0 / len(names)) + 1e-9)))
    axes = []
    for k, a, b in zip(names, bt.lo, bt.hi):
        axes.append(np.geomspace(a, b, n + 2)[1:-1] if k in log_axes else np.linspace(a, b, n + 2)[1:-1])
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(names))
    clock = time.perf_counter()
    summary = {"target": dict(target), "sigma": dict(sigma), "method": f"grid {n}^{len(names)}", "points": [],
               "simulations": 0, "budget": budget, **(extra or {})}
    best = (math.inf, None, None)
    for q, th in enumerate(grid):
        at_centre(model, th)
        y = np.asarray(model.evaluate(th))
        summary["simulations"] += y.shape[0]
        L = weighted_loss(y.mean(0), t, s)
        summary["points"].append({"theta": bt.as_dict(th), "outputs": dict(zip(target, y.mean(0).tolist())), "loss": L})
        if L < best[0]:
            best = (L, th, y.mean(0))
        summary["fitted"] = bt.as_dict(best[1])
        summary["achieved"] = dict(zip(target, best[2].tolist()))
        summary["achieved_loss"] = best[0]
        summary["wall_time_s"] = time.perf_counter() - clock
        _note_preparations(model, summary)
        if out:
            write_json(out, summary)
        if progress:
            sys.stderr.write(f"[grid] {q + 1}/{len(grid)} {bt.as_dict(th)} loss {L:.3f} (best {best[0]:.3f})\n")
    return summary


# ------------------------------------------------------------------ ensembles of prepared members
class FrozenDict(dict):
    """A hashable read-only dict (e.g. scenario values bound into a static `observe` function)."""

    def __hash__(self):
        return hash(tuple(sorted((k, v if not isinstance(v, list) else tuple(v)) for k, v in self.items())))

    def __setitem__(self, *a):
        raise TypeError("FrozenDict is read-only")


@dataclasses.dataclass
class Prepared:
    """Members prepared once (common random numbers for every later parameter value), padded to
    one particle count and one static `Config`, to be stepped `n_steps` with any `Params`.

    Attributes:
      states: Batched `State` (leading member axis). config: Shared static config.
      params: Base `Params` (dt resolved) the members were prepared with.
      n_steps: Steps of one evaluation [-].
    """

    states: Any
    config: Any
    params: Any
    n_steps: int

    def member(self, k: int):
        return jax.tree_util.tree_map(lambda a: a[k], self.states)

    @property
    def n_members(self) -> int:
        return int(self.states.position.shape[0])

    def grow(self, factor: float = 1.5) -> None:
        """Enlarge the shared capacities (after an overflow), histories carried."""
        from .batch import grow_batched

        self.states, self.config = grow_batched(self.states, self.config, factor)

    def describe(self) -> dict:
        """JSON-ready facts that identify these members (subclasses add their set-up)."""
        return {"n_members": self.n_members, "n_steps": self.n_steps, "base_parameters": self.params.to_dict()}

    def fingerprint(self) -> str:
        """A digest of the members' initial states and `describe()`: equal only for the same
        preparation (the key of `Ensemble`'s evaluation cache)."""
        import hashlib

        h = hashlib.sha256(json.dumps(self.describe(), sort_keys=True, default=str).encode())
        for name in ("position", "velocity", "angular_velocity", "radius", "active"):
            h.update(np.ascontiguousarray(np.asarray(getattr(self.states, name))).tobytes())
        return h.hexdigest()


class Ensemble:
    """A calibration model: theta -> per-member outputs after `prepared.n_steps` steps.

    Args:
      prepared: `Prepared` members (or a subclass). observe: jax function State -> (K,) outputs,
        hashable (a module-level function or a `functools.partial` with hashable arguments).
      names: The calibrated `Params` fields. fixed: Other `Params` values of every evaluation.
      hard: Optional host function State -> dict of non-differentiable measures, kept for the
        last evaluation in `last_hard`.

      cache: Optional folder: every member's outputs (and hard measures) at a parameter value are
        written there as one JSON file, keyed by the preparation's fingerprint, the fixed values
        and theta; an evaluation found there is read instead of run. A fit that was interrupted
        and is started again with the same arguments replays its finished evaluations exactly
        (and the same point is never run twice, so it cannot differ by the seed noise of a
        regrown neighbour capacity). States of cached members are not kept (`last_states`).
        The key does not cover the code that steps the members: a cache made before a change of
        the laws or the integrator must not be reused.
      observe_key: Optional name of `observe`, added to the cache key: a model whose outputs can
        be chosen (the slump's angle reading) names every choice but its default, so that a cache
        never returns one observation for another.
      progress: One line per member run (stderr).

    Counts every member run in `simulations` (cached ones included: the fit's budget is the
    same whether or not it was resumed) and the runs read from the cache in `cache_hits`. A
    member whose run overflows the shared capacity is re-run from its start after the capacity
    has grown.
    """

    def __init__(self, prepared: Prepared, observe: Callable, names=("fricr", "fricd"), fixed: dict | None = None,
                 hard: Callable | None = None, progress: bool = False, cache: str | None = None,
                 observe_key: str | None = None):
        self.prepared = prepared
        self.observe = observe
        self.observe_key = observe_key
        self.names = tuple(names)
        self.fixed = dict(fixed or {})
        self.hard = hard
        self.progress = progress
        self.simulations = 0
        self.cache_hits = 0
        self.last_hard, self.last_states = [], []
        self.cache = cache
        self._fingerprint = None
        if cache is not None:
            os.makedirs(cache, exist_ok=True)

    def _cache_path(self, theta, k: int) -> str:
        import hashlib

        if self._fingerprint is None:
            self._fingerprint = self.prepared.fingerprint()
        key = {"prepared": self._fingerprint, "fixed": {n: float(v) for n, v in sorted(self.fixed.items())},
               "theta": {n: float(v).hex() for n, v in zip(self.names, np.asarray(theta, float))}, "member": int(k)}
        if self.observe_key is not None:
            key["observe"] = self.observe_key
        key = json.dumps(key, sort_keys=True)
        return os.path.join(self.cache, hashlib.sha256(key.encode()).hexdigest()[:32] + ".json")

    def _member_outputs(self, theta, k: int):
        """(outputs (K,), hard measures or None, final state or None) of member k at theta."""
        path = self._cache_path(theta, k) if self.cache is not None else None
        if path is not None and os.path.exists(path):
            with open(path) as f:
                d = json.load(f)
            self.cache_hits += 1
            return np.asarray(d["outputs"], float), d.get("hard"), None
        t0 = time.perf_counter()
        s = self.run_member(theta, k)
        y = np.asarray(self.observe(s))
        hard = self.hard(s) if self.hard is not None else None
        if self.progress:
            vals = {n: round(float(v), 5) for n, v in zip(self.names, np.asarray(theta, float))}
            print(f"[evaluate] member {k} at {vals}: outputs {np.round(y, 4).tolist()} "
                  f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
        if path is not None:
            record = {"theta": dict(zip(self.names, np.asarray(theta, float).tolist())), "member": int(k),
                      "fixed": self.fixed, "prepared": self._fingerprint, "observe": self.observe_key,
                      "outputs": y.tolist(), "hard": hard,
                      "wall_time_s": time.perf_counter() - t0}
            tmp = path + ".tmp"
            with open(tmp, "w") as f:
                json.dump(record, f, default=float)
            os.replace(tmp, path)
        return y, hard, s

    @property
    def n_members(self) -> int:
        return self.prepared.n_members

    def params_for(self, theta):
        vals = {k: float(v) for k, v in zip(self.names, np.asarray(theta, float))}
        return self.prepared.params.replace(**{**self.fixed, **vals})

    def run_member(self, theta, k: int, chunk: int | None = None, on_chunk=None):
        """Member k stepped with the parameters `theta` (primal); overflow regrows and re-runs."""
        from .loop import Stepper, retry_on_overflow, run_chunks
        from .simulate import advance

        def once():
            p, cfg = self.params_for(theta), self.prepared.config
            n = self.prepared.n_steps
            s, _, _ = run_chunks(self.prepared.member(k), cfg, n, chunk or max(n, 1),
                                 Stepper(advance=lambda s_, c, kk: advance(s_, p, c, kk), n_particles=0),
                                 on_chunk=on_chunk, progress=False)
            return s

        return retry_on_overflow(once, lambda: self.prepared.grow(1.5))

    def evaluate(self, theta, chunk: int | None = None) -> np.ndarray:
        """Per-member outputs (M, K) at the end. With `chunk`, `last_horizon_outputs` (M, chunks,
        K) keeps the outputs after every chunk."""
        ys, self.last_hard, self.last_states, horizons = [], [], [], []
        if chunk is None:
            for k in range(self.n_members):
                y, hard, s = self._member_outputs(theta, k)
                self.simulations += 1
                ys.append(y)
                if self.hard is not None:
                    self.last_hard.append(hard)
                if s is not None:
                    self.last_states.append(s)
            return np.stack(ys)
        for k in range(self.n_members):
            hz = []
            s = self.run_member(theta, k, chunk, on_chunk=(lambda s_: hz.append(np.asarray(self.observe(s_))))
                                if chunk else None)
            horizons.append(hz[-(-self.prepared.n_steps // chunk):] if chunk else None)
            self.simulations += 1
            ys.append(np.asarray(self.observe(s)))
            if self.hard is not None:
                self.last_hard.append(self.hard(s))
            self.last_states.append(s)
        if chunk:
            self.last_horizon_outputs = np.asarray(horizons)
        return np.stack(ys)

    def evaluate_jvp(self, theta, chunk: int | None = None, members=None):
        """Per-member outputs (M, K) and forward-mode derivatives (M, K, P) at the end. With
        `chunk`, `last_horizons` keeps [(steps, y, dy)] of every member after each chunk."""
        from .loop import retry_on_overflow

        ys, dys, self.last_horizons = [], [], []
        dirs = [{k: 1.0} for k in self.names]
        for k in (range(self.n_members) if members is None else members):
            hist = retry_on_overflow(lambda: jvp_run(self.prepared.member(k), self.params_for(theta),
                                                     self.prepared.config, self.prepared.n_steps, dirs, self.observe,
                                                     chunk=chunk),
                                     lambda: self.prepared.grow(1.5))
            self.simulations += 1
            self.last_horizons.append(hist)
            ys.append(hist[-1][1])
            dys.append(hist[-1][2])
        return np.stack(ys), np.stack(dys)
