"""Explicit central-difference (leapfrog) update of translation and rotation.

v(t + dt/2) = v(t - dt/2) + (F/m + g) dt;  x(t + dt) = x(t) + v(t + dt/2) dt; the same for the
angular velocity with torque / (2/5 m r^2). This is LS-DYNA's central-difference scheme; its
damped stability limit is `jaxdem.simulate.critical_time_step`.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["leapfrog"]


def leapfrog(position, velocity, angular_velocity, force, torque, mass, inertia, gravity, dt, active,
             rotation: bool = True):
    """One leapfrog step; inactive grains stay frozen.

    Args: positions [m], velocities [m/s], angular velocities [rad/s] (N, 3); force [N], torque
      [N m] (N, 3); mass [kg], inertia [kg m^2] (N,); gravity [m/s^2] (3,); dt [s]; active (N,).
    """
    a = force / mass[:, None] + gravity
    act = active[:, None]
    v = jnp.where(act, velocity + a * dt, 0.0)
    x = position + v * dt
    if rotation:
        w = jnp.where(act, angular_velocity + torque / inertia[:, None] * dt, 0.0)
    else:
        w = jnp.zeros_like(angular_velocity)
    return x, v, w
