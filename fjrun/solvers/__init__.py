"""Compiled integrators over the fixed loop interface ``closed_loop(t, x, dx, y, w, it, fp)``.

Each integrator takes ``(x0, T, TS, settings..., it, fp)``: T the output grid,
TS the sample/event instants (sorted, inside (T[0], T[-1]]) on which a step is
made to land and restarted (sampled-data control: there each integrator runs
fjrun.blocks.sampled.sample_update when it[IT_SAMPLED] is set; empty for the
continuous loop),
and returns ``(X, status, t_fail, stats)``. Status codes: common.STATUS_TEXT.

* :mod:`.explicit`: explicit Runge-Kutta methods driven by their tableaux
  (``dopri5`` adaptive with embedded error estimate, ``rk4`` fixed step);
* :mod:`.rosenbrock`: ``ros34pw2``, linearly implicit (stiff), dense output.

Importing either module compiles (fjrun._jit.activate).
"""
