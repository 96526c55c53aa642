"""Per-slot cost of the pieces of one pair-force evaluation on this device (micro-benchmark).

Random particles (N = P/4) and P random pair slots, float32; prints, in ns per pair slot:
  - geometry: row gathers of both sides + `contact.sphere_sphere` + scatter-add, rows (P, 3) as
    jaxdem stores them ("AoS") and the same arithmetic on columns (3, P) ("SoA"), to show which
    layout XLA compiles better here;
  - the row gathers alone, the scatter-add alone (both sides unsorted; i sorted as in a half list).
Prints one JSON line. Usage: python benchmarks/bench_pair_kernels.py [--slots P] [--reps K]
Measured on the project's 2-core CPU (eighth session, P = 131,072, three runs beside one other
single-core job): AoS 57-63 ns/slot, SoA 84-94, gathers 15-17, scatter 12-19 (LIGGGHTS: about
17 ns per pair for everything, see bench_column.py). The row layout stays.
"""

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.contact.geometry import sphere_sphere


def _cross(a, b):
    return jnp.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def main(P: int, reps: int) -> dict:
    N = max(P // 4, 1)
    rng = np.random.default_rng(0)
    X = jnp.asarray(rng.random((N, 11)), jnp.float32)  # x, v, w, r, m rows as in compute_forces
    ii = jnp.asarray(rng.integers(0, N, P), jnp.int32)
    jj = jnp.asarray(rng.integers(0, N, P), jnp.int32)
    F = jnp.asarray(rng.random((P, 6)), jnp.float32)

    @jax.jit
    def aos(X, ii, jj):
        a, b = X[ii], X[jj]
        g = sphere_sphere(a[:, 0:3], a[:, 3:6], a[:, 6:9], a[:, 9], b[:, 0:3], b[:, 3:6], b[:, 6:9], b[:, 9])
        f = g.overlap[:, None] * g.normal + g.v_t + g.w_roll
        return jax.ops.segment_sum(jnp.concatenate([f, -f]), jnp.concatenate([ii, jj]), N)

    @jax.jit
    def soa(XT, ii, jj):
        a, b = XT[:, ii], XT[:, jj]
        x1, v1, w1, r1 = a[0:3], a[3:6], a[6:9], a[9]
        x2, v2, w2, r2 = b[0:3], b[3:6], b[6:9], b[9]
        dx = x1 - x2
        d2 = dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]
        safe = d2 > 0
        dist = jnp.sqrt(jnp.where(safe, d2, 1.0))
        n = jnp.where(safe, dx / dist, jnp.array([0.0, 0.0, 1.0], dx.dtype)[:, None])
        ov = r1 + r2 - jnp.where(safe, dist, 0.0)
        dv = v1 - v2
        rel = dv - _cross(r1 * w1 + r2 * w2, n)
        tang = lambda v: v - (v[0] * n[0] + v[1] * n[1] + v[2] * n[2]) * n
        f = ov * n + tang(rel) + tang(w1 - w2)
        return jax.ops.segment_sum(jnp.concatenate([f, -f], 1).T, jnp.concatenate([ii, jj]), N)

    @jax.jit
    def gather(X, ii, jj):
        a, b = X[ii], X[jj]
        return jnp.sum(a[:, 0:3] - b[:, 0:3] + a[:, 9:10], 0)

    @jax.jit
    def scatter(F, ii, jj):
        return jax.ops.segment_sum(jnp.concatenate([F, -F]), jnp.concatenate([ii, jj]), N)

    @jax.jit
    def scatter_sorted_i(F, ii, jj):
        return jax.ops.segment_sum(F, ii, N, indices_are_sorted=True) - jax.ops.segment_sum(F, jj, N)

    def timed(fn, *args):
        out = fn(*args)
        out.block_until_ready()
        t = time.perf_counter()
        for _ in range(reps):
            out = fn(*args)
        out.block_until_ready()
        return (time.perf_counter() - t) / reps * 1e9 / P, out

    res = {"slots": P, "particles": N, "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}"}
    res["geometry_aos_ns_per_slot"], ra = timed(aos, X, ii, jj)
    res["geometry_soa_ns_per_slot"], rb = timed(soa, X.T.copy(), ii, jj)
    res["aos_soa_max_abs_difference"] = float(jnp.max(jnp.abs(ra - rb)))
    res["gather_ns_per_slot"], _ = timed(gather, X, ii, jj)
    res["scatter_ns_per_slot"], _ = timed(scatter, F, ii, jj)
    res["scatter_i_sorted_ns_per_slot"], _ = timed(scatter_sorted_i, F, jnp.sort(ii), jj)
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--slots", type=int, default=131072)
    ap.add_argument("--reps", type=int, default=50)
    a = ap.parse_args()
    print(json.dumps(main(a.slots, a.reps)))
